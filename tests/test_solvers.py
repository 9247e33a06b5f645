"""Tests of bimodal.solvers: every backend against closed-form optima, and the API contract."""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pytest
import scipy.sparse as sp

import bimodal.solvers as solvers
from bimodal.errors import InputError, SolverError
from bimodal.solvers import QP, SOLVERS, QPSolution, QPWorkspace, available_solvers, solve_qp
from reference_problems import (
    MIXED_DUALS,
    REFERENCE_PROBLEMS,
    infeasible_qp,
    random_sparse_qp,
    ref_active_inequality,
    ref_mixed,
    unbounded_qp,
)

BACKENDS = sorted(SOLVERS)
TOL = 1e-5


def test_registry_lists_the_three_backends_and_all_are_installed() -> None:
    assert set(SOLVERS) == {"clarabel", "osqp", "highs"}
    assert available_solvers() == list(SOLVERS)


# ---------------------------------------------------------------- reference problems


@pytest.mark.parametrize("problem", sorted(REFERENCE_PROBLEMS))
@pytest.mark.parametrize("solver", BACKENDS)
def test_backend_solves_reference_problem(solver: str, problem: str) -> None:
    qp, z_star, obj_star = REFERENCE_PROBLEMS[problem]()
    # the stated optimum itself must be feasible and have the stated objective
    assert qp.primal_residual(z_star) <= 1e-12
    assert qp.objective(z_star) == pytest.approx(obj_star, abs=1e-12)
    sol = solve_qp(qp, solver)
    assert sol.solver == solver
    assert sol.status == "optimal", sol.backend_status
    assert sol.found
    assert np.max(np.abs(sol.z - z_star)) <= TOL
    assert sol.objective == pytest.approx(obj_star, abs=TOL)
    assert sol.primal_residual <= 1e-6
    assert sol.dual_residual is not None and sol.dual_residual <= 1e-5
    assert sol.iterations is not None and sol.iterations >= 0
    assert sol.setup_seconds >= 0.0 and sol.solve_seconds >= 0.0
    assert sol.raw is not None


@pytest.mark.parametrize("solver", BACKENDS)
def test_duals_follow_the_qpsolvers_sign_convention(solver: str) -> None:
    qp, _, _ = ref_mixed()
    sol = solve_qp(qp, solver)
    np.testing.assert_allclose(sol.dual_eq, MIXED_DUALS["dual_eq"], atol=1e-5)
    np.testing.assert_allclose(sol.dual_bounds, MIXED_DUALS["dual_bounds"], atol=1e-5)
    assert sol.dual_ineq is None
    assert sol.duality_gap is not None and sol.duality_gap <= 1e-5


@pytest.mark.parametrize("solver", BACKENDS)
def test_active_inequality_has_positive_multiplier(solver: str) -> None:
    # projection of (2, 2) on z1 + z2 <= 2: gradient (z - (2, 2)) = (-1, -1) = -w (1, 1)
    qp, _, _ = ref_active_inequality()
    sol = solve_qp(qp, solver)
    np.testing.assert_allclose(sol.dual_ineq, [1.0], atol=1e-5)


@pytest.mark.parametrize("solver", BACKENDS)
def test_infeasible_problem_is_a_status_not_an_exception(solver: str) -> None:
    sol = solve_qp(infeasible_qp(), solver)
    assert sol.status == "infeasible"
    assert not sol.found
    assert sol.z is None and sol.objective is None


@pytest.mark.parametrize("solver", BACKENDS)
def test_unbounded_problem_is_reported(solver: str) -> None:
    sol = solve_qp(unbounded_qp(), solver)
    assert sol.status == "unbounded"
    assert not sol.found and sol.z is None


@pytest.mark.parametrize("solver", BACKENDS)
def test_silent_unless_verbose(solver: str, capfd: pytest.CaptureFixture[str]) -> None:
    qp, _, _ = ref_mixed()
    solve_qp(qp, solver)
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    solve_qp(qp, solver, verbose=True)
    out, _ = capfd.readouterr()
    assert out != ""


