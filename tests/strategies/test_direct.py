"""Tests of bimodal.strategies.direct (one backend solve) and the shared bits of .base it uses:
checked(), SolveContext.settings_for / describe / cold."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import bimodal.strategies.direct as direct_module
from bimodal.errors import InfeasibleError, SolverError
from bimodal.problem import build_problem
from bimodal.solvers import QPSolution, available_solvers, network_flow_settings, solve_qp
from bimodal.strategies import SolveContext, WarmStart
from bimodal.strategies.base import checked
from bimodal.strategies.direct import Direct

from conftest import small_scenario, unit_model
from reference_problems import infeasible_qp

W = (1.0, 0.5, 0.5)


def _scenario(**kw):
    args = dict(n_nodes=3, demand=[0, 10, 10], f0=[1, 2, 3], m=1, truck_usd_h=0.2, drone_usd_h=0.5,
                budget_usd_h=8.5, drone_km=[0, 5.5, 3.5], formulation="path", max_path_edges=2)
    args.update(kw)
    return small_scenario([(0, 1), (1, 2), (0, 2)], **args)


HOWS = [dict(formulation="link"), dict(), dict(path_hessian="hop-layered"), dict(path_hessian="lifted"),
        dict(path_hessian="explicit"), dict(k_shortest=1)]


@pytest.mark.parametrize("how", HOWS)
@pytest.mark.parametrize("ctx", [SolveContext(), SolveContext(tie_break=False),
                                 SolveContext(warm=WarmStart(edge_hint=np.ones(3), reuse_workspace=True))])
@pytest.mark.parametrize("gamma", [0.0, 0.5])
def test_applies_to_everything(how, ctx, gamma):
    prob = build_problem(_scenario(), unit_model(W), gamma=gamma, **how)
    assert Direct().applies(prob, ctx) is True


@pytest.mark.parametrize("how", HOWS)
def test_solve_is_one_backend_solve(how):
    prob = build_problem(_scenario(), unit_model(W), gamma=0.5, **how)
    out = Direct().solve(prob, SolveContext(), inner=None)
    assert out.strategy == "direct" and out.problem is prob and not out.tie_broken and out.flows is None
    assert len(out.runs) == 1 and out.runs[0].solver == "clarabel" and out.runs[0].status == "optimal"
    np.testing.assert_array_equal(out.z, out.runs[0].z)
    ref = solve_qp(prob.qp, "clarabel")
    assert prob.qp.objective(out.z) == pytest.approx(ref.objective, rel=1e-8)
    assert out.seconds >= 0.0 and out.extra_build_seconds == 0.0


@pytest.mark.parametrize("solver", available_solvers())
def test_every_backend(solver):
    prob = build_problem(_scenario(), unit_model(W), gamma=0.5, path_hessian="lifted")
    out = Direct().solve(prob, SolveContext(solver=solver), inner=None)
    assert out.runs[0].solver == solver
    ref = solve_qp(prob.qp, "clarabel")
    assert prob.qp.objective(out.z) == pytest.approx(ref.objective, rel=1e-4)


@pytest.mark.parametrize("how, link", [(dict(formulation="link"), True), (dict(), True),
                                       (dict(path_hessian="lifted"), False), (dict(path_hessian="hop-layered"), False)])
def test_settings_network_flow_defaults_only_for_link_layouts(monkeypatch, how, link):
    seen = {}

    def fake(qp, solver, settings):
        seen.update(settings=settings, solver=solver)
        return solve_qp(qp, solver, settings=settings)

    monkeypatch.setattr(direct_module, "solve_qp", fake)
    prob = build_problem(_scenario(), unit_model(W), gamma=0.5, **how)
    Direct().solve(prob, SolveContext(solver="clarabel", settings={"max_iter": 500}), inner=None)
    want = network_flow_settings("clarabel", {"max_iter": 500}) if link else {"max_iter": 500}
    assert seen == {"settings": want, "solver": "clarabel"}
    # Clarabel's network-flow default (off for the path layouts)
    assert ("iterative_refinement_enable" in seen["settings"]) is link


def test_settings_for_returns_a_fresh_dict():
    prob = build_problem(_scenario(), unit_model(W), gamma=0.5, path_hessian="lifted")
    mine = {"max_iter": 7}
    got = SolveContext(settings=mine).settings_for(prob)
    got["max_iter"] = 8
    assert mine == {"max_iter": 7}
    assert SolveContext().settings_for(prob) == {}


def test_an_infeasible_qp_raises_infeasible_error():
    prob = build_problem(_scenario(), unit_model(W), gamma=0.5, formulation="link")
    bad = dataclasses.replace(prob, qp=infeasible_qp())
    with pytest.raises(InfeasibleError) as info:
        Direct().solve(bad, SolveContext(), inner=None)
    assert str(info.value) == "gamma=0.5, drones=on, link form: the solver clarabel reports the problem infeasible"
    assert info.value.values["solver"] == "clarabel"


def test_a_failed_solve_raises_solver_error():
    prob = build_problem(_scenario(), unit_model(W), gamma=0.5, path_hessian="lifted")
    with pytest.raises(SolverError, match=r"gamma=0.5, drones=on, path form: solver clarabel ended with status") as info:
        Direct().solve(prob, SolveContext(settings={"max_iter": 1}), inner=None)
    assert info.value.values["status"] not in ("optimal", "inaccurate")


# ---------------------------------------------------------------------------- base
def _sol(status):
    return QPSolution(solver="s", status=status, z=np.zeros(1), objective=0.0, primal_residual=0.0,
                      dual_residual=None, duality_gap=None, iterations=3, setup_seconds=0.0, solve_seconds=0.0)


@pytest.mark.parametrize("status", ["optimal", "inaccurate"])
def test_checked_passes_found_solutions(status):
    s = _sol(status)
    assert checked(s, "s", "run") is s


def test_checked_raises_on_infeasible_and_failure():
    with pytest.raises(InfeasibleError, match="^run: the solver s reports the problem infeasible$"):
        checked(_sol("infeasible"), "s", "run")
    with pytest.raises(SolverError, match=r"^run: solver s ended with status 'max_iter' \(iterations 3\)$") as info:
        checked(_sol("max_iter"), "s", "run")
    assert info.value.values == {"solver": "s", "status": "max_iter"}


@pytest.mark.parametrize("how, drones, want", [
    (dict(formulation="link"), True, "gamma=0.5, drones=on, link form"),
    (dict(), True, "gamma=0.5, drones=on, path form"),           # the relaxation names the path form
    (dict(path_hessian="lifted"), False, "gamma=0.5, drones=off, path form"),
])
def test_describe(how, drones, want):
    prob = build_problem(_scenario(budget_usd_h=100.0), unit_model(W), gamma=0.5, drones=drones, **how)
    assert SolveContext().describe(prob) == want


def test_cold_drops_only_the_warm_state():
    ctx = SolveContext(solver="osqp", settings={"a": 1}, tie_break=False, warm=WarmStart(reuse_workspace=True))
    cold = ctx.cold()
    assert cold.warm is None and (cold.solver, cold.settings, cold.tie_break) == ("osqp", {"a": 1}, False)
    assert ctx.warm is not None
