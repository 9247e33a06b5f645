"""Tests of bimodal._sparse: each helper builds exactly the matrix the scipy route builds."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from bimodal import _sparse
from bimodal.errors import InputError
from bimodal.solvers import QP


def _same(a: sp.spmatrix, b: sp.spmatrix, fmt: str) -> None:
    a, b = a.asformat(fmt), b.asformat(fmt)
    assert a.shape == b.shape
    np.testing.assert_array_equal(a.indptr, b.indptr)
    np.testing.assert_array_equal(a.indices, b.indices)
    np.testing.assert_array_equal(a.data, b.data)  # explicit zeros included
    assert a.indices.dtype == b.indices.dtype


@pytest.mark.parametrize("seed", range(5))
def test_rows_to_csc_is_vstack_with_bound_rows(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 12
    A1 = sp.random(5, n, density=0.3, format="csr", random_state=seed)
    A1.data[:2] = 0.0  # explicit zeros stay in the pattern
    A2 = sp.random(3, n, density=0.4, format="csr", random_state=seed + 100)
    idx = np.flatnonzero(rng.random(n) < 0.5)
    sel = sp.csr_matrix((np.full(idx.size, -1.0), (np.arange(idx.size), idx)), shape=(idx.size, n))
    got = _sparse.rows_to_csc(n, [A1, (idx, -1.0), A2])
    want = sp.vstack([A1, sel, A2], format="csc")
    want.sort_indices()
    _same(got, want, "csc")
    assert got.has_sorted_indices and got.has_canonical_format
    assert _sparse.rows_to_csc(n, []).shape == (0, n)


@pytest.mark.parametrize("seed", range(3))
def test_csr_from_entries_and_selections_match_coo_construction(seed: int) -> None:
    rng = np.random.default_rng(seed)
    shape = (7, 11)
    flat = rng.choice(shape[0] * shape[1], size=20, replace=False)
    rows, cols = flat // shape[1], flat % shape[1]
    vals = rng.normal(size=20)
    _same(_sparse.csr_from_entries(rows, cols, vals, shape), sp.csr_matrix((vals, (rows, cols)), shape=shape), "csr")
    sel_rows = np.sort(rng.choice(shape[0], size=4))  # nondecreasing, repeats allowed
    want = sp.csr_matrix((np.full(4, 2.5), (sel_rows, 3 + np.arange(4))), shape=shape)
    _same(_sparse.selection_csr(sel_rows, shape[0], 3, shape[1], 2.5), want, "csr")


def test_diagonal_triu_and_transpose_products_match_scipy() -> None:
    d = np.array([1.0, 0.0, 2.0, 0.0, -3.0])
    _same(_sparse.diagonal_csc(d), sp.diags(d, format="csc"), "csc")
    P = sp.random(9, 9, density=0.4, format="csc", random_state=3)
    P = (P + P.T).tocsc()
    P.data[0] = 0.0
    _same(_sparse.triu_csc(P), sp.triu(P, format="csc"), "csc")
    A = sp.random(6, 9, density=0.4, format="csr", random_state=4)
    y = np.random.default_rng(5).normal(size=6)
    np.testing.assert_array_equal(_sparse.transpose_times(A, y), A.T @ y)
    np.testing.assert_array_equal(_sparse.transpose_times(A, y, squared=True), A.T.multiply(A.T) @ y)


def test_diagonal_p_skips_only_the_symmetry_arithmetic() -> None:
    assert _sparse.is_diagonal(sp.diags([1.0, 0.0, 2.0], format="csc"))
    assert not _sparse.is_diagonal(sp.csc_matrix(np.array([[1.0, 1.0], [1.0, 1.0]])))
    with pytest.raises(InputError, match="symmetric"):
        QP(P=sp.csc_matrix(np.array([[1.0, 1.0], [0.0, 1.0]])), q=np.zeros(2))
