"""Tests of bimodal.strategies' dispatcher: the order of STRATEGIES, declining, inner, and the
gamma = 0 tie-break post-step (applied exactly once)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import bimodal.strategies as strategies
from bimodal.planner import plan_of, solve_problem
from bimodal.problem import build_problem
from bimodal.strategies import STRATEGIES, SolveContext, Solved, WarmStart, solve, strategy_names
from bimodal.strategies.direct import Direct

from conftest import small_scenario, unit_model

W = (1.0, 0.5, 0.5)


def _star(**kw):
    args = dict(n_nodes=3, demand=[0, 10, 10], m=1, truck_usd_h=0.2, drone_usd_h=0.5, budget_usd_h=8.5,
                drone_km=[0, 5.5, 3.5], formulation="path", max_path_edges=2)
    args.update(kw)
    return small_scenario([(0, 1), (0, 2)], **args)


def _long_road():
    # node 3 in reach of P_2 by one long road, its cheapest route 3 edges: not certified
    return small_scenario([(0, 3), (0, 1), (1, 2), (2, 3)], n_nodes=4, demand=[0, 0, 0, 5], length_km=[10, 1, 1, 1],
                          m=1, truck_usd_h=0.2, budget_usd_h=100, drone_km=[0, 0, 0, 100], formulation="path",
                          max_path_edges=2)


def _prob(sc=None, gamma=0.0, **kw):
    return build_problem(sc or _star(), unit_model(W), gamma=gamma, **kw)


# ---------------------------------------------------------------------------- the registry
def test_order():
    assert strategy_names() == ["fit-domain", "link-relaxation", "exact-societal", "network", "edge-subset", "workspace",
                                "direct"]
    assert [s.name for s in STRATEGIES] == strategy_names()
    assert isinstance(STRATEGIES[-1], Direct)
    assert len({s.name for s in STRATEGIES}) == len(STRATEGIES)


@pytest.mark.parametrize("how, gamma, ctx, first", [
    (dict(), 0.5, SolveContext(), "link-relaxation"),
    (dict(formulation="link"), 0.0, SolveContext(), "exact-societal"),
    (dict(formulation="link"), 0.0, SolveContext(tie_break=False), "direct"),
    (dict(formulation="link"), 0.5, SolveContext(warm=WarmStart(edge_hint=np.ones(2))), "edge-subset"),
    (dict(formulation="link"), 0.5, SolveContext(warm=WarmStart(reuse_workspace=True)), "workspace"),
    (dict(formulation="link"), 0.5, SolveContext(), "direct"),
    (dict(path_hessian="lifted"), 0.0, SolveContext(), "direct"),
])
def test_the_first_strategy_that_applies_solves(how, gamma, ctx, first):
    out = solve(_prob(gamma=gamma, **how), ctx)
    assert out.strategy.split(" ")[0] == first


def test_start_skips_the_strategies_before_it():
    prob = _prob(formulation="link")  # gamma 0: exact-societal would apply
    at = strategy_names().index
    assert solve(prob, SolveContext(), start=at("link-relaxation")).strategy == "exact-societal"
    assert solve(prob, SolveContext(), start=at("exact-societal") + 1).strategy == "direct + constrained tie-break"
    assert solve(prob, SolveContext(), start=len(STRATEGIES) - 1).strategy.startswith("direct")


# ---------------------------------------------------------------------------- declining and inner, with fakes
class _Fake:
    def __init__(self, name, applies=True, declines=False, wraps=False):
        self.name, self._applies, self._declines, self._wraps = name, applies, declines, wraps
        self.calls = 0

    def applies(self, problem, ctx):
        return self._applies

    def solve(self, problem, ctx, inner):
        self.calls += 1
        if self._declines:
            return None
        if self._wraps:
            out = inner(problem, ctx)
            return dataclasses.replace(out, strategy=f"{self.name} > {out.strategy}")
        return Solved(problem=problem, z=np.zeros(problem.qp.n), runs=(), strategy=self.name, seconds=0.0,
                      tie_broken=True)


def test_declining_passes_to_the_next_and_not_applying_skips(monkeypatch):
    a, b, c = _Fake("a", applies=False), _Fake("b", declines=True), _Fake("c")
    monkeypatch.setattr(strategies, "STRATEGIES", (a, b, c, Direct()))
    out = solve(_prob(gamma=0.5, path_hessian="lifted"), SolveContext())
    assert out.strategy == "c" and (a.calls, b.calls, c.calls) == (0, 1, 1)


def test_inner_runs_the_strategies_after_the_caller(monkeypatch):
    outer, declining = _Fake("outer", wraps=True), _Fake("declining", declines=True)
    monkeypatch.setattr(strategies, "STRATEGIES", (declining, outer, Direct()))
    out = solve(_prob(gamma=0.5, path_hessian="lifted"), SolveContext())
    # inner starts after "outer": "declining" (before it) is not tried again
    assert out.strategy == "outer > direct" and declining.calls == 1 and outer.calls == 1


# ---------------------------------------------------------------------------- the gamma = 0 post-step
@pytest.fixture
def tie_breaks(monkeypatch):
    """Count the dispatcher's constrained tie-breaks."""
    calls = []
    real = strategies.constrained_tie_break

    def counting(problem, z, ctx):
        calls.append(problem)
        return real(problem, z, ctx)

    monkeypatch.setattr(strategies, "constrained_tie_break", counting)
    return calls


