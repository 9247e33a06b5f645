"""What every backend shares: the session protocol, :class:`Backend`, and the conversions.

A backend is one module of this package (``clarabel``, ``osqp``, ``highs``) holding a
:class:`Session` subclass and one module-level :class:`Backend` that names it and declares
the backend's capabilities and defaults. The helpers here are the conversions several
backends make from a :class:`~bimodal.solvers.qp.QP`:

* :func:`_triu_pattern` and :func:`_values_on_pattern`: P's upper triangle on a reserved
  sparsity pattern, and new values of P laid out on that pattern (for data updates);
* :func:`_bound_masks`: fixed, lower- and upper-bounded variables;
* :func:`_stacked_rows`: the rows ``[A_eq; A_ineq; I_bounded]`` as one CSC matrix with
  their lower and upper sides;
* :func:`_import_backend`: the backend's module, or a SolverError with a pip hint;
* :func:`_make_solution`: a :class:`~bimodal.solvers.qp.QPSolution` whose objective and
  residuals are recomputed from ``z``.

No backend module imports another; all of them import this one.
"""

from __future__ import annotations

import importlib
import importlib.util
import time
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np
import scipy.sparse as sp

from .._sparse import is_diagonal, rows_to_csc, triu_csc
from ..errors import InputError, SolverError
from .qp import FOUND_STATUSES, QP, QPSolution, _readonly

__all__ = ["Backend", "Session"]


# --------------------------------------------------------------------------------------
# Sessions and backends
# --------------------------------------------------------------------------------------


class Session:
    """A backend's problem, set up once and solvable repeatedly with new P values / q.

    The protocol :class:`~bimodal.solvers.workspace.QPWorkspace` relies on. Subclasses
    implement ``_setup`` (build the backend's data from ``self.qp``), ``update`` (new P
    values / q in place) and ``solve`` (one solve of the current data); backends that
    warm-start (:attr:`Backend.warm_starts`) also override :meth:`reset_warm_start`.
    ``self.U`` is the upper triangle of P on the reserved pattern (explicit zeros kept);
    ``P_values`` passed to ``update`` are values on that pattern.

    Parameters
    ----------
    qp : QP
    settings : mapping or None
        Backend options overriding the backend's defaults.
    verbose : bool
        Let the backend print its log.
    P_pattern : sparse matrix, optional
        Extra entries to reserve in P's pattern.
    """

    name: str = ""

    def __init__(
        self,
        qp: QP,
        settings: Mapping[str, Any] | None,
        verbose: bool,
        P_pattern: sp.spmatrix | None = None,
    ) -> None:
        self.qp = qp
        self.settings = dict(settings or {})
        self.verbose = bool(verbose)
        self.U = _triu_pattern(qp.P, P_pattern, diagonal=getattr(qp, "_P_diagonal", None))
        t0 = time.perf_counter()
        self._setup()
        self.setup_seconds = time.perf_counter() - t0

    def _setup(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def update(self, qp: QP, P_values: np.ndarray | None, q_changed: bool) -> None:
        """Replace the data by ``qp``'s (same pattern), P given as values on ``self.U``."""
        raise NotImplementedError  # pragma: no cover - abstract

    def solve(self, warm_start: np.ndarray | QPSolution | None = None) -> QPSolution:
        """One solve of the current data."""
        raise NotImplementedError  # pragma: no cover - abstract

    def reset_warm_start(self) -> None:
        """Start the next solve cold; a no-op for backends that do not warm-start."""


@dataclass(frozen=True)
class Backend:
    """A registered solver backend: calling it solves a QP once.

    Attributes
    ----------
    name : str
        Registry key, e.g. ``"clarabel"``.
    module : str
        Python module the backend imports.
    pip : str
        Package that provides it.
    session : type
        The :class:`Session` subclass (set up once, re-solved after data updates).
    network_flow_settings : mapping
        The backend's default settings for the network-flow (link-form) QPs; callers'
        settings override them (see :func:`bimodal.solvers.network_flow_settings`).
        Read-only.
    relative_tolerances : bool
        Whether the backend's stopping tolerances are relative to the data (an interior
        point method such as Clarabel): network flows are then best scaled to O(1)
        units. False for backends with absolute tolerances (OSQP, HiGHS), which want
        flows in 1 veh/h (see :func:`bimodal.solvers.flow_unit_veh_h`).
    warm_starts : bool
        Whether the session uses a warm start (and :meth:`Session.reset_warm_start`
        does anything).
    cones : bool
        Whether the backend solves second-order cone programs (a :class:`QP` with ``soc``
        rows); the others refuse them, naming ``solver``.
    """

    name: str
    module: str
    pip: str
    session: type[Session] = field(repr=False)
    network_flow_settings: Mapping[str, Any] = field(default_factory=dict, compare=False)
    relative_tolerances: bool = False
    warm_starts: bool = False
    cones: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "network_flow_settings", MappingProxyType(dict(self.network_flow_settings)))

    def open(
        self,
        qp: QP,
        *,
        settings: Mapping[str, Any] | None = None,
        verbose: bool = False,
        P_pattern: sp.spmatrix | None = None,
    ) -> Session:
        """Set the backend up on ``qp``.

        Raises
        ------
        InputError
            ``qp`` has second-order cone rows and the backend solves QPs only (naming ``solver``).
        """
        if getattr(qp, "soc", None) is not None and not self.cones:
            raise InputError(f"solver: {self.name} solves quadratic programs only, and this problem is a second-order "
                             "cone program (a max-of-planes latency, SPEC section 9); use solver 'clarabel'",
                             parameter="solver", value=self.name)
        return self.session(qp, settings, verbose, P_pattern)

    def __call__(
        self,
        qp: QP,
        *,
        settings: Mapping[str, Any] | None = None,
        warm_start: np.ndarray | QPSolution | None = None,
        verbose: bool = False,
    ) -> QPSolution:
        return self.open(qp, settings=settings, verbose=verbose).solve(warm_start)

    def is_available(self) -> bool:
        """Whether the backend's module can be imported."""
        return importlib.util.find_spec(self.module) is not None


