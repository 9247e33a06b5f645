"""Tests of bimodal._cholesky: SPD factorisations that keep their pattern."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from bimodal import _cholesky
from bimodal._cholesky import SPDFactor, available_backends
from bimodal.errors import SolverError
from bimodal.latency import default_latency_model
from bimodal.problem import build_problem
from bimodal.scenario import load_scenario
from bimodal.strategies.network import solve_network

BACKENDS = available_backends()


def _grounded_laplacian(n: int, seed: int, border: bool = False) -> sp.csc_matrix:
    """A weighted path-graph Laplacian plus a positive diagonal (SPD); ``border``: a dense last row and column."""
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.1, 10.0, n - 1)
    main = np.zeros(n)
    main[:-1] += w
    main[1:] += w
    main += rng.uniform(0.01, 1.0, n)
    M = sp.diags([-w, main, -w], [-1, 0, 1], format="lil")
    if border:  # like the budget row of the network solver's normal matrix: a long last column
        a = rng.uniform(-0.1, 0.1, n - 1)
        M[n - 1, : n - 1] = a
        M[: n - 1, n - 1] = a[:, None]
        M[n - 1, n - 1] = main[-1] + 2.0 * n
    return M.tocsc()


@pytest.fixture
def only(monkeypatch):
    """Restrict SPDFactor to the given backends, CHOLMOD for any matrix."""

    def use(*names: str) -> None:
        if "cholmod" in names and "cholmod" not in BACKENDS:
            pytest.skip("cvxopt is not installed")
        if "qdldl" in names and "qdldl" not in BACKENDS:
            pytest.skip("qdldl is not installed")
        monkeypatch.setattr(_cholesky, "BACKENDS", names)
        monkeypatch.setattr(_cholesky, "CHOLMOD_MIN_ROWS", 0)
        monkeypatch.setattr(_cholesky, "CHOLMOD_MIN_CYCLES", -1.0)
        monkeypatch.setattr(_cholesky, "CHOLMOD_FILL_BELOW_ROWS", 0)

    return use


@pytest.mark.parametrize("backend", ["cholmod", "qdldl", "superlu"])
@pytest.mark.parametrize("border", [False, True])
def test_refactorised_solves_match_a_dense_solve(only, backend, border):
    only(backend)
    f = SPDFactor()
    for k in range(3):  # the same pattern, new numbers: refactorisation
        M = _grounded_laplacian(40, 10 * k + int(border), border)
        assert f.factor(sp.triu(M).tocsc())
        assert f.backend == backend
        rhs = np.arange(40, dtype=float)
        assert np.allclose(f.solve(rhs), np.linalg.solve(M.toarray(), rhs), rtol=1e-10, atol=1e-12)
        rhs2 = np.column_stack([rhs, -rhs ** 2])
        assert np.allclose(f.solve(rhs2), np.linalg.solve(M.toarray(), rhs2), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("backend", ["cholmod", "qdldl", "superlu"])
def test_a_new_pattern_gets_a_new_analysis(only, backend):
    only(backend)
    f = SPDFactor()
    for n in (30, 45):
        M = _grounded_laplacian(n, n, border=n == 45)
        assert f.factor(sp.triu(M).tocsc())
        rhs = np.ones(n)
        assert np.allclose(M @ f.solve(rhs), rhs, rtol=1e-10, atol=1e-12)


def _grid_laplacian(side: int, *others: int) -> sp.csc_matrix:
    """A side x side lattice's Laplacian plus the identity: one independent cycle per node,
    nearly (side x others[0] a strip, side x others[0] x others[1] a block)."""
    dims = (side, *others) if others else (side, side)
    L = sp.csc_matrix((1, 1))
    for k, d in enumerate(dims):
        T = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(d, d))
        before = int(np.prod(dims[:k])) if k else 1
        after = int(np.prod(dims[k + 1:])) if k + 1 < len(dims) else 1
        term = sp.kron(sp.kron(sp.identity(before), T), sp.identity(after))
        L = term if k == 0 else L + term
    return (L + sp.identity(int(np.prod(dims)))).tocsc()


def test_cholmod_takes_large_matrices_with_fill_qdldl_small_ones_and_trees():
    if BACKENDS[:2] != ("cholmod", "qdldl"):
        pytest.skip("the network extra (cvxopt, qdldl) is not installed")
    side = int(np.ceil(np.sqrt(_cholesky.CHOLMOD_FILL_BELOW_ROWS)))
    small = int(np.ceil(np.sqrt(_cholesky.CHOLMOD_MIN_ROWS)))
    cases = [(_grid_laplacian(side), "cholmod"),  # large, ~1 cycle per row
             (_grid_laplacian(small - 10), "qdldl"),  # below CHOLMOD_MIN_ROWS
             (_grounded_laplacian(side * side, 0), "qdldl")]  # large, but a tree (a path)
    for M, backend in cases:
        f = SPDFactor()
        assert f.factor(sp.triu(M).tocsc())
        assert f.backend == backend
        rhs = np.ones(M.shape[0])
        assert np.allclose(M @ f.solve(rhs), rhs, rtol=1e-10, atol=1e-10)


def test_between_the_row_thresholds_cholmod_takes_the_later_matrices_where_qdldl_showed_fill():
    if BACKENDS[:2] != ("cholmod", "qdldl"):
        pytest.skip("the network extra (cvxopt, qdldl) is not installed")
    lo, hi = _cholesky.CHOLMOD_MIN_ROWS, _cholesky.CHOLMOD_FILL_BELOW_ROWS
    n3 = int(np.ceil(lo ** (1 / 3)))
    block = _grid_laplacian(n3, n3, n3)  # a 3-D block: its factor fills (hundreds of entries per row)
    strip = _grid_laplacian(4, int(np.ceil(lo / 4)))  # a strip, as many cycles per row, a banded factor
    for M, later in ((block, "cholmod"), (strip, "qdldl")):
        assert lo <= M.shape[0] < hi
        f = SPDFactor()
        rhs = np.ones(M.shape[0])
        for k, expected in enumerate(("qdldl", later, later)):
            assert f.factor(sp.triu(M * (1.0 + k)).tocsc())  # (the same pattern, new numbers)
            assert f.backend == expected, (M.shape, k, f.backend)
            assert np.allclose((M * (1.0 + k)) @ f.solve(rhs), rhs, rtol=1e-10, atol=1e-10)


def test_an_indefinite_matrix_goes_from_cholmod_to_qdldl(only):
    only("cholmod", "qdldl", "superlu")
    M = _grounded_laplacian(20, 3)
    M = (M - 2.0 * sp.diags(np.r_[np.zeros(19), M[19, 19]])).tocsc()  # one negative pivot, nonsingular
    f = SPDFactor()
    assert f.factor(sp.triu(M).tocsc())
    assert f.backend == "qdldl"
    rhs = np.linspace(-1.0, 1.0, 20)
    assert np.allclose(f.solve(rhs), np.linalg.solve(M.toarray(), rhs), rtol=1e-9, atol=1e-12)
    # the same pattern, positive definite again: QDLDL keeps it (no failed CHOLMOD each time)
    assert f.factor(sp.triu(_grounded_laplacian(20, 4)).tocsc())
    assert f.backend == "qdldl"
    # another pattern: CHOLMOD again
    assert f.factor(sp.triu(_grounded_laplacian(21, 4)).tocsc())
    assert f.backend == "cholmod"


def test_a_zero_pivot_goes_to_superlu_and_a_singular_matrix_is_refused(only):
    only("cholmod", "qdldl", "superlu")
    M = sp.csc_matrix(np.array([[0.0, 1.0], [1.0, 0.0]]))  # no LDL' without pivoting
    f = SPDFactor()
    assert f.factor(sp.triu(M).tocsc())
    assert f.backend == "superlu"
    assert np.allclose(f.solve(np.array([1.0, 2.0])), [2.0, 1.0])
    assert not f.factor(sp.csc_matrix(np.array([[1.0, 1.0], [0.0, 1.0]])))  # [[1, 1], [1, 1]]
    assert f.backend is None
    with pytest.raises(SolverError):
        f.solve(np.ones(2))


def test_cholmod_options_are_restored(only):
    only("cholmod")
    import cvxopt.cholmod

    cvxopt.cholmod.options["postorder"] = True
    try:
        f = SPDFactor()
        assert f.factor(sp.triu(_grounded_laplacian(10, 0)).tocsc())
        f.solve(np.ones(10))
        assert cvxopt.cholmod.options == {"postorder": True}
    finally:
        cvxopt.cholmod.options.clear()


@pytest.mark.parametrize("backends", [("cholmod",), ("qdldl", "superlu"), ("superlu",)])
def test_every_backend_gives_the_network_solver_the_same_optimum(only, backends):
    prob = build_problem(load_scenario("sioux-falls"), default_latency_model().with_latency("paper"), gamma=0.5,
                         formulation="link")
    default = solve_network(prob)
    only(*backends)
    other = solve_network(prob)
    assert other.status == "optimal"
    assert other.objective == pytest.approx(default.objective, rel=1e-9)
