"""Factorisations of symmetric positive definite sparse matrices that keep their pattern.

The network solver (:mod:`bimodal.strategies.network`) factorises a weighted graph Laplacian
of the same sparsity pattern in every interior-point iteration: the ordering and symbolic
analysis are done once, only the numbers are refactorised.

Three backends, tried in the order of :data:`BACKENDS` (those installed):

* ``"cholmod"``: CHOLMOD's supernodal Cholesky through cvxopt (the ``network`` extra),
  for matrices of at least :data:`CHOLMOD_MIN_ROWS` rows whose graph is not nearly a
  forest (:data:`CHOLMOD_MIN_CYCLES`), below :data:`CHOLMOD_FILL_BELOW_ROWS` rows only
  where QDLDL's first factor showed fill (:data:`CHOLMOD_MIN_FILL`). Measured on the 1M-link grid's normal matrix
  (250,000 rows): 0.26 s CPU per numeric refactorisation against QDLDL's 1.19 s; below
  about 15,000 rows, and for the polish's face Laplacians (nearly trees, factorised
  once), QDLDL is as fast or faster (``benchmarks/bench_cholesky.py``,
  docs/network_solver.md).
* ``"qdldl"``: QDLDL's up-looking simplicial LDL' (the ``network`` extra); it also takes
  the quasi-definite matrices where CHOLMOD's LL' stops at a non-positive pivot.
* ``"superlu"``: SuperLU in symmetric mode on the full matrix (scipy; always there), for
  a zero pivot or without the extra.
"""

from __future__ import annotations

import threading
import warnings

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .errors import SolverError

__all__ = ["SPDFactor", "BACKENDS", "CHOLMOD_MIN_ROWS", "CHOLMOD_MIN_CYCLES", "CHOLMOD_FILL_BELOW_ROWS",
           "CHOLMOD_MIN_FILL", "available_backends"]

#: The backends in the order they are tried; a factorisation that fails (a non-positive or
#: zero pivot) goes on to the next.
BACKENDS: tuple[str, ...] = ("cholmod", "qdldl", "superlu")

#: CHOLMOD factorises matrices from this many rows on; smaller ones go to QDLDL, which
#: was as fast or faster there (CPU ms per refactorisation, QDLDL against CHOLMOD,
#: ``benchmarks/bench_cholesky.py``: Chicago regional's 12,974 rows 3.2 against 6.7, the
#: 40k grid's 10,000 6.1 against 5.9; the 200k grid's 50,176 84 against 41).
CHOLMOD_MIN_ROWS = 15_000

#: ... and whose off-diagonal entries (upper triangle) exceed the rows by at least this
#: share of the rows: the independent cycles of the matrix's graph per row, 0 for a tree
#: (the ground as one more node), whose Cholesky has no fill and nothing for supernodes.
#: The polish's face Laplacians have 0.02-0.05 (QDLDL's one factorisation and two solves
#: 18 ms CPU against CHOLMOD's 40 ms at 50,000 rows, 0.12 s against 0.24 s at 250,000),
#: the interior point's normal matrices of the grids 2.0 (and Chicago regional's 0.73).
CHOLMOD_MIN_CYCLES = 0.5

#: Below this many rows CHOLMOD must also earn it by fill: the first matrix of a pattern is
#: QDLDL's, and CHOLMOD refactorises the later ones only if QDLDL's factor L has at least
#: CHOLMOD_MIN_FILL entries per row. A road network's normal matrix fills little, a grid's
#: much (scratch measurements, session 9, CPU ms per refactorisation, QDLDL against
#: CHOLMOD, and L's entries per row: Chicago regional's 12,974 rows 3.2 against 6.1, 10.1;
#: its several-hub matrix's 15,590 rows 3.4 against 7.0, 8.7; the 40k grid's 10,000 5.9
#: against 5.7, 21.7; the 200k grid's 50,176 123 against 59, 29.5). From this many rows on,
#: CHOLMOD directly (the test's QDLDL factorisation would cost the 200k grid 0.12 s).
CHOLMOD_FILL_BELOW_ROWS = 40_000
CHOLMOD_MIN_FILL = 25.0

