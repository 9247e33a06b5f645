"""Tests of bimodal.solvers.workspace: QPWorkspace against fresh solves, on every backend."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

import bimodal.solvers.workspace as workspace_module
from bimodal.errors import InputError
from bimodal.solvers import QP, QPSolution, QPWorkspace, available_solvers, solve_qp
from bimodal.solvers._convert import _values_on_pattern
from reference_problems import random_sparse_qp, ref_mixed

BACKENDS = available_solvers()


def _fresh(qp: QP, solver: str, **changes) -> QPSolution:
    return solve_qp(dataclasses.replace(qp, **changes), solver)


@pytest.mark.parametrize("solver", BACKENDS)
def test_workspace_new_q_equals_fresh_solve(solver: str) -> None:
    qp = random_sparse_qp(n=300, seed=1)
    ws = QPWorkspace(qp, solver)
    first = ws.solve()
    assert first.status == "optimal"
    q2 = np.random.default_rng(7).normal(size=qp.n)
    again = ws.solve(q=q2)
    fresh = _fresh(qp, solver, q=q2)
    assert again.status == "optimal"
    assert again.objective == pytest.approx(fresh.objective, rel=1e-7, abs=1e-7)
    # interior-point iterates stop ~1e-4 from a bound on this problem: compare loosely
    assert np.max(np.abs(again.z - fresh.z)) <= 1e-3
    np.testing.assert_array_equal(ws.qp.q, q2)
    assert ws.rebuilds == 0


@pytest.mark.parametrize("solver", BACKENDS)
def test_workspace_new_p_values_equal_fresh_solve(solver: str) -> None:
    qp = random_sparse_qp(n=300, seed=2)
    ws = QPWorkspace(qp, solver)
    ws.solve()
    P2 = (qp.P * 3.0).tocsc()
    q2 = qp.q * 0.5
    again = ws.solve(P=P2, q=q2, warm_start=False)
    fresh = _fresh(qp, solver, P=P2, q=q2)
    assert again.status == "optimal"
    assert again.objective == pytest.approx(fresh.objective, rel=1e-7, abs=1e-7)
    assert ws.rebuilds == 0


@pytest.mark.parametrize("solver", BACKENDS)
def test_workspace_from_zero_p_with_reserved_pattern(solver: str) -> None:
    # gamma = 0 -> P = 0 (an LP); the later P's pattern is reserved up front
    qp, z_star, obj_star = ref_mixed()
    lp = dataclasses.replace(qp, P=sp.csc_matrix((qp.n, qp.n)), q=np.array([1.0, 2.0, 3.0]))
    ws = QPWorkspace(lp, solver, P_pattern=qp.P)
    sol_lp = ws.solve()
    # the LP puts the whole sum on the cheapest variable z1
    assert sol_lp.status == "optimal"
    np.testing.assert_allclose(sol_lp.z, [3.0, 0.0, 0.0], atol=1e-5)
    sol = ws.solve(P=qp.P, q=qp.q)
    assert ws.rebuilds == 0
    np.testing.assert_allclose(sol.z, z_star, atol=1e-5)
    assert sol.objective == pytest.approx(obj_star, abs=1e-5)


@pytest.mark.parametrize("solver", BACKENDS)
def test_workspace_rebuilds_when_pattern_grows(solver: str) -> None:
    qp, z_star, obj_star = ref_mixed()
    lp = dataclasses.replace(qp, P=sp.csc_matrix((qp.n, qp.n)), q=np.array([1.0, 2.0, 3.0]))
    ws = QPWorkspace(lp, solver)
    ws.solve()
    sol = ws.solve(P=qp.P, q=qp.q)
    assert ws.rebuilds == 1
    np.testing.assert_allclose(sol.z, z_star, atol=1e-5)
    # P back to zero fits inside the (now wider) pattern: no further rebuild
    sol_lp = ws.solve(P=lp.P, q=lp.q)
    assert ws.rebuilds == 1
    np.testing.assert_allclose(sol_lp.z, [3.0, 0.0, 0.0], atol=1e-5)


def test_workspace_rejects_bad_new_data() -> None:
    qp, _, _ = ref_mixed()
    ws = QPWorkspace(qp, "osqp")
    with pytest.raises(InputError, match="QP.q: expected length 3"):
        ws.solve(q=np.zeros(2))
    with pytest.raises(InputError, match="symmetric"):
        ws.solve(P=sp.csc_matrix(np.triu(np.ones((3, 3)))))


def test_workspace_unknown_solver() -> None:
    qp, _, _ = ref_mixed()
    with pytest.raises(InputError, match="solver: unknown solver 'gurobi'"):
        QPWorkspace(qp, "gurobi")


def test_cold_start_is_asked_of_backends_that_declare_warm_starts() -> None:
    qp = random_sparse_qp(n=300, seed=3)
    cold = solve_qp(qp, "osqp")
    ws = QPWorkspace(qp, "osqp")
    assert ws.backend.warm_starts
    assert ws.solve().iterations == cold.iterations
    assert ws.solve(warm_start=True).iterations < cold.iterations  # from the last solution
    assert ws.solve(warm_start=False).iterations == cold.iterations  # reset to zero
    # the workspace goes by the declared capability: without it, no reset is asked for and
    # OSQP starts from its previous iterate
    ws2 = QPWorkspace(qp, "osqp")
    ws2.backend = dataclasses.replace(ws2.backend, warm_starts=False)
    ws2.solve()
    assert ws2.solve(warm_start=False).iterations < cold.iterations


def test_workspace_tests_no_backend_class() -> None:
    tree = ast.parse(Path(workspace_module.__file__).read_text())
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "isinstance"]
    checked = {ast.unparse(c.args[1]) for c in calls}
    assert checked <= {"(np.ndarray, QPSolution)"}, checked


def test_values_on_pattern_maps_subpatterns() -> None:
    U = sp.triu(sp.csc_matrix(np.array([[1.0, 2.0, 0.0], [2.0, 3.0, 4.0], [0.0, 4.0, 5.0]])), format="csc")
    sub = sp.csc_matrix(np.diag([7.0, 0.0, 9.0]))
    vals = _values_on_pattern(U, sub)
    np.testing.assert_array_equal(sp.csc_matrix((vals, U.indices, U.indptr), shape=U.shape).toarray(), np.diag([7.0, 0.0, 9.0]))
    outside = sp.csc_matrix(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    assert _values_on_pattern(U, outside) is None
