"""The convex quadratic program and the solution every backend returns.

A :class:`QP` is

    minimise    1/2 z'Pz + q'z + constant
    subject to  A_eq z = b_eq,   A_ineq z <= b_ineq,   lb <= z <= ub
                [b_soc - A_soc z]_k in SOC(d_k)  for every block k     (optional)

with second-order cone rows (:class:`SOCRows`; SOC(d) = {s in R^d : s_0 >= ||s_1:||}) only
where a convex piecewise-linear latency needs them (SPEC section 9): a second-order cone
program, which only backends declaring ``cones`` accept.

validated and normalised on construction (sparse formats, read-only float64 vectors). Its
methods compute the objective and the residuals that a :class:`QPSolution` reports, from
``z`` itself, never from a backend, so that solutions of different backends can be
compared and verified.

Dual sign convention (as in qpsolvers): at a KKT point

    P z + q + A_eq' dual_eq + A_ineq' dual_ineq + dual_bounds = 0,

with ``dual_ineq >= 0``, and ``dual_bounds`` negative where a lower bound is active and
positive where an upper bound is active.

Notes
-----
This module imports no backend; the backends' conversions are in
:mod:`bimodal.solvers._convert`.
"""

from __future__ import annotations

import copy
import math

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from .._arrays import dot
from .._sparse import is_diagonal, transpose_times
from ..errors import InputError

__all__ = ["QP", "QPSolution", "SOCRows", "STATUSES", "FOUND_STATUSES"]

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


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _read_only(*arrays: np.ndarray) -> bool:
    """Whether every one of ``arrays`` is a read-only, contiguous numpy array: frozen (the
    layouts' rows and bounds, a problem's objective), which this package takes as a promise
    that it does not change, so a QP shares it instead of copying it."""
    for a in arrays:
        if not (isinstance(a, np.ndarray) and not a.flags.writeable and a.flags.c_contiguous):
            return False
    return True