# cvxopt's CHOLMOD reads its options from one module-level dict at every call: set and
# restored under a lock, so that threads (run_grid's chunks) do not see each other's.
_CHOLMOD_LOCK = threading.Lock()
# supernodal LL' always (cvxopt's default, pinned against options set elsewhere): it stops
# at a non-positive pivot, so an indefinite matrix goes on to QDLDL's LDL' as before;
# CHOLMOD's choice by pattern (1) took simplicial LDL' for small matrices, which passes
# negative pivots, and was no faster than supernodal at 200k and 1M rows
_CHOLMOD_OPTIONS = {"supernodal": 2}


def _import(name: str):
    try:
        if name == "cholmod":
            import cvxopt
            import cvxopt.cholmod

            return cvxopt
        if name == "qdldl":
            import qdldl

            return qdldl
    except ImportError:  # pragma: no cover - depends on the extra
        return None
    return sp if name == "superlu" else None


def available_backends() -> tuple[str, ...]:
    """The backends of :data:`BACKENDS` that are installed, in order."""
    return tuple(b for b in BACKENDS if _import(b) is not None)


class _Cholmod:
    """CHOLMOD through cvxopt: one ``cvxopt.spmatrix`` of the pattern whose values are overwritten."""

    def __init__(self, cvxopt, M: sp.csc_matrix) -> None:
        n = M.shape[0]
        self.cvxopt = cvxopt
        self.cm = cvxopt.cholmod
        rows = M.indices.astype(np.int64)
        cols = np.repeat(np.arange(n, dtype=np.int64), np.diff(M.indptr))
        # held as the lower triangle M' in CSC order (M's entries by row, then column):
        # cvxopt's triplet constructor takes 0.76 s for the upper triangle of the 200k
        # grid's normal matrix (the budget's long last column), 7 ms for its transpose
        self.order = np.lexsort((cols, rows))
        I, J = cols[self.order], rows[self.order]
        self.A = cvxopt.spmatrix(1.0, cvxopt.matrix(I), cvxopt.matrix(J), (n, n))
        # the values go in that order each time (A.V = ...), without building a new matrix
        if not np.array_equal(np.asarray(self.A.I).ravel(), I):  # pragma: no cover - canonical CSC
            raise SolverError("cvxopt.spmatrix did not keep the CSC order of M_upper", parameter="M_upper")
        with _CHOLMOD_LOCK:
            with _options(self.cm):
                self.F = self.cm.symbolic(self.A, uplo="L")

    def factor(self, M: sp.csc_matrix) -> bool:
        self.A.V = self.cvxopt.matrix(M.data[self.order].astype(float, copy=False))
        with _CHOLMOD_LOCK:
            with _options(self.cm):
                try:
                    self.cm.numeric(self.A, self.F)
                except ArithmeticError:  # not positive definite: the next backend
                    return False
        return True

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        B = self.cvxopt.matrix(np.asfortranarray(rhs, dtype=float))
        with _CHOLMOD_LOCK:
            with _options(self.cm):
                self.cm.solve(self.F, B)
        return np.array(B).reshape(rhs.shape)


class _options:
    """cvxopt.cholmod.options set to :data:`_CHOLMOD_OPTIONS` for one call, then restored."""

    def __init__(self, cm) -> None:
        self.cm = cm

    def __enter__(self):
        self.saved = dict(self.cm.options)
        self.cm.options.clear()
        self.cm.options.update(_CHOLMOD_OPTIONS)

    def __exit__(self, *exc) -> None:
        self.cm.options.clear()
        self.cm.options.update(self.saved)


