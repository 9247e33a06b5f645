"""Tests of bimodal.strategies.workspace: one backend set-up per sweep, created lazily, reused.

(Named test_strategy_workspace.py: tests/solvers/test_workspace.py tests the QPWorkspace itself.)
"""

from __future__ import annotations

import numpy as np
import pytest

import bimodal.strategies.workspace as ws_module
from bimodal.planner import run_grid, solve_problem
from bimodal.problem import build_problem
from bimodal.solvers import QPWorkspace
from bimodal.strategies import SolveContext, WarmStart, solve
from bimodal.strategies.workspace import InWorkspace

from conftest import small_scenario, unit_model

W = (1.0, 0.5, 0.5)
EDGES = [(0, 1), (1, 2), (0, 2)]


def _scenario(**kw):
    args = dict(n_nodes=3, demand=[0, 10, 10], f0=[1, 2, 3], m=1, truck_usd_h=0.2, drone_usd_h=0.5,
                budget_usd_h=8.5, drone_km=[0, 5.5, 3.5], formulation="path", max_path_edges=2)
    args.update(kw)
    return small_scenario(EDGES, **args)


@pytest.fixture
def counted(monkeypatch):
    """Count the workspaces the strategy sets up."""
    made = []

    class Counting(QPWorkspace):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            made.append(self)

    monkeypatch.setattr(ws_module, "QPWorkspace", Counting)
    return made


# ---------------------------------------------------------------------------- applies
@pytest.mark.parametrize("warm, applies", [
    (None, False),
    (WarmStart(), False),
    (WarmStart(reuse_workspace=True), True),
    (WarmStart(reuse_workspace=True, edge_hint=np.ones(3)), False),  # the edge-subset strategy's turn
    ("given", True),
    ("given-with-hint", False),
])
def test_applies(warm, applies):
    prob = build_problem(_scenario(), unit_model(W), gamma=0.5, path_hessian="lifted")
    if warm == "given":
        warm = WarmStart(workspace=QPWorkspace(prob.qp, "clarabel"))
    elif warm == "given-with-hint":
        warm = WarmStart(workspace=QPWorkspace(prob.qp, "clarabel"), edge_hint=np.ones(3))
    assert InWorkspace().applies(prob, SolveContext(warm=warm)) is applies
    assert InWorkspace.name == "workspace"


# ---------------------------------------------------------------------------- lazily, once
@pytest.mark.parametrize("how", [dict(path_hessian="lifted"), dict(path_hessian="explicit"),
                                 dict(path_hessian="hop-layered"), dict(formulation="link")])
def test_created_on_first_use_and_reused(counted, how):
    base = build_problem(_scenario(), unit_model(W), gamma=0.25, **how)
    warm = WarmStart(reuse_workspace=True)
    assert warm.workspace is None
    seen = []
    for g in (0.25, 0.5, 1.0):
        prob = base if g == 0.25 else base.with_gamma(g)
        out = solve(prob, SolveContext(warm=warm))
        assert out.strategy == "workspace" and len(out.runs) == 1 and not out.tie_broken
        seen.append(warm.workspace)
        # the objective is this problem's (the workspace keeps the first one's constant)
        assert out.runs[0].objective == pytest.approx(prob.qp.objective(out.z), rel=1e-15)
        fresh = solve(prob, SolveContext())
        assert prob.qp.objective(out.z) == pytest.approx(prob.qp.objective(fresh.z), rel=1e-7)
    assert len(counted) == 1 and seen[0] is seen[1] is seen[2] is counted[0]


def test_a_given_workspace_is_used_not_replaced(counted):
    prob = build_problem(_scenario(), unit_model(W), gamma=0.5, path_hessian="lifted")
    mine = QPWorkspace(prob.qp, "clarabel")
    p = solve_problem(prob.with_gamma(0.75), workspace=mine)
    assert p.strategy == "workspace" and not counted


def test_gamma_zero_in_a_path_layout_is_tie_broken_after_the_workspace_solve(counted):
    base = build_problem(_scenario(), unit_model(W), gamma=0.5, path_hessian="lifted")
    warm = WarmStart(reuse_workspace=True)
    out = solve(base.with_gamma(0.0), SolveContext(warm=warm))
    assert out.strategy == "workspace + constrained tie-break" and len(out.runs) == 2 and out.tie_broken
    assert len(counted) == 1


def test_gamma_zero_in_the_link_form_never_sets_one_up(counted):
    base = build_problem(_scenario(), unit_model(W), gamma=0.0, formulation="link")
    warm = WarmStart(reuse_workspace=True)
    out = solve(base, SolveContext(warm=warm))
    assert out.strategy == "exact-societal" and warm.workspace is None and not counted


# ---------------------------------------------------------------------------- sweeps
@pytest.mark.parametrize("workers, per_setting", [(1, 1), (2, 2)])
def test_run_grid_sets_up_one_per_run_of_gammas(counted, workers, per_setting):
    plans = run_grid(_scenario(), unit_model(W), gammas=(0.2, 0.4, 0.6, 0.8), drones=(False, True),
                     formulation="path", k_shortest=2, workers=workers)
    assert [p.strategy for p in plans] == ["workspace"] * 8
    assert len(counted) == 2 * per_setting


def test_the_relaxation_of_P_K_is_solved_cold_in_a_sweep(counted):
    # today's behaviour, pinned: the link relaxation hands its QP on without the warm state
    plans = run_grid(_scenario(), unit_model(W), gammas=(0.2, 0.6), drones=(True,), formulation="path", workers=1)
    assert [p.strategy for p in plans] == ["link-relaxation (certified) > direct"] * 2
    assert not counted


def test_run_grid_without_reuse_sets_up_none(counted):
    plans = run_grid(_scenario(), unit_model(W), gammas=(0.2, 0.6), drones=(True,), formulation="path",
                     k_shortest=2, reuse_workspace=False, workers=1)
    assert not counted and [p.strategy for p in plans] == ["direct", "direct"]


def test_link_sweep_uses_it_once_then_the_edge_subsets(counted):
    plans = run_grid(_scenario(formulation="link"), unit_model(W), gammas=(0.0, 0.3, 0.6, 0.9), drones=(True,),
                     workers=1)
    assert [p.strategy for p in plans] == ["exact-societal", "workspace", "edge-subset", "edge-subset"]
    assert len(counted) == 1
    for p in plans[1:]:
        fresh = solve_problem(build_problem(p.scenario, unit_model(W), gamma=p.gamma))
        assert p.metrics.objective_h == pytest.approx(fresh.metrics.objective_h, rel=1e-7)
