"""Sparse matrices assembled straight from index arrays, for the per-problem hot paths.

scipy.sparse's general constructors (COO conversion, ``vstack``, ``triu``, transposes)
cost tens of microseconds each in checks and temporaries, which on a Sioux Falls sized
problem is more than the numbers themselves. The helpers here build the same canonical
matrices (sorted indices, no duplicates, explicit zeros kept where the scipy route keeps
them) from the arrays directly, with scipy's own index type so that it converts nothing,
and compute ``X' v`` in the order ``X.T @ v`` sums in, so that results agree to the bit.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

_INT32_MAX = int(np.iinfo(np.int32).max)

__all__ = [
    "index_dtype",
    "csr_from_entries",
    "selection_csr",
    "diagonal_csc",
    "rows_to_csc",
    "triu_csc",
    "is_diagonal",
    "transpose_times",
]


def index_dtype(*sizes: int) -> type:
    """The index type scipy.sparse stores for matrices with these dimensions / nonzero
    counts: int32 when they fit (passing it saves scipy a content check and a copy)."""
    return np.int32 if max(sizes, default=0) < _INT32_MAX else np.int64


def _indptr(counts: np.ndarray, idx: type) -> np.ndarray:
    indptr = np.zeros(counts.size + 1, dtype=idx)
    np.cumsum(counts, out=indptr[1:])
    return indptr


def csr_from_entries(rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, shape: tuple[int, int]) -> sp.csr_matrix:
    """A canonical CSR matrix from entries with distinct (row, col) pairs, in one sort.

    The same matrix as ``sp.csr_matrix((vals, (rows, cols)), shape)`` without its COO
    detour.
    """
    idx = index_dtype(*shape, rows.size)
    order = np.lexsort((cols, rows))
    indptr = _indptr(np.bincount(rows, minlength=shape[0]), idx)
    return sp.csr_matrix((vals[order], cols[order].astype(idx), indptr), shape=shape)


def selection_csr(rows: np.ndarray, n_rows: int, col0: int, n_cols: int, value: float) -> sp.csr_matrix:
    """The (n_rows, n_cols) matrix with ``value`` at (rows[i], col0 + i): variable i of a
    block starting at column ``col0`` placed at row ``rows[i]`` (rows nondecreasing)."""
    k = rows.size
    idx = index_dtype(n_rows, n_cols, k)
    indptr = _indptr(np.bincount(rows, minlength=n_rows), idx)
    return sp.csr_matrix((np.full(k, float(value)), np.arange(col0, col0 + k, dtype=idx), indptr),
                         shape=(n_rows, n_cols))


def diagonal_csc(d: np.ndarray) -> sp.csc_matrix:
    """``diag(d)`` in CSC with the zeros left out (as ``sp.diags(d, format="csc")``)."""
    n = d.size
    idx = index_dtype(n)
    keep = np.flatnonzero(d)
    counts = np.zeros(n, dtype=idx)
    counts[keep] = 1
    return sp.csc_matrix((d[keep], keep.astype(idx), _indptr(counts, idx)), shape=(n, n))


def rows_to_csc(n: int, blocks: list[sp.csr_matrix | tuple[np.ndarray, float]]) -> sp.csc_matrix:
    """The row blocks stacked on top of each other, as a canonical CSC matrix in one sort.

    A block is a canonical CSR matrix or a pair ``(columns, sign)``: the rows of
    ``sign * I`` for those columns (bounds). The same matrix as
    ``sp.vstack(blocks, format="csc")`` with sorted indices.
    """
    if not blocks:
        return sp.csc_matrix((0, n))
    sizes = [b[0].size if isinstance(b, tuple) else b.shape[0] for b in blocks]
    nnz = sum(b[0].size if isinstance(b, tuple) else b.nnz for b in blocks)
    idx = index_dtype(sum(sizes), n, nnz)
    rows, cols, vals = [], [], []
    r0 = 0
    for block, size in zip(blocks, sizes):
        if isinstance(block, tuple):
            columns, sign = block
            rows.append(np.arange(r0, r0 + size, dtype=idx))
            cols.append(columns)
            vals.append(np.full(size, float(sign)))
        else:
            rows.append(np.repeat(np.arange(r0, r0 + size, dtype=idx), _counts(block.indptr)))
            cols.append(block.indices)
            vals.append(block.data)
        r0 += size
    r, c, v = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    # rows never decrease along r, so a stable sort by column leaves them sorted per column
    order = np.argsort(c, kind="stable")
    indptr = _indptr(np.bincount(c, minlength=n), idx)
    return sp.csc_matrix((v[order], r[order], indptr), shape=(r0, n))


def _counts(indptr: np.ndarray) -> np.ndarray:
    """Entries per row (CSR) or column (CSC): ``np.diff(indptr)``, without its checks."""
    return indptr[1:] - indptr[:-1]


def _entry_columns(P: sp.csc_matrix) -> np.ndarray:
    return np.repeat(np.arange(P.shape[1]), _counts(P.indptr))


def triu_csc(P: sp.csc_matrix) -> sp.csc_matrix:
    """Upper triangle of a canonical CSC matrix (explicit zeros kept), sliced from its
    arrays: what ``sp.triu(P, format="csc")`` gives, without its COO round trip."""
    n = P.shape[1]
    cols = _entry_columns(P)
    keep = P.indices <= cols
    idx = index_dtype(*P.shape, P.nnz)
    indptr = _indptr(np.bincount(cols[keep], minlength=n), idx)
    return sp.csc_matrix((P.data[keep], P.indices[keep].astype(idx), indptr), shape=P.shape)


def is_diagonal(P: sp.csc_matrix) -> bool:
    """Whether every stored entry of the canonical CSC matrix P is on its diagonal (then P
    is symmetric without any arithmetic)."""
    cols = _entry_columns(P)
    return cols.shape == P.indices.shape and bool((P.indices == cols).all())


def transpose_times(X: sp.spmatrix, v: np.ndarray, *, squared: bool = False) -> np.ndarray:
    """``X' v`` (or ``(X o X)' v``, entries squared) straight from the CSR arrays.

    Sums row by row, in the order of ``X.T @ v``, so the result is the same to the last
    bit, without building the transpose.
    """
    if X.format != "csr":
        X = X.tocsr()
    rows = np.repeat(np.arange(X.shape[0]), _counts(X.indptr))
    w = X.data * X.data if squared else X.data
    return np.bincount(X.indices, weights=w * v[rows], minlength=X.shape[1])