# --------------------------------------------------------------------------------------
# Conversions shared by the backends
# --------------------------------------------------------------------------------------


def _triu_pattern(P: sp.csc_matrix, pattern: sp.spmatrix | None, *, diagonal: bool | None = None) -> sp.csc_matrix:
    """Upper triangle of P (CSC, sorted), on the union of P's pattern and ``pattern``.

    Entries only in ``pattern`` are explicit zeros, reserved for later value updates.
    A diagonal P (the link form's) is its own upper triangle: P itself (``diagonal``: whether
    P is, if known; else it is checked).
    """
    if pattern is None and (is_diagonal(P) if diagonal is None else diagonal):
        return P
    U = triu_csc(P)
    if pattern is not None:
        pat = sp.triu(sp.csc_matrix(pattern, dtype=np.float64), format="csc")
        if pat.shape != P.shape:
            raise InputError(f"P_pattern: expected shape {P.shape}, got {pat.shape}")
        # union of patterns: stack both as COO with zeros for the pattern entries
        coo_u, coo_p = U.tocoo(), pat.tocoo()
        U = sp.csc_matrix(
            (
                np.concatenate([coo_u.data, np.zeros(coo_p.nnz)]),
                (np.concatenate([coo_u.row, coo_p.row]), np.concatenate([coo_u.col, coo_p.col])),
            ),
            shape=P.shape,
        )
    U.sum_duplicates()
    return U


def _values_on_pattern(U: sp.csc_matrix, P: sp.csc_matrix) -> np.ndarray | None:
    """The values of triu(P) laid out on U's pattern, or None if P has entries outside it."""
    V = sp.triu(P, format="csc")
    V.sum_duplicates()
    if V.nnz == U.nnz and np.array_equal(V.indptr, U.indptr) and np.array_equal(V.indices, U.indices):
        return V.data.copy()
    n = U.shape[0]
    # CSC with sorted indices: column-major linear keys are sorted
    key_u = np.repeat(np.arange(n, dtype=np.int64), np.diff(U.indptr)) * n + U.indices
    key_v = np.repeat(np.arange(n, dtype=np.int64), np.diff(V.indptr)) * n + V.indices
    pos = np.searchsorted(key_u, key_v)
    pos_c = np.minimum(pos, max(key_u.size - 1, 0))
    inside = (pos < key_u.size) & (key_u[pos_c] == key_v) if key_u.size else np.zeros(key_v.size, bool)
    if not np.all(inside | (V.data == 0.0)):
        return None
    values = np.zeros(U.nnz)
    values[pos[inside]] = V.data[inside]
    return values


