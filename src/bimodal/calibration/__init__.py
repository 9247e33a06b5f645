"""SUMO calibration of the latency model (SPEC section 6).

``calibrate(...)`` sweeps truck ratio x total flow on each simulated road class, fits the
latency plane per class on its fit domain, and writes the latency-model JSON the planner
reads (plus figures). Its parameters mirror ``bimodal calibrate``'s flags.

The modules: :mod:`.runner` (one calibration run, :func:`calibrate`), :mod:`.road` (the
simulated roads and one point's SUMO run), :mod:`.sweep` (grids, the point cache, running
points locally or on Dask), :mod:`.fit` (the fits and the model document) and
:mod:`.plots` (the figures).
"""

from __future__ import annotations

from .runner import GRID_CHOICES, ROAD_CHOICES, CalibrationResult, calibrate

__all__ = ["calibrate", "CalibrationResult", "ROAD_CHOICES", "GRID_CHOICES"]
