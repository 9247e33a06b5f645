"""Tests of bimodal._cholesky: SPD factorisations that keep their pattern."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from bimodal import _cholesky
from bimodal._cholesky import SPDFactor
from bimodal.latency import default_latency_model
from bimodal.problem import build_problem
from bimodal.scenario import load_scenario
from bimodal.strategies.network import solve_network


def _grounded_laplacian(n: int, seed: int) -> sp.csc_matrix:
    """A weighted path-graph Laplacian plus a positive diagonal (SPD)."""
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.1, 10.0, n - 1)
    main = np.zeros(n)
    main[:-1] += w
    main[1:] += w
    main += rng.uniform(0.01, 1.0, n)
    return sp.diags([-w, main, -w], [-1, 0, 1], format="csc")


@pytest.mark.parametrize("seed", [0, 1])
def test_refactorised_solves_match_a_dense_solve(seed):
    f = SPDFactor()
    for k in range(3):  # the same pattern, new numbers: refactorisation
        M = _grounded_laplacian(40, seed * 10 + k)
        assert f.factor(sp.triu(M).tocsc())
        rhs = np.arange(40, dtype=float)
        assert np.allclose(f.solve(rhs), np.linalg.solve(M.toarray(), rhs), rtol=1e-10, atol=1e-12)


def test_without_qdldl_superlu_gives_the_same_optimum(monkeypatch):
    prob = build_problem(load_scenario("sioux-falls"), default_latency_model().with_latency("paper"), gamma=0.5,
                         formulation="link")
    with_qdldl = solve_network(prob)
    original = _cholesky.SPDFactor.__init__

    def no_qdldl(self):
        original(self)
        self.qdldl = None

    monkeypatch.setattr(_cholesky.SPDFactor, "__init__", no_qdldl)
    without = solve_network(prob)
    assert without.status == "optimal"
    assert without.objective == pytest.approx(with_qdldl.objective, rel=1e-9)