def _bound_masks(qp: QP) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``lb, ub`` (full), and masks: fixed (lb == ub), finite lb only-if-not-fixed, finite ub."""
    lb, ub = qp.lb_full, qp.ub_full
    fixed = lb == ub
    has_lb = np.isfinite(lb) & ~fixed
    has_ub = np.isfinite(ub) & ~fixed
    return lb, ub, fixed, has_lb, has_ub


def _import_backend(module: str, pip: str) -> Any:
    """The backend's module; raises SolverError with a pip hint if it is not installed."""
    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise SolverError(
            f"solver backend '{module}' is not installed: pip install {pip}"
        ) from err


def _stacked_rows(
    qp: QP, bounded: np.ndarray | None = None, inf: float = np.inf
) -> tuple[sp.csc_matrix, np.ndarray, np.ndarray]:
    """``l <= A z <= u`` with ``A = [A_eq; A_ineq; I_bounded]`` as one canonical CSC matrix.

    Equality rows have ``l = u = b_eq``, inequality rows ``l = -inf``; the rows of the
    identity for the variables of the mask ``bounded`` (none if None) carry their bounds.
    ``inf`` is the backend's infinity. ``l`` and ``u`` are empty when there are no rows.
    """
    blocks: list = []
    lo: list[np.ndarray] = []
    up: list[np.ndarray] = []
    if qp.n_eq:
        blocks.append(qp.A_eq)
        lo.append(qp.b_eq)
        up.append(qp.b_eq)
    if qp.n_ineq:
        blocks.append(qp.A_ineq)
        lo.append(np.full(qp.n_ineq, -inf))
        up.append(qp.b_ineq)
    if bounded is not None and bounded.any():
        blocks.append((np.flatnonzero(bounded), 1.0))
        lo.append(qp.lb_full[bounded])
        up.append(qp.ub_full[bounded])
    A = rows_to_csc(qp.n, blocks)
    lo_v = np.concatenate(lo) if blocks else np.zeros(0)
    up_v = np.concatenate(up) if blocks else np.zeros(0)
    return A, lo_v, up_v


def _make_solution(
    qp: QP,
    solver: str,
    status: str,
    z: Any,
    *,
    duals: tuple[Any, Any, Any] | None,
    iterations: int | None,
    setup_seconds: float,
    solve_seconds: float,
    raw: Any,
    backend_status: str,
    reported_dual_residual: float | None = None,
    reported_gap: float | None = None,
) -> QPSolution:
    """Assemble a :class:`QPSolution`, recomputing objective and residuals from ``z``."""
    if status in ("infeasible", "unbounded") or z is None:
        zz = None
    else:
        zz = np.array(z, dtype=np.float64).reshape(-1)
        if zz.shape != (qp.n,) or not np.isfinite(zz).all():
            zz = None
            if status in FOUND_STATUSES:
                status = "error"
    dual_eq = dual_ineq = dual_bounds = None
    if zz is None:
        objective, primal, dual_res, gap = None, float("inf"), None, None
    else:
        dual_res, gap = reported_dual_residual, reported_gap
        checked = None
        if duals is not None:
            dual_eq, dual_ineq, dual_bounds = (
                None if d is None else _readonly(np.array(d, dtype=np.float64)) for d in duals
            )
            # (a cone program's stationarity has its cone duals too: the backend's residual stands)
            if qp.soc is None and all(d is None or np.isfinite(d).all() for d in (dual_eq, dual_ineq, dual_bounds)):
                checked = (dual_eq, dual_ineq, dual_bounds)
        objective, primal, dual_mine, gap_mine = qp._measures(zz, checked)
        if checked is not None:
            dual_res, gap = dual_mine, gap_mine
        _readonly(zz)
    return QPSolution(
        solver=solver,
        status=status,
        z=zz,
        objective=objective,
        primal_residual=primal,
        dual_residual=dual_res,
        duality_gap=gap,
        iterations=iterations,
        setup_seconds=setup_seconds,
        solve_seconds=solve_seconds,
        raw=raw,
        dual_eq=dual_eq,
        dual_ineq=dual_ineq,
        dual_bounds=dual_bounds,
        backend_status=backend_status,
    )