@pytest.mark.parametrize("sc, how, gamma, ctx, n, strategy", [
    (_star(), dict(path_hessian="lifted"), 0.0, SolveContext(), 1, "direct + constrained tie-break"),
    (_star(), dict(path_hessian="hop-layered"), 0.0, SolveContext(), 1, "direct + constrained tie-break"),
    (_star(), dict(path_hessian="lifted"), 0.0, SolveContext(tie_break=False), 0, "direct"),
    (_star(), dict(path_hessian="lifted"), 0.5, SolveContext(), 0, "direct"),
    (_star(), dict(formulation="link"), 0.0, SolveContext(), 0, "exact-societal"),
    (_star(), dict(), 0.0, SolveContext(), 0, "link-relaxation (certified) > exact-societal"),
    (_long_road(), dict(drones=False), 0.0, SolveContext(), 1,
     "link-relaxation (not certified) > hop-layered > direct + constrained tie-break"),
])
def test_tie_break_post_step_exactly_once(tie_breaks, sc, how, gamma, ctx, n, strategy):
    prob = _prob(sc, gamma=gamma, **how)
    out = solve(prob, ctx)
    assert len(tie_breaks) == n and out.strategy == strategy
    assert out.tie_broken is (gamma == 0.0 and ctx.tie_break)
    if gamma == 0.0 and ctx.tie_break:
        assert len(out.runs) == 2


def test_the_post_step_drops_stale_flows_and_adds_its_run(monkeypatch):
    prob = _prob(gamma=0.0, path_hessian="lifted")
    stale = object()

    class Untied:
        name = "untied"

        def applies(self, problem, ctx):
            return True

        def solve(self, problem, ctx, inner):
            out = Direct().solve(problem, ctx, inner)
            return dataclasses.replace(out, flows=stale, strategy="untied")

    monkeypatch.setattr(strategies, "STRATEGIES", (Untied(), Direct()))
    out = solve(prob, SolveContext())
    assert out.tie_broken and out.flows is None and len(out.runs) == 2
    assert out.strategy == "untied + constrained tie-break"
    np.testing.assert_allclose(prob.split(out.z)[1], [0, 3, 2], atol=1e-4)


def test_a_failed_post_step_keeps_the_solution_and_marks_it_tie_broken(monkeypatch):
    prob = _prob(gamma=0.0, path_hessian="lifted")
    monkeypatch.setattr(strategies, "constrained_tie_break", lambda problem, z, ctx: (z, None))
    out = solve(prob, SolveContext())
    first = Direct().solve(prob, SolveContext(), None)
    assert out.tie_broken and out.strategy == "direct" and len(out.runs) == 1
    np.testing.assert_allclose(out.z, first.z, atol=1e-9)


def test_plans_report_the_dispatchers_strategy_and_runs():
    p = solve_problem(_prob(gamma=0.0, path_hessian="lifted"))
    assert p.strategy == "direct + constrained tie-break" and len(p.solver_runs) == 2
    np.testing.assert_allclose(p.y_trucks_h, [0, 3, 2], atol=1e-4)
    prob = _prob(gamma=0.5)
    ctx = SolveContext()
    assert plan_of(prob, solve(prob, ctx), ctx).strategy == "link-relaxation (certified) > direct"
