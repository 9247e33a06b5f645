"""Convex quadratic programs and one interface over Clarabel, OSQP and HiGHS.

A :class:`QP` is

    minimise    1/2 z'Pz + q'z + constant
    subject to  A_eq z = b_eq,   A_ineq z <= b_ineq,   lb <= z <= ub

and :func:`solve_qp` returns a :class:`QPSolution` whose objective and primal residual are
recomputed here from ``z`` (never taken from the backend), so that solutions of different
backends can be compared and verified. The design follows ``qpsolvers.solve_problem`` and
its ``Solution``, but calls the backends directly so that settings, warm starts and data
updates are under our control.

Dual sign convention (as in qpsolvers): at a KKT point

    P z + q + A_eq' dual_eq + A_ineq' dual_ineq + dual_bounds = 0,

with ``dual_ineq >= 0``, and ``dual_bounds`` negative where a lower bound is active and
positive where an upper bound is active.

:class:`QPWorkspace` keeps a backend's factorisation-ready data for sweeps in which only
the values of P (same sparsity) and q change, e.g. over gamma.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
import scipy.sparse as sp

from ._sparse import is_diagonal, rows_to_csc, transpose_times, triu_csc
from .errors import InputError, SolverError

__all__ = [
    "QP",
    "QPSolution",
    "QPWorkspace",
    "Backend",
    "SOLVERS",
    "STATUSES",
    "FOUND_STATUSES",
    "available_solvers",
    "solve_qp",
]

#: Every status a :class:`QPSolution` can have.
STATUSES = (
    "optimal",
    "inaccurate",
    "infeasible",
    "unbounded",
    "max_iterations",
    "time_limit",
    "error",
)
#: Statuses for which ``z`` is a usable (approximate) optimum.
FOUND_STATUSES = frozenset({"optimal", "inaccurate"})

# Relative tolerance of the cheap symmetry check of P.
_SYMMETRY_RTOL = 1e-10


# --------------------------------------------------------------------------------------
# Problem and solution types
# --------------------------------------------------------------------------------------


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _vector(value: Any, name: str, length: int | None, *, allow_inf: bool = False) -> np.ndarray:
    """A validated read-only 1-D float64 copy of ``value``; raises InputError naming ``name``."""
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(f"QP.{name}: expected a vector of numbers, got {type(value).__name__}") from err
    if a.ndim > 1:
        raise InputError(f"QP.{name}: expected a 1-D vector, got shape {a.shape}")
    a = a.reshape(-1)
    if length is not None and a.shape[0] != length:
        raise InputError(f"QP.{name}: expected length {length}, got {a.shape[0]}")
    if allow_inf and np.isnan(a).any():
        raise InputError(f"QP.{name}: contains NaN at index {int(np.flatnonzero(np.isnan(a))[0])}")
    if not allow_inf and not np.isfinite(a).all():
        i = int(np.flatnonzero(~np.isfinite(a))[0])
        raise InputError(f"QP.{name}: expected finite values, got {a[i]} at index {i}")
    return _readonly(a)


def _matrix(value: Any, name: str, fmt: str) -> sp.csc_matrix | sp.csr_matrix:
    """A float64 sparse copy of ``value`` in format ``fmt`` with sorted, summed indices.

    Explicit zeros are kept: they fix a sparsity pattern that later data updates can fill.
    """
    if sp.issparse(value) and value.format == fmt and value.dtype == np.float64:
        m = value.copy()  # already in shape: skip the conversion's checks
    else:
        try:
            m = sp.csc_matrix(value, dtype=np.float64) if fmt == "csc" else sp.csr_matrix(value, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise InputError(f"QP.{name}: expected a 2-D (sparse) matrix, got {type(value).__name__}") from err
        m = m.copy()
    m.sum_duplicates()  # also sorts the indices
    if not np.isfinite(m.data).all():
        raise InputError(f"QP.{name}: contains non-finite entries")
    return m


@dataclass(frozen=True)
class QP:
    """A convex quadratic program.

    minimise ``1/2 z'Pz + q'z + constant`` subject to ``A_eq z = b_eq``,
    ``A_ineq z <= b_ineq`` and ``lb <= z <= ub``.

    Parameters
    ----------
    P : scipy.sparse matrix, shape (n, n)
        Symmetric positive semidefinite, both triangles stored. Stored as CSC; explicit
        zeros are kept (they reserve pattern entries for :class:`QPWorkspace` updates).
        Symmetry is checked; positive semidefiniteness is not (too expensive).
    q : array, shape (n,)
    constant : float
        Added to the objective.
    A_eq, b_eq : sparse (n_eq, n) stored as CSR, and array (n_eq,), or both None.
    A_ineq, b_ineq : sparse (n_ineq, n) stored as CSR, and array (n_ineq,), or both None.
    lb, ub : array (n,) or None
        Bounds; ``-inf`` / ``+inf`` entries mean unbounded. None means no bound at all.

    Raises
    ------
    InputError
        On a shape mismatch, non-finite data, asymmetric P or ``lb > ub``.
    """

    P: sp.csc_matrix
    q: np.ndarray
    constant: float = 0.0
    A_eq: sp.csr_matrix | None = None
    b_eq: np.ndarray | None = None
    A_ineq: sp.csr_matrix | None = None
    b_ineq: np.ndarray | None = None
    lb: np.ndarray | None = None
    ub: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not (sp.issparse(self.P) or isinstance(self.P, np.ndarray)):
            raise InputError(f"QP.P: expected a sparse matrix, got {type(self.P).__name__}")
        P = _matrix(self.P, "P", "csc")
        if P.shape[0] != P.shape[1]:
            raise InputError(f"QP.P: expected a square matrix, got shape {P.shape}")
        n = P.shape[0]
        if P.nnz and not is_diagonal(P):
            # O(nnz) check; the tolerance is relative to the largest entry.
            asym = abs(P - P.T).max() if P.nnz else 0.0
            scale = max(1.0, float(np.abs(P.data).max()))
            if asym > _SYMMETRY_RTOL * scale:
                raise InputError(
                    f"QP.P: expected a symmetric matrix (both triangles), max |P - P'| = {asym:.3g}"
                )
        object.__setattr__(self, "P", P)
        object.__setattr__(self, "q", _vector(self.q, "q", n))
        c = float(self.constant)
        if not np.isfinite(c):
            raise InputError(f"QP.constant: expected a finite number, got {self.constant}")
        object.__setattr__(self, "constant", c)
        for a_name, b_name in (("A_eq", "b_eq"), ("A_ineq", "b_ineq")):
            A, b = getattr(self, a_name), getattr(self, b_name)
            if (A is None) != (b is None):
                raise InputError(f"QP.{a_name} and QP.{b_name}: give both or neither")
            if A is None:
                continue
            A = _matrix(A, a_name, "csr")
            if A.shape[1] != n:
                raise InputError(f"QP.{a_name}: expected {n} columns (len(q)), got shape {A.shape}")
            object.__setattr__(self, a_name, A)
            object.__setattr__(self, b_name, _vector(b, b_name, A.shape[0]))
        for name in ("lb", "ub"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, _vector(v, name, n, allow_inf=True))
        lb, ub = self.lb, self.ub
        if lb is not None and (lb == np.inf).any():
            i = int(np.flatnonzero(lb == np.inf)[0])
            raise InputError(f"QP.lb: expected lb < +inf, got +inf at index {i}")
        if ub is not None and (ub == -np.inf).any():
            i = int(np.flatnonzero(ub == -np.inf)[0])
            raise InputError(f"QP.ub: expected ub > -inf, got -inf at index {i}")
        if lb is not None and ub is not None and (lb > ub).any():
            i = int(np.flatnonzero(lb > ub)[0])
            raise InputError(f"QP.lb/ub: expected lb <= ub, got lb[{i}] = {lb[i]} > ub[{i}] = {ub[i]}")

    @property
    def n(self) -> int:
        """Number of variables."""
        return int(self.q.shape[0])

    @property
    def n_eq(self) -> int:
        """Number of equality rows."""
        return 0 if self.A_eq is None else int(self.A_eq.shape[0])

    @property
    def n_ineq(self) -> int:
        """Number of inequality rows."""
        return 0 if self.A_ineq is None else int(self.A_ineq.shape[0])

    @property
    def lb_full(self) -> np.ndarray:
        """Lower bounds with ``-inf`` where there is none."""
        return self.lb if self.lb is not None else np.full(self.n, -np.inf)

    @property
    def ub_full(self) -> np.ndarray:
        """Upper bounds with ``+inf`` where there is none."""
        return self.ub if self.ub is not None else np.full(self.n, np.inf)

    def _check_z(self, z: Any) -> np.ndarray:
        z = np.asarray(z, dtype=np.float64)
        if z.shape != (self.n,):
            raise InputError(f"z: expected shape ({self.n},), got {z.shape}")
        return z

    def objective(self, z: np.ndarray) -> float:
        """``1/2 z'Pz + q'z + constant`` at ``z``."""
        z = self._check_z(z)
        return float(0.5 * z @ (self.P @ z) + self.q @ z + self.constant)

    def residuals(self, z: np.ndarray) -> tuple[float, float, float]:
        """Largest violations at ``z``: ``(equality, inequality, bound)``, each >= 0.

        Equality: ``max |A_eq z - b_eq|``; inequality: ``max(A_ineq z - b_ineq)^+``;
        bound: ``max(lb - z, z - ub)^+``. Zero where there are no such constraints.
        """
        z = self._check_z(z)
        eq = float(np.max(np.abs(self.A_eq @ z - self.b_eq), initial=0.0)) if self.n_eq else 0.0
        ineq = float(np.max(self.A_ineq @ z - self.b_ineq, initial=0.0)) if self.n_ineq else 0.0
        bound = 0.0
        if self.lb is not None:
            bound = max(bound, float(np.max(self.lb - z, initial=0.0)))
        if self.ub is not None:
            bound = max(bound, float(np.max(z - self.ub, initial=0.0)))
        return eq, ineq, bound

    def primal_residual(self, z: np.ndarray) -> float:
        """Largest constraint or bound violation at ``z``."""
        return max(self.residuals(z))

    def dual_residual(
        self,
        z: np.ndarray,
        dual_eq: np.ndarray | None,
        dual_ineq: np.ndarray | None,
        dual_bounds: np.ndarray | None,
    ) -> float:
        """``max |P z + q + A_eq' y + A_ineq' w + s|`` (stationarity of the Lagrangian)."""
        g = self.P @ z + self.q
        if self.n_eq and dual_eq is not None:
            g = g + transpose_times(self.A_eq, dual_eq)
        if self.n_ineq and dual_ineq is not None:
            g = g + transpose_times(self.A_ineq, dual_ineq)
        if dual_bounds is not None:
            g = g + dual_bounds
        return float(np.max(np.abs(g), initial=0.0))

    def duality_gap(
        self,
        z: np.ndarray,
        dual_eq: np.ndarray | None,
        dual_ineq: np.ndarray | None,
        dual_bounds: np.ndarray | None,
    ) -> float:
        """``|z'Pz + q'z + b_eq'y + b_ineq'w + ub's+ + lb's-|`` as in qpsolvers.

        Bound multipliers on the side of an infinite bound are ignored (they should be zero
        and are numerical noise in backends that give a free side to a bound row).
        """
        gap = float(z @ (self.P @ z) + self.q @ z)
        if self.n_eq and dual_eq is not None:
            gap += float(self.b_eq @ dual_eq)
        if self.n_ineq and dual_ineq is not None:
            gap += float(self.b_ineq @ dual_ineq)
        if dual_bounds is not None:
            ub, lb = self.ub_full, self.lb_full
            up = np.isfinite(ub)
            lo = np.isfinite(lb)
            gap += float(ub[up] @ np.maximum(dual_bounds[up], 0.0))
            gap += float(lb[lo] @ np.minimum(dual_bounds[lo], 0.0))
        return abs(gap)


@dataclass(frozen=True)
class QPSolution:
    """The result of one solve.

    ``objective`` (including the constant) and ``primal_residual`` are computed here from
    ``z``; ``dual_residual`` and ``duality_gap`` too where the backend gives duals (else as
    the backend reports them, or None). ``raw`` is the backend's own result object.
    """

    solver: str
    status: str
    z: np.ndarray | None
    objective: float | None
    primal_residual: float
    dual_residual: float | None
    duality_gap: float | None
    iterations: int | None
    setup_seconds: float
    solve_seconds: float
    raw: Any = field(default=None, repr=False, compare=False)
    dual_eq: np.ndarray | None = field(default=None, repr=False)
    dual_ineq: np.ndarray | None = field(default=None, repr=False)
    dual_bounds: np.ndarray | None = field(default=None, repr=False)
    backend_status: str = ""

    @property
    def found(self) -> bool:
        """Whether ``z`` is an (approximate) optimum: status optimal or inaccurate."""
        return self.status in FOUND_STATUSES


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
        objective = qp.objective(zz)
        primal = qp.primal_residual(zz)
        dual_res, gap = reported_dual_residual, reported_gap
        if duals is not None:
            dual_eq, dual_ineq, dual_bounds = (
                None if d is None else _readonly(np.array(d, dtype=np.float64)) for d in duals
            )
            if all(d is None or np.isfinite(d).all() for d in (dual_eq, dual_ineq, dual_bounds)):
                dual_res = qp.dual_residual(zz, dual_eq, dual_ineq, dual_bounds)
                gap = qp.duality_gap(zz, dual_eq, dual_ineq, dual_bounds)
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


# --------------------------------------------------------------------------------------
# Shared construction helpers
# --------------------------------------------------------------------------------------


def _triu_pattern(P: sp.csc_matrix, pattern: sp.spmatrix | None) -> sp.csc_matrix:
    """Upper triangle of P (CSC, sorted), on the union of P's pattern and ``pattern``.

    Entries only in ``pattern`` are explicit zeros, reserved for later value updates.
    """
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
    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise SolverError(
            f"solver backend '{module}' is not installed: pip install {pip}"
        ) from err


# --------------------------------------------------------------------------------------
# Backend sessions
# --------------------------------------------------------------------------------------


class _Session:
    """A backend's problem, set up once and solvable repeatedly with new P values / q.

    Subclasses implement ``_setup`` (build the backend's data from ``self.qp``),
    ``update`` (new P values / q in place) and ``solve`` (one solve of the current data).
    ``self.U`` is the upper triangle of P on the reserved pattern (explicit zeros kept);
    ``P_values`` passed to ``update`` are values on that pattern.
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
        self.U = _triu_pattern(qp.P, P_pattern)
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


class _ClarabelSession(_Session):
    """Clarabel: cones [ZeroCone(eq + fixed); NonnegativeCone(ineq + finite bounds)]."""

    name = "clarabel"

    _STATUS = {
        "Solved": "optimal",
        "AlmostSolved": "inaccurate",
        "PrimalInfeasible": "infeasible",
        "AlmostPrimalInfeasible": "infeasible",
        "DualInfeasible": "unbounded",
        "AlmostDualInfeasible": "unbounded",
        "MaxIterations": "max_iterations",
        "MaxTime": "time_limit",
    }

    def _setup(self) -> None:
        clarabel = _import_backend("clarabel", "clarabel")
        self._clarabel = clarabel
        qp = self.qp
        n = qp.n
        lb, ub, fixed, has_lb, has_ub = _bound_masks(qp)
        self._fixed, self._has_lb, self._has_ub = fixed, has_lb, has_ub
        zero_blocks: list = []
        zero_b = []
        if qp.n_eq:
            zero_blocks.append(qp.A_eq)
            zero_b.append(qp.b_eq)
        if fixed.any():
            zero_blocks.append((np.flatnonzero(fixed), 1.0))
            zero_b.append(lb[fixed])
        nn_blocks: list = []
        nn_b = []
        if qp.n_ineq:
            nn_blocks.append(qp.A_ineq)
            nn_b.append(qp.b_ineq)
        if has_ub.any():
            nn_blocks.append((np.flatnonzero(has_ub), 1.0))
            nn_b.append(ub[has_ub])
        if has_lb.any():
            nn_blocks.append((np.flatnonzero(has_lb), -1.0))
            nn_b.append(-lb[has_lb])
        self._n_zero = sum(b.size for b in zero_b)
        self._n_nn = sum(b.size for b in nn_b)
        blocks = zero_blocks + nn_blocks
        A = rows_to_csc(n, blocks)
        b = np.concatenate(zero_b + nn_b) if blocks else np.zeros(0)
        cones = []
        if self._n_zero:
            cones.append(clarabel.ZeroConeT(self._n_zero))
        if self._n_nn:
            cones.append(clarabel.NonnegativeConeT(self._n_nn))
        s = self._clarabel_settings()
        self._A, self._b, self._cones, self._s = A, b, cones, s
        try:
            self._solver = clarabel.DefaultSolver(self.U, np.array(qp.q), A, b, cones, s)
        except Exception as err:  # the Rust side raises plain Python exceptions
            raise SolverError(f"Clarabel setup failed: {err}") from err

    def _clarabel_settings(self, **overrides: Any) -> Any:
        """Clarabel's settings object: our defaults, then the caller's, then ``overrides``."""
        s = self._clarabel.DefaultSettings()
        s.verbose = self.verbose
        # Presolve only drops rows with huge b (we never build those) and forbids updates.
        s.presolve_enable = False
        s.input_sparse_dropzeros = False
        for key, value in self.settings.items():
            if not hasattr(s, key):
                raise InputError(f"settings: unknown Clarabel setting '{key}'")
            try:
                setattr(s, key, value)
            except (TypeError, ValueError) as err:
                raise InputError(f"settings: bad value for Clarabel setting '{key}': {value!r}") from err
        for key, value in overrides.items():
            setattr(s, key, value)
        return s

    def update(self, qp: QP, P_values: np.ndarray | None, q_changed: bool) -> None:
        self.qp = qp
        kw: dict[str, Any] = {}
        if P_values is not None:
            kw["P"] = P_values
        if q_changed:
            kw["q"] = np.array(qp.q)
        if not kw:
            return
        if not self._solver.is_data_update_allowed():
            self.U = _triu_pattern(qp.P, self.U)
            t0 = time.perf_counter()
            self._setup()
            self.setup_seconds = time.perf_counter() - t0
            return
        try:
            self._solver.update(**kw)
        except Exception as err:
            raise SolverError(f"Clarabel data update failed: {err}") from err

    #: Clarabel statuses after which one retry without equilibration is made.
    _RETRY = ("MaxIterations", "InsufficientProgress", "NumericalError")

    def solve(self, warm_start: np.ndarray | QPSolution | None = None) -> QPSolution:
        # Interior point: no warm start.
        t0 = time.perf_counter()
        try:
            sol = self._solver.solve()
        except Exception as err:
            raise SolverError(f"Clarabel solve failed: {err}") from err
        final = backend_status = str(sol.status)
        iterations = int(sol.iterations)
        if final in self._RETRY and self._s.equilibrate_enable and "equilibrate_enable" not in self.settings:
            # Measured: on some small problems with purely linear variables (zero P
            # diagonal) Clarabel's Ruiz equilibration stalls the iterations (200 without
            # progress), while the same problem without it solves in about 10. Retry once.
            again = self._solve_unequilibrated()
            if again is not None:
                iterations += int(again.iterations)
                if str(again.status) in ("Solved", "AlmostSolved"):
                    sol, final = again, str(again.status)
                    backend_status = f"{backend_status}, then {final} without equilibration"
        solve_s = time.perf_counter() - t0
        status = self._STATUS.get(final, "error")
        qp = self.qp
        zdual = np.asarray(sol.z, dtype=np.float64)
        duals = None
        if zdual.size == self._n_zero + self._n_nn:
            k = 0
            dual_eq = zdual[k : k + qp.n_eq] if qp.n_eq else None
            k += qp.n_eq
            bounds = np.zeros(qp.n)
            nf = int(self._fixed.sum())
            bounds[self._fixed] = zdual[k : k + nf]
            k += nf
            dual_ineq = zdual[k : k + qp.n_ineq] if qp.n_ineq else None
            k += qp.n_ineq
            nu = int(self._has_ub.sum())
            bounds[self._has_ub] += zdual[k : k + nu]
            k += nu
            nl = int(self._has_lb.sum())
            bounds[self._has_lb] -= zdual[k : k + nl]
            duals = (dual_eq, dual_ineq, bounds)
        return _make_solution(
            qp,
            self.name,
            status,
            sol.x,
            duals=duals,
            iterations=iterations,
            setup_seconds=self.setup_seconds,
            solve_seconds=solve_s,
            raw=sol,
            backend_status=backend_status,
            reported_dual_residual=float(sol.r_dual),
        )

    def _solve_unequilibrated(self) -> Any:
        """The current data solved again with equilibration off (None if that fails to run)."""
        U = _triu_pattern(self.qp.P, self.U)  # self.qp is the current data (see update)
        s = self._clarabel_settings(equilibrate_enable=False)
        try:
            return self._clarabel.DefaultSolver(U, np.array(self.qp.q), self._A, self._b, self._cones, s).solve()
        except Exception:  # the caller reports the first solve's status
            return None


class _OSQPSession(_Session):
    """OSQP 1.x: ``l <= [A_eq; A_ineq; I_bounded] z <= u``, tight tolerances, polishing."""

    name = "osqp"

    #: Defaults tighter than OSQP's own (1e-3) so that its answers match Clarabel's.
    DEFAULTS: Mapping[str, Any] = {
        "eps_abs": 1e-7,
        "eps_rel": 1e-7,
        "polishing": True,
        "max_iter": 100_000,
    }

    def _setup(self) -> None:
        osqp = _import_backend("osqp", "osqp")
        self._osqp = osqp
        qp = self.qp
        n = qp.n
        lb, ub = qp.lb_full, qp.ub_full
        self._bounded = np.isfinite(lb) | np.isfinite(ub)
        blocks, lo, up = [], [], []
        if qp.n_eq:
            blocks.append(qp.A_eq)
            lo.append(qp.b_eq)
            up.append(qp.b_eq)
        if qp.n_ineq:
            blocks.append(qp.A_ineq)
            lo.append(np.full(qp.n_ineq, -np.inf))
            up.append(qp.b_ineq)
        if self._bounded.any():
            blocks.append((np.flatnonzero(self._bounded), 1.0))
            lo.append(lb[self._bounded])
            up.append(ub[self._bounded])
        A = rows_to_csc(n, blocks)
        lo_v = np.concatenate(lo) if blocks else np.zeros(0)
        up_v = np.concatenate(up) if blocks else np.zeros(0)
        opts = {**self.DEFAULTS, "verbose": self.verbose, **self.settings}
        solver = osqp.OSQP()
        try:
            solver.setup(P=self.U, q=np.array(qp.q), A=A, l=lo_v, u=up_v, **opts)
        except ValueError as err:
            if "settings" in str(err).lower():
                raise InputError(f"settings: {err} for OSQP") from err
            raise SolverError(f"OSQP setup failed: {err}") from err
        except Exception as err:
            raise SolverError(f"OSQP setup failed: {err}") from err
        self._solver = solver
        self._m = A.shape[0]
        self._rho0 = float(solver.settings.rho)

    def update(self, qp: QP, P_values: np.ndarray | None, q_changed: bool) -> None:
        self.qp = qp
        kw: dict[str, Any] = {}
        if P_values is not None:
            kw["Px"] = P_values
        if q_changed:
            kw["q"] = np.array(qp.q)
        if kw:
            try:
                self._solver.update(**kw)
                # rho adapted to the old data slows the new solve down: start afresh
                self._solver.update_settings(rho=self._rho0)
            except Exception as err:
                raise SolverError(f"OSQP data update failed: {err}") from err

    def reset_warm_start(self) -> None:
        """Start the next solve from zero instead of the previous solution."""
        self._solver.warm_start(x=np.zeros(self.qp.n), y=np.zeros(self._m))

    def _warm_vectors(self, warm_start: Any) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Primal (and, from a QPSolution with duals, dual) start vectors for OSQP."""
        qp = self.qp
        if warm_start is None:
            return None, None
        sol = warm_start if isinstance(warm_start, QPSolution) else None
        if sol is not None:
            if sol.z is None:
                return None, None
            warm_start = sol.z
        x0 = np.asarray(warm_start, dtype=np.float64)
        if x0.shape != (qp.n,):
            raise InputError(f"warm_start: expected shape ({qp.n},), got {x0.shape}")
        y0 = None
        if sol is not None and sol.dual_bounds is not None:
            parts = []
            if qp.n_eq:
                parts.append(sol.dual_eq if sol.dual_eq is not None else np.zeros(qp.n_eq))
            if qp.n_ineq:
                parts.append(sol.dual_ineq if sol.dual_ineq is not None else np.zeros(qp.n_ineq))
            parts.append(np.asarray(sol.dual_bounds)[self._bounded])
            y0 = np.concatenate(parts)
            if y0.shape != (self._m,):
                y0 = None
        return x0, y0

    def solve(self, warm_start: np.ndarray | QPSolution | None = None) -> QPSolution:
        qp = self.qp
        x0, y0 = self._warm_vectors(warm_start)
        t0 = time.perf_counter()
        try:
            if x0 is not None:
                self._solver.warm_start(x=x0, y=y0)
            res = self._solver.solve(raise_error=False)
        except InputError:
            raise
        except Exception as err:
            raise SolverError(f"OSQP solve failed: {err}") from err
        solve_s = time.perf_counter() - t0
        S = self._osqp.SolverStatus
        code = res.info.status_val
        if code == S.OSQP_SOLVED:
            status = "optimal"
        elif code == S.OSQP_SOLVED_INACCURATE:
            status = "inaccurate"
        elif code in (S.OSQP_PRIMAL_INFEASIBLE, S.OSQP_PRIMAL_INFEASIBLE_INACCURATE):
            status = "infeasible"
        elif code in (S.OSQP_DUAL_INFEASIBLE, S.OSQP_DUAL_INFEASIBLE_INACCURATE):
            status = "unbounded"
        elif code == S.OSQP_MAX_ITER_REACHED:
            status = "max_iterations"
        elif code == S.OSQP_TIME_LIMIT_REACHED:
            status = "time_limit"
        else:
            status = "error"
        y = np.asarray(res.y, dtype=np.float64)
        duals = None
        if y.size == self._m:
            k = 0
            dual_eq = y[: qp.n_eq] if qp.n_eq else None
            k += qp.n_eq
            dual_ineq = y[k : k + qp.n_ineq] if qp.n_ineq else None
            k += qp.n_ineq
            bounds = np.zeros(qp.n)
            bounds[self._bounded] = y[k:]
            duals = (dual_eq, dual_ineq, bounds)
        return _make_solution(
            qp,
            self.name,
            status,
            res.x,
            duals=duals,
            iterations=int(res.info.iter),
            setup_seconds=self.setup_seconds,
            solve_seconds=solve_s,
            raw=res,
            backend_status=str(res.info.status),
            reported_dual_residual=float(res.info.dual_res),
            reported_gap=float(res.info.duality_gap),
        )


_HIGHS_BANNER_SHOWN = False


class _HiGHSSession(_Session):
    """HiGHS: an LP with rows [A_eq; A_ineq] and a lower-triangular column-wise Hessian.

    HiGHS minimises ``c'x + 1/2 x'Qx`` with Q given as its lower triangle in CSC
    (``HessianFormat.kTriangular``). Every solve builds a fresh model (no data updates).
    """

    name = "highs"

    def _setup(self) -> None:
        self._highspy = _import_backend("highspy", "highspy")
        # Data are built per solve from self.qp; nothing to keep.

    def update(self, qp: QP, P_values: np.ndarray | None, q_changed: bool) -> None:
        self.qp = qp

    def _new_highs(self) -> Any:
        global _HIGHS_BANNER_SHOWN
        highspy = self._highspy
        if self.verbose or _HIGHS_BANNER_SHOWN:
            return highspy.Highs()
        # The C++ constructor prints a banner to stdout once per process, before any
        # option can be set; hide it at the file-descriptor level.
        _HIGHS_BANNER_SHOWN = True
        try:
            sys.stdout.flush()
            saved = os.dup(1)
        except (OSError, ValueError, AttributeError):
            return highspy.Highs()
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(devnull, 1)
                return highspy.Highs()
            finally:
                os.dup2(saved, 1)
                os.close(devnull)
        finally:
            os.close(saved)

    def _build(self) -> tuple[Any, float]:
        highspy = self._highspy
        qp = self.qp
        n = qp.n
        t0 = time.perf_counter()
        h = self._new_highs()
        h.setOptionValue("output_flag", self.verbose)
        for key, value in self.settings.items():
            status = h.setOptionValue(key, value)
            if status != highspy.HighsStatus.kOk:
                raise InputError(f"settings: unknown HiGHS option or bad value: {key} = {value!r}")
        inf = highspy.kHighsInf
        lp = highspy.HighsLp()
        lp.num_col_ = n
        lp.col_cost_ = np.array(qp.q)
        lp.col_lower_ = np.where(np.isfinite(qp.lb_full), qp.lb_full, -inf)
        lp.col_upper_ = np.where(np.isfinite(qp.ub_full), qp.ub_full, inf)
        lp.offset_ = qp.constant
        blocks, lo, up = [], [], []
        if qp.n_eq:
            blocks.append(qp.A_eq)
            lo.append(qp.b_eq)
            up.append(qp.b_eq)
        if qp.n_ineq:
            blocks.append(qp.A_ineq)
            lo.append(np.full(qp.n_ineq, -inf))
            up.append(qp.b_ineq)
        m = qp.n_eq + qp.n_ineq
        lp.num_row_ = m
        if blocks:
            A = rows_to_csc(n, blocks)
            lp.row_lower_ = np.concatenate(lo)
            lp.row_upper_ = np.concatenate(up)
            lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
            lp.a_matrix_.num_col_ = n
            lp.a_matrix_.num_row_ = m
            lp.a_matrix_.start_ = A.indptr.astype(np.int32)
            lp.a_matrix_.index_ = A.indices.astype(np.int32)
            lp.a_matrix_.value_ = A.data
        else:
            lp.a_matrix_.num_col_ = n
            lp.a_matrix_.start_ = np.zeros(n + 1, dtype=np.int32)
        model = highspy.HighsModel()
        model.lp_ = lp
        # Lower triangle, column-wise; explicit zeros dropped (HiGHS wants true nonzeros).
        L = sp.tril(qp.P, format="csc")
        L.eliminate_zeros()
        L.sort_indices()
        if L.nnz:
            hess = highspy.HighsHessian()
            hess.dim_ = n
            hess.format_ = highspy.HessianFormat.kTriangular
            hess.start_ = L.indptr.astype(np.int32)
            hess.index_ = L.indices.astype(np.int32)
            hess.value_ = L.data
            model.hessian_ = hess
        status = h.passModel(model)
        if status == highspy.HighsStatus.kError:
            raise SolverError("HiGHS rejected the model (passModel returned kError)")
        return h, time.perf_counter() - t0

    def solve(self, warm_start: np.ndarray | QPSolution | None = None) -> QPSolution:
        # warm_start is ignored: HiGHS's QP solver takes no primal start here.
        highspy = self._highspy
        qp = self.qp
        h, setup_s = self._build()
        t0 = time.perf_counter()
        try:
            h.run()
            model_status = h.getModelStatus()
            MS = highspy.HighsModelStatus
            if model_status == MS.kUnboundedOrInfeasible:
                # presolve cannot tell which; the solver proper can
                h.setOptionValue("presolve", "off")
                h.run()
                model_status = h.getModelStatus()
        except Exception as err:
            raise SolverError(f"HiGHS solve failed: {err}") from err
        solve_s = time.perf_counter() - t0
        info = h.getInfo()
        status = {
            MS.kOptimal: "optimal",
            MS.kInfeasible: "infeasible",
            MS.kUnbounded: "unbounded",
            MS.kIterationLimit: "max_iterations",
            MS.kTimeLimit: "time_limit",
        }.get(model_status, "error")
        sol = h.getSolution()
        z = np.asarray(sol.col_value, dtype=np.float64) if sol.value_valid else None
        duals = None
        if z is not None and sol.dual_valid:
            # HiGHS: Qx + c - A'row_dual - col_dual = 0  ->  our duals are the negatives
            row_dual = -np.asarray(sol.row_dual, dtype=np.float64)
            dual_eq = row_dual[: qp.n_eq] if qp.n_eq else None
            dual_ineq = row_dual[qp.n_eq :] if qp.n_ineq else None
            duals = (dual_eq, dual_ineq, -np.asarray(sol.col_dual, dtype=np.float64))
        iterations = int(
            max(info.simplex_iteration_count, 0)
            + max(info.ipm_iteration_count, 0)
            + max(info.qp_iteration_count, 0)
            + max(info.pdlp_iteration_count, 0)
        )
        return _make_solution(
            qp,
            self.name,
            status,
            z,
            duals=duals,
            iterations=iterations,
            setup_seconds=setup_s,
            solve_seconds=solve_s,
            raw=h,
            backend_status=h.modelStatusToString(model_status),
            reported_dual_residual=float(info.max_dual_infeasibility),
        )


# --------------------------------------------------------------------------------------
# Registry and public functions
# --------------------------------------------------------------------------------------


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
        The session class (set up once, re-solved after data updates).
    """

    name: str
    module: str
    pip: str
    session: type[_Session] = field(repr=False)

    def open(
        self,
        qp: QP,
        *,
        settings: Mapping[str, Any] | None = None,
        verbose: bool = False,
        P_pattern: sp.spmatrix | None = None,
    ) -> _Session:
        """Set the backend up on ``qp``."""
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


# The one place to add a backend.
SOLVERS: Mapping[str, Backend] = {
    b.name: b
    for b in (
        Backend("clarabel", "clarabel", "clarabel", _ClarabelSession),
        Backend("osqp", "osqp", "osqp", _OSQPSession),
        Backend("highs", "highspy", "highspy", _HiGHSSession),
    )
}


def available_solvers() -> list[str]:
    """Names of the registered backends whose module is installed."""
    return [name for name, b in SOLVERS.items() if b.is_available()]


def _backend(solver: str) -> Backend:
    try:
        return SOLVERS[solver]
    except (KeyError, TypeError) as err:
        raise InputError(
            f"solver: unknown solver {solver!r}; expected one of {', '.join(SOLVERS)}"
            f" (installed: {', '.join(available_solvers()) or 'none'})"
        ) from err


def _check_qp(qp: Any) -> QP:
    if not isinstance(qp, QP):
        raise InputError(f"qp: expected a bimodal.solvers.QP, got {type(qp).__name__}")
    return qp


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
        A key of :data:`SOLVERS`: ``"clarabel"`` (interior point, default), ``"osqp"``
        (ADMM, tolerances 1e-7 and polishing by default) or ``"highs"``.
    settings : mapping, optional
        Backend options overriding ours (Clarabel ``DefaultSettings`` attributes, OSQP
        setup keywords, HiGHS option names).
    warm_start : array (n,) or QPSolution, optional
        Start for OSQP (ignored by the interior-point Clarabel and by HiGHS): a primal
        vector, or a previous solution of a QP with the same constraints, whose duals are
        used too (a primal start alone helps ADMM little).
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
    return _backend(solver)(qp, settings=settings, warm_start=warm_start, verbose=verbose)


class QPWorkspace:
    """A backend set up once for a sweep in which only P's values and q change.

    OSQP and Clarabel update their data in place (``update(Px=..., q=...)``,
    ``DefaultSolver.update(P=..., q=...)``) and keep their symbolic factorisation; HiGHS
    solves afresh. A new P must have its nonzeros inside the pattern the workspace was
    built on (the union of ``qp.P``'s pattern, explicit zeros included, and
    ``P_pattern``); otherwise the backend is set up again on the wider pattern.

    Parameters
    ----------
    qp : QP
    solver : str
    settings : mapping, optional
    verbose : bool
    P_pattern : sparse matrix, optional
        Extra entries to reserve in P's pattern, e.g. the pattern of P at gamma > 0 when
        starting a sweep at gamma = 0 where P = 0.

    Examples
    --------
    >>> ws = QPWorkspace(qp, "osqp")                          # doctest: +SKIP
    >>> sols = [ws.solve(P=P_of(g), q=q_of(g)) for g in gammas]  # doctest: +SKIP
    """

    def __init__(
        self,
        qp: QP,
        solver: str = "clarabel",
        settings: Mapping[str, Any] | None = None,
        *,
        verbose: bool = False,
        P_pattern: sp.spmatrix | None = None,
    ) -> None:
        self.backend = _backend(solver)
        self.qp = _check_qp(qp)
        self._session = self.backend.open(qp, settings=settings, verbose=verbose, P_pattern=P_pattern)
        self.last: QPSolution | None = None
        self.rebuilds = 0

    @property
    def solver(self) -> str:
        """The backend's name."""
        return self.backend.name

    def solve(
        self,
        P: sp.spmatrix | None = None,
        q: np.ndarray | None = None,
        warm_start: bool | np.ndarray | QPSolution = True,
    ) -> QPSolution:
        """Solve with new P (full symmetric, same pattern) and/or q, else the current data.

        Parameters
        ----------
        P, q : optional
            New objective data; the constraints, bounds and constant are kept.
        warm_start : bool, array or QPSolution
            True: start from the previous solution (primal and dual) where the backend
            can (OSQP); False: start cold; an array or solution: start from it. Only
            OSQP uses it, and it pays only when the data change little between solves
            (measured on a 10-step sweep of an n = 2000 QP scaling P and q by up to 2x:
            9,500 iterations warm vs 7,900 cold). After a data update OSQP's rho is
            reset either way.

        Returns
        -------
        QPSolution
            For the updated QP (``self.qp``).
        """
        changes: dict[str, Any] = {}
        if P is not None:
            changes["P"] = P
        if q is not None:
            changes["q"] = q
        session = self._session
        if changes:
            new_qp = dataclasses.replace(self.qp, **changes)
            P_values = None
            if P is not None:
                P_values = _values_on_pattern(session.U, new_qp.P)
                if P_values is None:
                    # new entries outside the pattern: set up again on the union
                    session = self.backend.open(
                        new_qp, settings=session.settings, verbose=session.verbose, P_pattern=session.U
                    )
                    self._session = session
                    self.rebuilds += 1
            if session.qp is not new_qp:
                session.update(new_qp, P_values, q is not None)
            self.qp = new_qp
        x0: np.ndarray | QPSolution | None = None
        if isinstance(warm_start, (np.ndarray, QPSolution)):
            x0 = warm_start
        elif warm_start is True:
            if self.last is not None and self.last.found:
                x0 = self.last
        elif isinstance(session, _OSQPSession):
            session.reset_warm_start()
        sol = session.solve(x0)
        self.last = sol
        return sol
