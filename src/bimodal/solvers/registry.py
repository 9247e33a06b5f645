"""The one registry of solver backends, and the look-ups over it.

:data:`SOLVERS` is the tuple of the backend modules' ``BACKEND`` objects; adding a
backend is one new module of this package (a :class:`~bimodal.solvers._convert.Session`
subclass and its ``BACKEND``) and one entry here. Everything a caller needs to know about
a backend is asked through the functions below, never by testing its name:

* :func:`backend`: the registry entry for a name;
* :func:`available_solvers`: the registered backends that are installed;
* :func:`network_flow_settings`: a backend's settings for the network-flow QPs;
* :func:`flow_unit_veh_h`: the unit of the network-flow QPs' edge flows for a backend.

The package :mod:`bimodal.solvers` re-exports all of them.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from ..errors import InputError
from ._convert import Backend
from .clarabel import BACKEND as _CLARABEL
from .highs import BACKEND as _HIGHS
from .osqp import BACKEND as _OSQP

__all__ = ["SOLVERS", "backend", "available_solvers", "network_flow_settings", "flow_unit_veh_h"]

#: Solver names that are not QP backends, and the backend each stands for wherever a QP
#: backend is needed: ``"network"`` is the link form's network solver, a solve strategy
#: (:mod:`bimodal.strategies.network`); what it does not solve itself (other layouts,
#: gamma = 0's tie-break, its fallback) goes to Clarabel, with Clarabel's settings and
#: flow unit; ``"auto"`` is the network solver where it is faster (large link-form
#: problems), Clarabel elsewhere. :func:`backend` resolves them; they are not listed in
#: :data:`SOLVERS`.
SOLVER_ALIASES: dict[str, str] = {"network": "clarabel", "auto": "clarabel"}

#: Every registered backend, in order of preference (the first is the default solver).
SOLVERS: tuple[Backend, ...] = (
    _CLARABEL,
    _OSQP,
    _HIGHS,
)


def available_solvers() -> list[str]:
    """Names of the registered backends whose module is installed, in registry order."""
    return [b.name for b in SOLVERS if b.is_available()]


def backend(name: str) -> Backend:
    """The registered backend called ``name``.

    Parameters
    ----------
    name : str
        A backend name, e.g. ``"clarabel"``, or an alias of :data:`SOLVER_ALIASES`
        (``"network"`` gives Clarabel).

    Returns
    -------
    Backend

    Raises
    ------
    InputError
        Naming the parameter ``solver``, if no backend has that name; the message lists
        the registered and the installed backends.
    """
    if isinstance(name, str):
        name = SOLVER_ALIASES.get(name, name)
        for b in SOLVERS:
            if b.name == name:
                return b
    raise InputError(
        f"solver: unknown solver {name!r}; expected one of {', '.join(b.name for b in SOLVERS)}"
        f" (installed: {', '.join(available_solvers()) or 'none'})"
    )


def network_flow_settings(solver: str, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Settings for a network-flow (link-form) QP: the backend's defaults, then ``overrides``.

    Parameters
    ----------
    solver : str
        A backend name.
    overrides : mapping, optional
        The caller's settings; they win over the backend's
        :attr:`~bimodal.solvers._convert.Backend.network_flow_settings`.

    Returns
    -------
    dict
        A new dict (changing it changes neither the backend's defaults nor ``overrides``).

    Raises
    ------
    InputError
        Unknown ``solver``, or ``overrides`` not a mapping.
    """
    defaults = backend(solver).network_flow_settings
    if overrides is None:
        return dict(defaults)
    if not isinstance(overrides, Mapping):
        raise InputError(f"overrides: expected a mapping of settings, got {type(overrides).__name__}")
    return {**defaults, **overrides}


def flow_unit_veh_h(solver: str, total_trucks_h: float) -> float:
    """The unit (veh/h) of the network-flow QPs' edge flows for ``solver``.

    Backends with relative tolerances (:attr:`~bimodal.solvers._convert.Backend.relative_tolerances`,
    Clarabel) get flows in units of the total truck rate, so that they are O(1): with
    them Clarabel needs a quarter fewer iterations on the city networks. Backends with
    absolute tolerances (OSQP, HiGHS) get 1 veh/h, so that their tolerances are in veh/h.

    Parameters
    ----------
    solver : str
        A backend name.
    total_trucks_h : float
        Total truck rate of the problem (trucks/h), >= 0.

    Returns
    -------
    float
        ``max(1.0, total_trucks_h)`` for relative-tolerance backends, else ``1.0``.

    Raises
    ------
    InputError
        Unknown ``solver``, or ``total_trucks_h`` not a finite number >= 0.
    """
    b = backend(solver)
    try:
        total = float(total_trucks_h)
    except (TypeError, ValueError) as err:
        raise InputError(f"total_trucks_h: expected a number, got {type(total_trucks_h).__name__}") from err
    if not math.isfinite(total) or total < 0.0:
        raise InputError(f"total_trucks_h: expected a finite number >= 0, got {total_trucks_h!r}")
    return max(1.0, total) if b.relative_tolerances else 1.0
