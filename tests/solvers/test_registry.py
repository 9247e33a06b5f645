"""Tests of the registry and solve_qp: every registered backend against closed-form optima
(``reference_problems``), the API contract, and the look-ups over the registry."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import numpy as np
import pytest

import bimodal.solvers as solvers
from bimodal.errors import InputError, SolverError
from bimodal.solvers import (
    SOLVERS,
    Backend,
    available_solvers,
    backend,
    flow_unit_veh_h,
    network_flow_settings,
    solve_qp,
)
from reference_problems import (
    MIXED_DUALS,
    REFERENCE_PROBLEMS,
    infeasible_qp,
    random_sparse_qp,
    ref_active_inequality,
    ref_mixed,
    unbounded_qp,
)

BACKENDS = available_solvers()
TOL = 1e-5


def test_registry_lists_the_three_backends_and_all_are_installed() -> None:
    assert isinstance(SOLVERS, tuple) and all(isinstance(b, Backend) for b in SOLVERS)
    assert [b.name for b in SOLVERS] == ["clarabel", "osqp", "highs"]
    assert available_solvers() == ["clarabel", "osqp", "highs"]


def test_registry_holds_each_backend_modules_backend() -> None:
    from bimodal.solvers import clarabel, highs, osqp

    assert SOLVERS == (clarabel.BACKEND, osqp.BACKEND, highs.BACKEND)
    assert all(SOLVERS[i] is m.BACKEND for i, m in enumerate((clarabel, osqp, highs)))


def test_no_backend_module_imports_another() -> None:
    names = {b.name for b in SOLVERS}
    for name in names:
        tree = ast.parse((Path(solvers.__file__).parent / f"{name}.py").read_text())
        imported = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level:
                imported.add((node.module or "").split(".")[0])
                imported.update(a.name for a in node.names if not node.module)
        assert not imported & (names - {name}), (name, imported)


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


# ---------------------------------------------------------------- errors


def test_unknown_solver_lists_available_ones() -> None:
    qp, _, _ = ref_mixed()
    with pytest.raises(InputError, match="clarabel, osqp, highs"):
        solve_qp(qp, "gurobi")
    with pytest.raises(InputError, match=r"^solver: unknown solver 'gurobi'.*\(installed: clarabel, osqp, highs\)"):
        backend("gurobi")


@pytest.mark.parametrize("name", [None, ["osqp"], np.array(["osqp", "highs"]), "OSQP"])
def test_backend_of_a_non_name_is_an_input_error(name) -> None:
    with pytest.raises(InputError, match="^solver: unknown solver"):
        backend(name)


@pytest.mark.parametrize("solver", BACKENDS)
def test_backend_finds_each_registered_name(solver: str) -> None:
    b = backend(solver)
    assert b.name == solver and b in SOLVERS
    assert b.is_available()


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


# ---------------------------------------------------------------- network-flow defaults


def test_network_flow_settings_defaults() -> None:
    assert network_flow_settings("clarabel") == {"iterative_refinement_enable": False}
    assert network_flow_settings("osqp") == {}
    assert network_flow_settings("highs") == {}
    for b in SOLVERS:
        assert network_flow_settings(b.name) == dict(b.network_flow_settings)


def test_network_flow_settings_user_override_wins() -> None:
    user = {"iterative_refinement_enable": True, "max_iter": 7}
    assert network_flow_settings("clarabel", user) == {"iterative_refinement_enable": True, "max_iter": 7}
    assert network_flow_settings("osqp", {"eps_abs": 1e-5}) == {"eps_abs": 1e-5}
    assert user == {"iterative_refinement_enable": True, "max_iter": 7}  # not modified


def test_network_flow_settings_are_a_copy_and_the_defaults_read_only() -> None:
    got = network_flow_settings("clarabel")
    got["iterative_refinement_enable"] = True
    assert network_flow_settings("clarabel") == {"iterative_refinement_enable": False}
    with pytest.raises(TypeError):
        backend("clarabel").network_flow_settings["max_iter"] = 3  # type: ignore[index]


def test_network_flow_settings_errors() -> None:
    with pytest.raises(InputError, match="^solver: unknown solver 'gurobi'"):
        network_flow_settings("gurobi")
    with pytest.raises(InputError, match="^solver: unknown solver"):
        network_flow_settings("gurobi", {"max_iter": 3})
    with pytest.raises(InputError, match="^overrides: expected a mapping"):
        network_flow_settings("clarabel", [("max_iter", 3)])  # type: ignore[arg-type]


@pytest.mark.parametrize("total", [0.0, 0.25, 1.0, 37.5, 12_345.678, np.float64(2.5)])
def test_flow_unit_is_the_total_truck_rate_for_relative_tolerances(total: float) -> None:
    # the link form's unit as planner and problem compute it: max(1, total trucks/h)
    assert flow_unit_veh_h("clarabel", total) == max(1.0, float(total))
    assert flow_unit_veh_h("osqp", total) == 1.0
    assert flow_unit_veh_h("highs", total) == 1.0
    assert isinstance(flow_unit_veh_h("clarabel", total), float)


def test_flow_unit_follows_the_declared_capability() -> None:
    assert [b.name for b in SOLVERS if b.relative_tolerances] == ["clarabel"]
    for b in SOLVERS:
        assert flow_unit_veh_h(b.name, 400.0) == (400.0 if b.relative_tolerances else 1.0)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -1.0, "many", None])
def test_flow_unit_rejects_bad_totals(bad) -> None:
    with pytest.raises(InputError, match="^total_trucks_h: expected"):
        flow_unit_veh_h("clarabel", bad)


def test_flow_unit_of_an_unknown_solver() -> None:
    with pytest.raises(InputError, match="^solver: unknown solver"):
        flow_unit_veh_h("gurobi", 10.0)