class SPDFactor:
    """Factorise and solve symmetric positive definite systems given by their upper triangle.

    The first matrix's ordering and symbolic analysis are kept and only the numbers of
    later ones of the same pattern (the interior point's normal matrices) are refactorised;
    a matrix of another pattern starts a new analysis. Each factorisation tries the
    backends of :data:`BACKENDS` in order (CHOLMOD for large matrices with fill,
    then QDLDL, then SuperLU) and keeps the first that succeeds; :attr:`backend` names it.
    After CHOLMOD meets a non-positive pivot, later matrices of that pattern skip it.
    """

    def __init__(self) -> None:
        self.backends = available_backends()
        self.backend: str | None = None
        self._pattern: tuple[np.ndarray, np.ndarray, tuple[int, int]] | None = None
        self._cholmod: _Cholmod | None = None
        self._qdldl = None
        self._lu = None

    def _same_pattern(self, M: sp.csc_matrix) -> bool:
        if self._pattern is None:
            return False
        indptr, indices, shape = self._pattern
        return M.shape == shape and (M.indices is indices or (np.array_equal(M.indptr, indptr)
                                                              and np.array_equal(M.indices, indices)))

    def factor(self, M_upper: sp.csc_matrix) -> bool:
        """Factorise ``M`` (its upper triangle, CSC); False if it is singular."""
        M = M_upper if type(M_upper) is sp.csc_matrix else sp.csc_matrix(M_upper)
        if not M.has_canonical_format:
            M = M.copy()
            M.sum_duplicates()
        if not self._same_pattern(M):
            self._pattern = (M.indptr, M.indices, M.shape)
            self._cholmod = self._qdldl = None
            n = M.shape[0]
            self._large = n >= CHOLMOD_MIN_ROWS and M.nnz - 2 * n >= CHOLMOD_MIN_CYCLES * n
            # (None: undecided until QDLDL's first factor shows the fill)
            if self._large and n < CHOLMOD_FILL_BELOW_ROWS and "qdldl" in self.backends:
                self._large = None
        self.backend = self._lu = None
        for name in self.backends:
            if name == "cholmod" and self._large:
                if self._cholmod is None:
                    self._cholmod = _Cholmod(_import("cholmod"), M)
                if self._cholmod.factor(M):
                    self.backend = name
                    return True
                # not positive definite: this pattern stays with the next backends (a
                # quasi-definite KKT matrix, as the several-hub polish factorises, would
                # otherwise cost a failed CHOLMOD factorisation every time)
                self._large, self._cholmod = False, None
            elif name == "qdldl":
                try:
                    if self._qdldl is None:
                        self._qdldl = _import("qdldl").Solver(M, upper=True)
                    else:
                        self._qdldl.update(M, upper=True)
                    self.backend = name
                    if self._large is None:  # the fill decides the later matrices of this pattern
                        fill = self._qdldl.factors()[0].nnz / max(M.shape[0], 1)
                        self._large = fill >= CHOLMOD_MIN_FILL
                    return True
                except Exception:  # noqa: BLE001 - a zero pivot: SuperLU with pivoting next
                    self._qdldl = None
            elif name == "superlu":
                full = (M + M.T - sp.diags(M.diagonal())).tocsc()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    try:
                        self._lu = spla.splu(full, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                                             options=dict(SymmetricMode=True))
                    except RuntimeError:
                        return False
                self.backend = name
                return True
        return False

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """Solve ``M x = rhs`` with the last factorisation (``rhs`` of shape (n,) or (n, k))."""
        if self.backend is None:
            raise SolverError("SPDFactor.solve called before a successful factor", parameter="rhs")
        if self.backend == "cholmod":
            return self._cholmod.solve(np.asarray(rhs))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if self.backend == "superlu":
                return self._lu.solve(rhs)
            rhs = np.asarray(rhs, dtype=float)
            if rhs.ndim == 2:  # QDLDL takes one vector at a time
                return np.column_stack([self._qdldl.solve(np.ascontiguousarray(r)) for r in rhs.T])
            return self._qdldl.solve(rhs)
