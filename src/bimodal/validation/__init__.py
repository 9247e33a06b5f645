"""Validating plans in SUMO on the whole network (SPEC section 10).

``validate(...)`` simulates plans and compares them with their predictions; its
parameters mirror ``bimodal validate``'s flags. The modules: :mod:`.network` (the SUMO
network from a scenario's, netconvert from plain XML), :mod:`.demand` (background routes
matched to f0 with routeSampler, Poisson departures, truck stops), :mod:`.run` (one seed's
SUMO run and health, the per-seed cache, seeds in parallel), :mod:`.report` (accuracy,
intervals over seeds, the drones comparison, the files) and :mod:`.pipeline`
(:func:`validate`).
"""

from __future__ import annotations

from .network import JUNCTION_MODES
from .pipeline import ValidationResult, validate
from ..errors import ValidationCacheError

__all__ = ["validate", "ValidationResult", "JUNCTION_MODES", "ValidationCacheError"]