def test_random_sparse_qp_backends_agree() -> None:
    qp = random_sparse_qp(n=2000, seed=0)
    assert qp.n == 2000 and qp.n_eq == 20 and qp.n_ineq == 100
    sols = {s: solve_qp(qp, s) for s in BACKENDS}
    for s, sol in sols.items():
        assert sol.status == "optimal", (s, sol.backend_status)
        assert sol.primal_residual <= 1e-6, s
    ref = sols["clarabel"].objective
    for s, sol in sols.items():
        assert abs(sol.objective - ref) <= 1e-4 * abs(ref), s
    # strictly convex: the minimisers agree too
    for s in ("osqp", "highs"):
        assert np.max(np.abs(sols[s].z - sols["clarabel"].z)) <= 1e-3


# ---------------------------------------------------------------- QP validation


def _base() -> dict:
    return dict(
        P=sp.identity(2, format="csc"),
        q=np.zeros(2),
        A_eq=sp.csr_matrix([[1.0, 1.0]]),
        b_eq=np.array([1.0]),
        A_ineq=sp.csr_matrix([[1.0, -1.0]]),
        b_ineq=np.array([0.5]),
        lb=np.zeros(2),
        ub=np.ones(2),
    )


def test_valid_qp_is_normalised_and_frozen() -> None:
    qp = QP(**{**_base(), "P": np.eye(2), "A_eq": [[1.0, 1.0]]})
    assert isinstance(qp.P, sp.csc_matrix) and isinstance(qp.A_eq, sp.csr_matrix)
    assert (qp.n, qp.n_eq, qp.n_ineq) == (2, 1, 1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        qp.q = np.ones(2)  # type: ignore[misc]
    with pytest.raises(ValueError):
        qp.q[0] = 1.0


@pytest.mark.parametrize(
    "change, match",
    [
        ({"q": np.zeros(3)}, "QP.q: expected length 2"),
        ({"P": sp.csc_matrix(np.ones((2, 3)))}, "square"),
        ({"P": sp.csc_matrix(np.array([[1.0, 0.5], [0.0, 1.0]]))}, "symmetric"),
        ({"A_eq": sp.csr_matrix(np.ones((1, 3)))}, "QP.A_eq: expected 2 columns"),
        ({"b_eq": np.ones(2)}, "QP.b_eq: expected length 1"),
        ({"b_ineq": None}, "give both or neither"),
        ({"lb": np.array([0.0, 2.0])}, r"lb\[1\] = 2.0 > ub\[1\] = 1.0"),
        ({"ub": np.ones(3)}, "QP.ub: expected length 2"),
        ({"q": np.array([np.nan, 0.0])}, "QP.q"),
        ({"b_ineq": np.array([np.inf])}, "QP.b_ineq"),
        ({"lb": np.array([np.nan, 0.0])}, "NaN"),
        ({"lb": np.array([np.inf, 0.0]), "ub": None}, r"\+inf"),
        ({"constant": np.inf}, "QP.constant"),
        ({"P": "not a matrix"}, "QP.P"),
    ],
)
def test_invalid_qp_raises_input_error(change: dict, match: str) -> None:
    with pytest.raises(InputError, match=match):
        QP(**{**_base(), **change})


def test_explicit_zeros_in_p_are_kept() -> None:
    P = sp.csc_matrix((np.array([1.0, 0.0, 0.0, 1.0]), np.array([0, 1, 0, 1]), np.array([0, 2, 4])), shape=(2, 2))
    assert QP(P=P, q=np.zeros(2)).P.nnz == 4


def test_residuals_and_objective() -> None:
    qp = QP(**{**_base(), "constant": 2.0})
    z = np.array([1.5, -0.25])
    # A_eq z - b = 0.25; A_ineq z - b = 1.75 - 0.5 = 1.25; bounds: 1.5 - 1 = 0.5, 0 - (-0.25)
    eq, ineq, bound = qp.residuals(z)
    assert eq == pytest.approx(0.25)
    assert ineq == pytest.approx(1.25)
    assert bound == pytest.approx(0.5)
    assert qp.primal_residual(z) == pytest.approx(1.25)
    assert qp.objective(z) == pytest.approx(0.5 * (2.25 + 0.0625) + 2.0)
    # a feasible point: inequality slack is not a violation
    assert qp.residuals(np.array([0.5, 0.5])) == (0.0, 0.0, 0.0)
    # equality violations count in both directions
    assert qp.residuals(np.array([0.25, 0.25]))[0] == pytest.approx(0.5)
    with pytest.raises(InputError, match="z: expected shape"):
        qp.residuals(np.zeros(3))


def test_residuals_without_constraints_are_zero() -> None:
    qp = QP(P=sp.csc_matrix((3, 3)), q=np.ones(3))
    assert qp.residuals(np.array([5.0, -7.0, 1e9])) == (0.0, 0.0, 0.0)


# ---------------------------------------------------------------- errors


def test_unknown_solver_lists_available_ones() -> None:
    qp, _, _ = ref_mixed()
    with pytest.raises(InputError, match="clarabel, osqp, highs"):
        solve_qp(qp, "gurobi")
    with pytest.raises(InputError, match="unknown solver"):
        QPWorkspace(qp, "gurobi")


def test_non_qp_argument_is_rejected() -> None:
    with pytest.raises(InputError, match="expected a bimodal.solvers.QP"):
        solve_qp({"P": None}, "clarabel")  # type: ignore[arg-type]


@pytest.mark.parametrize("solver", BACKENDS)
def test_unknown_setting_is_an_input_error(solver: str) -> None:
    qp, _, _ = ref_mixed()
    with pytest.raises(InputError, match="settings"):
        solve_qp(qp, solver, settings={"no_such_option_xyz": 1})


@pytest.mark.parametrize("solver", BACKENDS)
def test_settings_reach_the_backend(solver: str) -> None:
    qp, _, _ = REFERENCE_PROBLEMS["lp_vertex"]()
    limit = {"clarabel": {"max_iter": 1}, "osqp": {"max_iter": 1, "polishing": False},
             "highs": {"simplex_iteration_limit": 0, "presolve": "off"}}[solver]
    sol = solve_qp(qp, solver, settings=limit)
    assert sol.status == "max_iterations", sol.backend_status
    assert not sol.found


@pytest.mark.parametrize("solver, module", [("clarabel", "clarabel"), ("osqp", "osqp"), ("highs", "highspy")])
def test_missing_backend_is_a_solver_error_with_pip_hint(
    solver: str, module: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, module, None)  # makes the import fail
    qp, _, _ = ref_mixed()
    with pytest.raises(SolverError, match=f"pip install {module}") as info:
        solve_qp(qp, solver)
    assert isinstance(info.value.__cause__, ImportError)
    assert solver not in available_solvers()


def test_backend_exception_is_wrapped(monkeypatch: pytest.MonkeyPatch) -> None:
    import clarabel

    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(clarabel, "DefaultSolver", broken)
    qp, _, _ = ref_mixed()
    with pytest.raises(SolverError, match="Clarabel setup failed: boom") as info:
        solve_qp(qp, "clarabel")
    assert isinstance(info.value.__cause__, RuntimeError)


def test_osqp_bad_warm_start_shape() -> None:
    qp, _, _ = ref_mixed()
    with pytest.raises(InputError, match="warm_start"):
        solve_qp(qp, "osqp", warm_start=np.zeros(5))


def test_osqp_warm_start_from_a_solution_converges_at_once() -> None:
    qp = random_sparse_qp(n=300, seed=3)
    cold = solve_qp(qp, "osqp")
    warm = solve_qp(qp, "osqp", warm_start=cold)
    assert warm.status == "optimal"
    assert warm.iterations < cold.iterations
    assert warm.objective == pytest.approx(cold.objective, rel=1e-7)
    primal_only = solve_qp(qp, "osqp", warm_start=cold.z)
    assert primal_only.objective == pytest.approx(cold.objective, rel=1e-7)


def test_solution_is_frozen_and_read_only() -> None:
    qp, _, _ = ref_mixed()
    sol = solve_qp(qp)
    assert isinstance(sol, QPSolution) and sol.solver == "clarabel"
    with pytest.raises(dataclasses.FrozenInstanceError):
        sol.status = "error"  # type: ignore[misc]
    with pytest.raises(ValueError):
        sol.z[0] = 1.0


# ---------------------------------------------------------------- workspace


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


def test_values_on_pattern_maps_subpatterns() -> None:
    U = sp.triu(sp.csc_matrix(np.array([[1.0, 2.0, 0.0], [2.0, 3.0, 4.0], [0.0, 4.0, 5.0]])), format="csc")
    sub = sp.csc_matrix(np.diag([7.0, 0.0, 9.0]))
    vals = solvers._values_on_pattern(U, sub)
    np.testing.assert_array_equal(sp.csc_matrix((vals, U.indices, U.indptr), shape=U.shape).toarray(), np.diag([7.0, 0.0, 9.0]))
    outside = sp.csc_matrix(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    assert solvers._values_on_pattern(U, outside) is None


def test_highs_holds_the_lower_triangle_of_p() -> None:
    P = sp.csc_matrix(np.array([[2.0, 1.0, 0.0], [1.0, 2.0, 3.0], [0.0, 3.0, 5.0]]))
    session = SOLVERS["highs"].open(QP(P=P, q=np.ones(3)))
    highs, _ = session._build()
    H = highs.getModel().hessian_
    L = sp.csc_matrix((np.array(H.value_), np.array(H.index_), np.array(H.start_)), shape=(3, 3)).toarray()
    np.testing.assert_array_equal(L, np.tril(P.toarray()))


def test_highs_banner_is_hidden_in_a_fresh_process() -> None:
    import subprocess

    code = (
        "import numpy as np, scipy.sparse as sp\n"
        "from bimodal.solvers import QP, solve_qp\n"
        "s = solve_qp(QP(P=sp.identity(2, format='csc'), q=-np.ones(2)), 'highs')\n"
        "assert s.status == 'optimal'\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout == ""



# ------------------------------------------------------------------ a Clarabel stall
def _stall_qp() -> QP:
    import json
    from pathlib import Path

    doc = json.loads((Path(__file__).parent / "data" / "qp" / "clarabel_equilibration_stall.json").read_text())

    def mat(m):
        return None if m is None else sp.coo_matrix((m["data"], (m["row"], m["col"])), shape=m["shape"])

    def vec(v):
        return None if v is None else np.asarray(v, dtype=float)

    return QP(P=mat(doc["P"]).tocsc(), q=vec(doc["q"]), constant=doc["constant"], A_eq=mat(doc["A_eq"]),
              b_eq=vec(doc["b_eq"]), A_ineq=mat(doc["A_ineq"]), b_ineq=vec(doc["b_ineq"]), lb=vec(doc["lb"]), ub=vec(doc["ub"]))


def test_clarabel_retries_without_equilibration_when_it_stalls():
    qp = _stall_qp()
    # the stall itself, with the retry turned off by asking for equilibration explicitly
    stalled = solve_qp(qp, "clarabel", settings={"equilibrate_enable": True})
    assert stalled.status == "max_iterations"
    sol = solve_qp(qp, "clarabel")
    assert sol.status == "optimal" and "without equilibration" in sol.backend_status
    ref = solve_qp(qp, "highs")
    assert sol.objective == pytest.approx(ref.objective, rel=1e-7)
    # a workspace retries on its current data too
    ws = QPWorkspace(qp, "clarabel")
    assert ws.solve().status == "optimal"
    assert ws.solve(P=qp.P, q=qp.q * 1.0).status == "optimal"
