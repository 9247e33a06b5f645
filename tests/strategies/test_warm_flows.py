"""Tests of bimodal.strategies._warm_flows: the bush flows that warm-start a cold network solve.

The warm flows need not be optimal, only close to the optimum's face: they must be flows of
the link QP (conservation to round-off, no negative flow, arrivals within their caps, a
binding budget met), and a cold ``solve_network`` that starts from them must reach the
same certified optimum as before (Clarabel's objective to 1e-7), whether the polish from
their face is certified or the interior point runs after it (a useless warm start).
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from bimodal.latency import default_latency_model
from bimodal.layouts import BudgetRow
from bimodal.problem import build_problem
from bimodal.scenario import load_scenario
from bimodal.strategies import network as nw
from bimodal.strategies.network import certificate, solve_network

from test_network_solver import _assert_same, _clarabel, _random_problems

wf = pytest.importorskip("bimodal.strategies._warm_flows")

#: Conservation of the warm flows, relative to 1 + the total demand (trucks/h): the Newton
#: shifts move flow along whole routes, so only round-off (and flows below FLOW_EPS, set
#: to zero) breaks it.
CONSERVATION_RTOL = 1e-9


def _paper_model():
    return default_latency_model().with_latency("paper").with_fit_domain("extrapolate")


@pytest.fixture
def warm_always(monkeypatch):
    """Every cold one-hub solve tries the warm start (whatever its size)."""
    monkeypatch.setattr(nw, "_warm_start_pays", lambda ne: nw._warm_kernel() is not None)


def _check_flows(prob, W):
    N = nw._network_of(prob)
    L = nw._Link(N)
    z, y = W.z, W.y
    assert z.shape == (N.ne,) and y.shape == (N.yrow.size,)
    assert np.all(z >= 0.0) and np.all(np.isfinite(z))
    assert np.all(y >= 0.0) and np.all(y <= N.cap)
    total = 1.0 + float(N.b.sum() + N.cap.sum())
    # conservation as the QP writes it: unit (in - out) - y = b at every row
    r = L.A(np.concatenate([z, y, [0.0] * (L.n - N.ne - N.yrow.size)]))[:N.nr] - N.b
    assert np.abs(r).max(initial=0.0) <= CONSERVATION_RTOL * total
    # trucks never pass through a zone: no flow leaves a zone node (other than the hub)
    x = prob.layout.split(np.concatenate([z, y]))[0] if hasattr(prob.layout, "split") else None
    net = prob.scenario.network
    if x is not None:
        zone_out = ~net.through[net.tail] & (net.tail != prob.scenario.hub)
        assert np.all(x[zone_out] == 0.0)
    if N.a is not None and W.w > 0.0:  # a binding budget is met
        s = float(N.a[0])
        assert s * float(y.sum()) - N.b_ineq == pytest.approx(0.0, abs=1e-9 * (1.0 + abs(N.b_ineq)))
    return N


@pytest.mark.parametrize("name", ["sioux-falls", "anaheim", "berlin-friedrichshain"])
@pytest.mark.parametrize("drones", [True, False])
def test_the_warm_flows_are_flows_of_the_link_qp(name, drones):
    prob = build_problem(load_scenario(name), _paper_model(), gamma=0.5, drones=drones, formulation="link")
    W = wf.warm_flows(nw._network_of(prob))
    assert W is not None and W.passes > 0
    _check_flows(prob, W)
    # close to the optimum (the objective within a few per cent), not far below it
    ref = solve_network(prob)
    obj = prob.qp.objective(np.concatenate([W.z, W.y]))
    assert obj >= ref.objective - 1e-7 * abs(ref.objective)
    assert obj <= ref.objective + 0.05 * abs(ref.objective)


def test_the_warm_flows_of_random_networks_are_flows():
    rng = np.random.default_rng(1215)
    checked = binding = 0
    for prob in _random_problems(rng, 150):
        if not nw.handles(prob) or prob.layout.edges.size == 0:
            continue
        W = wf.warm_flows(nw._network_of(prob))
        if W is None:  # (an edge of negative cost at zero flow: no bush)
            continue
        _check_flows(prob, W)
        checked += 1
        binding += W.w > 0.0
    assert checked >= 80 and binding >= 10


def test_equals_clarabel_from_the_warm_start_on_random_networks(warm_always):
    rng = np.random.default_rng(20261216)
    solved = warm = binding = drone_only = gamma_one = 0
    kinds = set()
    for prob in _random_problems(rng, 300):
        sc, gamma, drones = prob.scenario, prob.gamma, prob.drones
        ref = _clarabel(prob)
        if not ref.found or not nw.handles(prob):
            continue
        sol = solve_network(prob)
        _assert_same(prob, sol, ref, x_atol=1e-4)
        solved += 1
        warm += "warm start" in sol.backend_status and "interior point" not in sol.backend_status
        kinds.add(prob.layout.budget)
        binding += bool(sol.dual_ineq is not None and sol.dual_ineq[0] > 1e-9)
        gamma_one += gamma == 1.0
        d = sc.demand_parcels_h > 0
        drone_only += bool(drones and np.any(d & ~prob.reachable & (np.arange(d.size) != sc.hub)))
    assert solved >= 180
    assert binding >= 15 and drone_only >= 15 and gamma_one >= 40
    assert {BudgetRow.NONE, BudgetRow.MIN_TRUCKS, BudgetRow.MAX_TRUCKS} <= kinds
    assert warm >= 0.9 * solved  # almost all are certified without the interior point (221 of 224)


@pytest.mark.parametrize("name", ["sioux-falls", "anaheim", "chicago-sketch"])
@pytest.mark.parametrize("gamma", [0.1, 0.5, 1.0])
def test_the_warm_start_solves_builtin_scenarios_without_the_interior_point(warm_always, name, gamma):
    prob = build_problem(load_scenario(name), _paper_model(), gamma=gamma, drones=True, formulation="link")
    ref = _clarabel(prob)
    sol = solve_network(prob)
    _assert_same(prob, sol, ref, x_atol=1e-4)  # (Clarabel's own flows at gamma 0.1: 3e-5 off)
    assert "warm start" in sol.backend_status and "interior point" not in sol.backend_status, sol.backend_status


@pytest.mark.parametrize("latency", ["paper", "default"])
def test_the_warm_start_solves_chicago_regional_whether_the_budget_binds_or_not(warm_always, networks_dir, latency):
    """Under the paper's latency model Chicago regional's budget does not bind (the bush's
    rounds, BUSH_ROUNDS, then decide the face: 3 left it 142 used edges short); under the
    default one it binds (the budget's steps decide)."""
    model = default_latency_model().with_fit_domain("extrapolate")
    model = model.with_latency("paper") if latency == "paper" else model
    prob = build_problem(load_scenario("chicago-regional", data_dir=networks_dir), model, gamma=0.5, drones=True,
                         formulation="link")
    sol = solve_network(prob)
    W = wf.warm_flows(nw._network_of(prob))
    assert (W.w > 0.0) == (latency == "default")
    assert sol.status == "optimal" and "warm start" in sol.backend_status, sol.backend_status
    assert "interior point" not in sol.backend_status, sol.backend_status


def _useless(kind):
    def warm_flows(N, **kw):
        rng = np.random.default_rng(3)
        if kind == "zeros":
            z, y = np.zeros(N.ne), np.zeros(N.yrow.size)
        else:
            z, y = rng.uniform(0.0, 10.0, N.ne), rng.uniform(0.0, 1.0, N.yrow.size) * N.cap
        return wf.WarmFlows(z=z, y=y, pi=rng.normal(size=N.nr), w=0.0 if kind == "zeros" else 5.0, passes=1)
    return warm_flows


@pytest.mark.parametrize("kind", ["zeros", "garbage"])
def test_a_useless_warm_start_still_gives_the_certified_optimum(warm_always, monkeypatch, kind):
    prob = build_problem(load_scenario("anaheim"), _paper_model(), gamma=0.5, drones=True, formulation="link")
    ref = _clarabel(prob)
    monkeypatch.setattr(wf, "warm_flows", _useless(kind))
    sol = solve_network(prob)
    _assert_same(prob, sol, ref)
    assert "warm start: 1 passes" in sol.backend_status and "interior point" in sol.backend_status


def test_the_same_optimum_with_and_without_the_warm_start(monkeypatch):
    prob = build_problem(load_scenario("chicago-sketch"), _paper_model(), gamma=0.5, drones=True,
                         formulation="link")
    monkeypatch.setattr(nw, "_warm_start_pays", lambda ne: False)
    cold = solve_network(prob)
    monkeypatch.setattr(nw, "_warm_start_pays", lambda ne: nw._warm_kernel() is not None)
    warm = solve_network(prob)
    assert "warm start" not in cold.backend_status and "warm start" in warm.backend_status
    assert warm.objective == pytest.approx(cold.objective, rel=1e-9)
    assert certificate(prob.qp, warm.z, warm.dual_eq, warm.dual_ineq).ok


def test_the_warm_start_is_tried_only_where_it_pays(monkeypatch):
    # up to WARM_MAX_EDGES, at any size below (its kernels are compiled: no load to earn back)
    assert nw._warm_start_pays(10) and nw._warm_start_pays(nw.WARM_MAX_EDGES)
    assert not nw._warm_start_pays(nw.WARM_MAX_EDGES + 1)
    prob = build_problem(load_scenario("sioux-falls"), _paper_model(), gamma=0.5, formulation="link")
    assert "warm start" in solve_network(prob).backend_status
    assert "warm start" not in solve_network(prob, warm_start=False).backend_status
    monkeypatch.setattr(nw, "WARM_MAX_EDGES", 0)
    assert "warm start" not in solve_network(prob).backend_status
    assert "warm start" in solve_network(prob, warm_start=True).backend_status
    # without the compiled kernels (not built at install): the plain cold solve, asked for or not
    monkeypatch.setattr(nw, "_warm_kernel", lambda: None)
    assert not nw._warm_start_pays(10)
    for ws in (None, True):
        sol = solve_network(prob, warm_start=ws)
        assert sol.status == "optimal" and "warm start" not in sol.backend_status


def test_a_budget_that_binds_is_met_by_the_warm_flows():
    rng = np.random.default_rng(99)
    seen = warm = 0
    for prob in _random_problems(rng, 200, gamma=0.5, drones=True):
        if prob.layout.budget is BudgetRow.NONE or not nw.handles(prob):
            continue
        ref = _clarabel(prob)
        if ref.dual_ineq is None or ref.dual_ineq[0] < 1e-6 * (1 + np.abs(prob.qp.q).max()):
            continue
        W = wf.warm_flows(nw._network_of(prob))
        if W is None:
            continue
        # the bush's w only approximately (where the arrival between 0 and cap sits on a
        # congested route, the budget's residual hardly moves with w), but the budget met
        # and the multiplier exact after the polish from the warm face
        assert W.w > 0.0
        _check_flows(prob, W)
        sol = solve_network(prob, warm_start=True)
        assert sol.status == "optimal" and "warm start" in sol.backend_status
        assert sol.dual_ineq[0] == pytest.approx(ref.dual_ineq[0], rel=1e-4)
        seen += 1
        warm += "interior point" not in sol.backend_status
    assert seen >= 10 and warm >= 0.9 * seen


def test_a_new_process_starts_its_first_solve_warm_without_a_jit(networks_dir):
    """The kernels are compiled at install: a new process's first cold solve of Chicago
    regional starts from the bush flows, and loads no JIT (Numba) for it."""
    code = (
        "import sys\n"
        "from bimodal.latency import default_latency_model\n"
        "from bimodal.problem import build_problem\n"
        "from bimodal.scenario import load_scenario\n"
        "from bimodal.strategies.network import solve_network\n"
        "m = default_latency_model().with_fit_domain('extrapolate')\n"
        f"sc = load_scenario('chicago-regional', data_dir={str(networks_dir)!r})\n"
        "sol = solve_network(build_problem(sc, m, gamma=0.5, drones=True, formulation='link'))\n"
        "print(sol.status, '|', sol.backend_status, '|', 'numba' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    status, how, numba_loaded = (part.strip() for part in out.strip().splitlines()[-1].split("|"))
    assert status == "optimal" and "warm start" in how and "interior point" not in how
    assert numba_loaded == "False"


def test_the_compiled_kernels_are_built():
    """``pip install`` builds :mod:`bimodal.strategies._bush` (setup.py; optional there, so that
    a machine without a C compiler still installs): here, where the suite runs, it must be."""
    import importlib.machinery

    import bimodal.strategies._bush as bush

    assert bush.__file__.endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES))
    assert nw._warm_kernel() is not None