def _vector(value: Any, name: str, length: int | None, *, allow_inf: bool = False) -> np.ndarray:
    """A validated read-only 1-D float64 copy of ``value`` (``value`` itself if it is one
    already, read-only); raises InputError naming ``name``."""
    if _read_only(value) and value.dtype == np.float64 and value.ndim == 1:
        a = value
    else:
        try:
            a = np.array(value, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise InputError(f"QP.{name}: expected a vector of numbers, got {type(value).__name__}") from err
    if a.ndim > 1:
        raise InputError(f"QP.{name}: expected a 1-D vector, got shape {a.shape}")
    if a.ndim == 0:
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
    """A float64 sparse copy of ``value`` in format ``fmt`` with sorted, summed indices
    (``value`` itself if it is one already, with read-only arrays: see :func:`_read_only`).

    Explicit zeros are kept: they fix a sparsity pattern that later data updates can fill.
    """
    if sp.issparse(value) and value.format == fmt and value.dtype == np.float64:
        if _read_only(value.data, value.indices, value.indptr) and value.has_canonical_format:
            m = value  # frozen and canonical: shared, as the layouts' rows are by every problem
        else:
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
class SOCRows:
    """Second-order cone rows: for each block k of ``dims``, ``s = b - A z`` restricted to the
    block's rows lies in SOC(d_k) = {s : s_0 >= ||s_1:||} (Clarabel's convention).

    ``A`` (m, n) is stored as CSR, ``b`` (m,) read-only, ``dims`` a tuple of block sizes
    (each >= 2) summing to m; checked on construction (``n`` against the QP's).
    """

    A: sp.csr_matrix
    b: np.ndarray
    dims: tuple[int, ...]

    def __post_init__(self) -> None:
        A = _matrix(self.A, "soc.A", "csr")
        dims = tuple(int(d) for d in self.dims)
        if not dims or min(dims) < 2 or sum(dims) != A.shape[0]:
            raise InputError(f"QP.soc.dims: expected block sizes >= 2 summing to the {A.shape[0]} rows of soc.A, "
                             f"got {len(dims)} blocks summing to {sum(dims)}")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", _vector(self.b, "soc.b", A.shape[0]))
        object.__setattr__(self, "dims", dims)

    def violation(self, z: np.ndarray) -> float:
        """Largest ``||s_1:|| - s_0`` over the blocks at ``z`` (>= 0)."""
        s = self.b - self.A @ z
        starts = np.concatenate([[0], np.cumsum(self.dims)[:-1]])
        tail_sq = np.add.reduceat(s**2, starts) - s[starts] ** 2
        return float(np.max(np.sqrt(np.maximum(tail_sq, 0.0)) - s[starts], initial=0.0).clip(min=0.0))


@dataclass(frozen=True)
class QP:
    """A convex quadratic program (with second-order cone rows: a cone program).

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
    soc : SOCRows or None
        Second-order cone rows (None: a QP). Only backends whose ``Backend.cones`` is true
        solve a QP that has them; the others refuse it.

    Matrices and vectors are copied, except those already in their stored form with
    read-only arrays (frozen, as the layouts' rows are): those are shared.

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
    soc: SOCRows | None = None

    def __post_init__(self) -> None:
        if not (sp.issparse(self.P) or isinstance(self.P, np.ndarray)):
            raise InputError(f"QP.P: expected a sparse matrix, got {type(self.P).__name__}")
        P = _matrix(self.P, "P", "csc")
        if P.shape[0] != P.shape[1]:
            raise InputError(f"QP.P: expected a square matrix, got shape {P.shape}")
        n = P.shape[0]
        diagonal = is_diagonal(P)
        object.__setattr__(self, "_P_diagonal", diagonal)  # (the backends' set-up asks again: kept)
        if not diagonal:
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
        if not math.isfinite(c):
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
        if self.soc is not None:
            if not isinstance(self.soc, SOCRows):
                raise InputError(f"QP.soc: expected SOCRows or None, got {type(self.soc).__name__}")
            if self.soc.A.shape[1] != n:
                raise InputError(f"QP.soc.A: expected {n} columns (len(q)), got shape {self.soc.A.shape}")

    def with_upper_bounds(self, ub: Any) -> "QP":
        """This QP with the upper bounds ``ub`` (checked as on construction); its matrices are
        shared, not copied and checked again."""
        ub = _vector(ub, "ub", self.n, allow_inf=True)
        if (ub == -np.inf).any() or (self.lb is not None and (self.lb > ub).any()):
            raise InputError("QP.ub: expected ub > -inf and lb <= ub")
        out = copy.copy(self)
        object.__setattr__(out, "ub", ub)
        return out

    def with_rows(self, A: Any, b: Any) -> "QP":
        """This QP with the inequality rows ``A z <= b`` after its own (checked as on
        construction); its other matrices are shared."""
        A = _matrix(A, "A_ineq", "csr")
        if A.shape[1] != self.n:
            raise InputError(f"QP.A_ineq: expected {self.n} columns (len(q)), got shape {A.shape}")
        b = _vector(b, "b_ineq", A.shape[0])
        out = copy.copy(self)
        if self.A_ineq is not None:
            A = sp.vstack([self.A_ineq, A], format="csr")
            b = np.concatenate([self.b_ineq, b])
            b.setflags(write=False)
        object.__setattr__(out, "A_ineq", A)
        object.__setattr__(out, "b_ineq", b)
        return out

    @property
    def has_cones(self) -> bool:
        """Whether the program has second-order cone rows (a cone program, not a QP)."""
        return self.soc is not None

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

    def _measures(self, z: np.ndarray, duals: tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None] | None
                 ) -> tuple[float, float, float | None, float | None]:
        """``(objective, primal_residual, dual_residual, duality_gap)`` at ``z`` and ``duals``
        (``(dual_eq, dual_ineq, dual_bounds)``; None: the last two are None), as the four
        methods compute them, with ``P z`` computed once."""
        z = self._check_z(z)
        Pz = self.P @ z
        cone = 0.0 if self.soc is None else self.soc.violation(z)
        objective, primal = self._objective(z, Pz), max(*self._residuals(z), cone)
        if duals is None:
            return objective, primal, None, None
        return objective, primal, self._dual_residual(Pz, *duals), self._duality_gap(z, Pz, *duals)

    def objective(self, z: np.ndarray) -> float:
        """``1/2 z'Pz + q'z + constant`` at ``z``."""
        z = self._check_z(z)
        return self._objective(z, self.P @ z)

    def _objective(self, z: np.ndarray, Pz: np.ndarray) -> float:
        return 0.5 * dot(z, Pz) + dot(self.q, z) + self.constant

    def residuals(self, z: np.ndarray) -> tuple[float, float, float]:
        """Largest violations at ``z``: ``(equality, inequality, bound)``, each >= 0.

        Equality: ``max |A_eq z - b_eq|``; inequality: ``max(A_ineq z - b_ineq)^+``;
        bound: ``max(lb - z, z - ub)^+``. Zero where there are no such constraints.
        """
        return self._residuals(self._check_z(z))

    def _residuals(self, z: np.ndarray) -> tuple[float, float, float]:
        eq = float(np.max(np.abs(self.A_eq @ z - self.b_eq), initial=0.0)) if self.n_eq else 0.0
        ineq = float(np.max(self.A_ineq @ z - self.b_ineq, initial=0.0)) if self.n_ineq else 0.0
        bound = 0.0
        if self.lb is not None:
            bound = max(bound, float(np.max(self.lb - z, initial=0.0)))
        if self.ub is not None:
            bound = max(bound, float(np.max(z - self.ub, initial=0.0)))
        return eq, ineq, bound

    def primal_residual(self, z: np.ndarray) -> float:
        """Largest constraint, bound or cone violation at ``z``."""
        z = self._check_z(z)
        cone = 0.0 if self.soc is None else self.soc.violation(z)
        return max(*self._residuals(z), cone)

    def dual_residual(
        self,
        z: np.ndarray,
        dual_eq: np.ndarray | None,
        dual_ineq: np.ndarray | None,
        dual_bounds: np.ndarray | None,
    ) -> float:
        """``max |P z + q + A_eq' y + A_ineq' w + s|`` (stationarity of the Lagrangian)."""
        return self._dual_residual(self.P @ z, dual_eq, dual_ineq, dual_bounds)

    def _dual_residual(self, Pz: np.ndarray, dual_eq: np.ndarray | None, dual_ineq: np.ndarray | None,
                       dual_bounds: np.ndarray | None) -> float:
        g = Pz + self.q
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
        return self._duality_gap(z, self.P @ z, dual_eq, dual_ineq, dual_bounds)

    def _duality_gap(self, z: np.ndarray, Pz: np.ndarray, dual_eq: np.ndarray | None, dual_ineq: np.ndarray | None,
                     dual_bounds: np.ndarray | None) -> float:
        gap = dot(z, Pz) + dot(self.q, z)
        if self.n_eq and dual_eq is not None:
            gap += dot(self.b_eq, dual_eq)
        if self.n_ineq and dual_ineq is not None:
            gap += dot(self.b_ineq, dual_ineq)
        if dual_bounds is not None:
            ub, lb = self.ub_full, self.lb_full
            up = np.isfinite(ub)
            lo = np.isfinite(lb)
            gap += dot(ub[up], np.maximum(dual_bounds[up], 0.0))
            gap += dot(lb[lo], np.minimum(dual_bounds[lo], 0.0))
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


def _check_qp(qp: Any) -> QP:
    """``qp`` itself if it is a :class:`QP`; raises InputError naming ``qp`` otherwise."""
    if not isinstance(qp, QP):
        raise InputError(f"qp: expected a bimodal.solvers.QP, got {type(qp).__name__}")
    return qp
