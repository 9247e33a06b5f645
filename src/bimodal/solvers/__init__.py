"""Convex quadratic programs and one interface over Clarabel, OSQP and HiGHS.

A :class:`QP` is

    minimise    1/2 z'Pz + q'z + constant
    subject to  A_eq z = b_eq,   A_ineq z <= b_ineq,   lb <= z <= ub

and :func:`solve_qp` returns a :class:`QPSolution` whose objective and primal residual are
recomputed from ``z`` (never taken from the backend), so that solutions of different
backends can be compared and verified. The design follows ``qpsolvers.solve_problem`` and
its ``Solution``, but calls the backends directly so that settings, warm starts and data
updates are under our control. :class:`QPWorkspace` keeps a backend's
factorisation-ready data for sweeps in which only the values of P (same sparsity) and q
change, e.g. over gamma; :func:`restrict_qp` fixes some variables and eliminates them.

Modules
-------
qp
    :class:`QP`, :class:`QPSolution`, the statuses, validation, objective and residuals.
_convert
    The session protocol, :class:`Backend`, and the conversions the backends share.
clarabel, osqp, highs
    One backend each: its session class and its ``BACKEND``; none imports another.
registry
    :data:`SOLVERS` (the one registry) and the look-ups :func:`backend`,
    :func:`available_solvers`, :func:`network_flow_settings`, :func:`flow_unit_veh_h`.
restrict
    :func:`restrict_qp` and :class:`RestrictedQP`.
workspace
    :class:`QPWorkspace`.

Dual sign convention (as in qpsolvers): at a KKT point

    P z + q + A_eq' dual_eq + A_ineq' dual_ineq + dual_bounds = 0,

with ``dual_ineq >= 0``, and ``dual_bounds`` negative where a lower bound is active and
positive where an upper bound is active.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ._convert import Backend
from .qp import FOUND_STATUSES, QP, STATUSES, QPSolution, SOCRows, _check_qp
from .registry import SOLVERS, available_solvers, backend, flow_unit_veh_h, network_flow_settings
from .restrict import RestrictedQP, restrict_qp
from .workspace import QPWorkspace

__all__ = [
    "QP",
    "QPSolution",
    "QPWorkspace",
    "SOCRows",
    "Backend",
    "SOLVERS",
    "STATUSES",
    "FOUND_STATUSES",
    "RestrictedQP",
    "available_solvers",
    "backend",
    "flow_unit_veh_h",
    "network_flow_settings",
    "restrict_qp",
    "solve_qp",
]


def solve_qp(
    qp: QP,
    solver: str = "clarabel",
    *,
    settings: Mapping[str, Any] | None = None,
    warm_start: np.ndarray | QPSolution | None = None,
    verbose: bool = False,
) -> QPSolution:
    """Solve ``qp`` with one backend.

    Parameters
    ----------
    qp : QP
    solver : str
        A registered backend's name (see :data:`SOLVERS`): ``"clarabel"`` (interior
        point, default), ``"osqp"`` (ADMM, tolerances 1e-7 and polishing by default) or
        ``"highs"``.
    settings : mapping, optional
        Backend options overriding ours (Clarabel ``DefaultSettings`` attributes, OSQP
        setup keywords, HiGHS option names).
    warm_start : array (n,) or QPSolution, optional
        Start for backends that warm-start (:attr:`Backend.warm_starts`: OSQP; ignored
        by the interior-point Clarabel and by HiGHS): a primal vector, or a previous
        solution of a QP with the same constraints, whose duals are used too (a primal
        start alone helps ADMM little).
    verbose : bool
        Let the backend print its log.

    Returns
    -------
    QPSolution
        Infeasible or unbounded problems are a status, not an exception.

    Raises
    ------
    InputError
        Unknown solver name or setting, or ``qp`` not a QP.
    SolverError
        Backend not installed (with a pip hint) or raising an error.
    """
    qp = _check_qp(qp)
    return backend(solver)(qp, settings=settings, warm_start=warm_start, verbose=verbose)
