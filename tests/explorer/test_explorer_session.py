"""The explorer's data layer without a browser: re-planning, stale results, messages."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from bimodal import default_latency_model, load_scenario, plan
from bimodal.errors import BimodalError
from bimodal.explorer import session as session_mod
from bimodal.explorer.session import CURVE_GAMMAS, PlanSession, Settings, scenario_for


@pytest.fixture(scope="module")
def sioux(networks_dir):
    return load_scenario("sioux-falls", data_dir=networks_dir)


@pytest.fixture(scope="module")
def lm():
    return default_latency_model()


def _session(sc, lm, **kw):
    kw.setdefault("curve", False)
    return PlanSession(sc, lm, **kw)


def test_settings_of_scenario_are_the_scenario_defaults(sioux):
    s = Settings.of_scenario(sioux)
    assert (s.gamma, s.drones, s.budget_usd_h, s.drone_speed_km_h, s.formulation) == (
        0.5, True, sioux.budget_usd_h, sioux.drone_speed_km_h, sioux.formulation)
    with pytest.raises(BimodalError, match="formulation"):
        s.replace(formulation="nope")


def test_a_request_gives_the_apis_plan(sioux, lm):
    s = _session(sioux, lm)
    try:
        want = plan(sioux, lm, gamma=0.8, drones=True)
        g = s.request(Settings.of_scenario(sioux, gamma=0.8))
        out = s.wait(g)
        assert out is not None and out.error is None and out.generation == g
        assert out.plan.metrics.parcel_latency_min == pytest.approx(want.metrics.parcel_latency_min, rel=1e-12)
        assert out.plan.metrics.societal_latency_min == pytest.approx(want.metrics.societal_latency_min, rel=1e-12)
        np.testing.assert_allclose(out.plan.x_veh_h, want.x_veh_h, rtol=1e-9, atol=1e-9)
        assert s.current is out
    finally:
        s.close()


def test_budget_drone_speed_and_formulation_reach_the_planner(sioux, lm):
    s = _session(sioux, lm)
    try:
        base = Settings.of_scenario(sioux)
        st = base.replace(budget_usd_h=30_700.0, drone_speed_km_h=40.0, formulation="link", gamma=0.5)
        out = s.wait(s.request(st))
        want = plan(sioux.replace(drone_speed_km_h=40.0), lm, gamma=0.5, formulation="link", budget_usd_h=30_700.0)
        assert out.plan.formulation == "link"
        assert out.plan.scenario.budget_usd_h == 30_700.0
        assert out.plan.metrics.objective_h == pytest.approx(want.metrics.objective_h, rel=1e-9)
    finally:
        s.close()


def test_an_infeasible_setting_gives_the_planners_message_and_keeps_the_last_plan(sioux, lm):
    s = _session(sioux, lm)
    try:
        first = s.wait(s.request(Settings.of_scenario(sioux)))
        assert first.plan is not None
        with pytest.raises(BimodalError) as err:
            plan(sioux, lm, gamma=0.5, drones=True, budget_usd_h=0.0)
        out = s.wait(s.request(Settings.of_scenario(sioux).replace(budget_usd_h=0.0)))
        assert out.plan is None
        assert out.error == " ".join(str(err.value).split())
        assert "\n" not in out.error and "budget" in out.error
        assert s.current is first and s.latest is out
        # and the next good setting is solved as usual
        again = s.wait(s.request(Settings.of_scenario(sioux, gamma=1.0)))
        assert again.plan is not None and again.plan.gamma == 1.0
    finally:
        s.close()


def test_a_burst_of_changes_ends_with_the_last_ones_plan_and_stale_results_are_dropped(sioux, lm, monkeypatch):
    gate = threading.Event()
    started = threading.Event()
    calls = []
    real = session_mod._solve

    def slow(base, model, st, solver, limit):
        calls.append(st.gamma)
        if len(calls) == 1:
            started.set()
            assert gate.wait(30)
        return real(base, model, st, solver, limit)

    monkeypatch.setattr(session_mod, "_solve", slow)
    shown = []
    s = _session(sioux, lm, on_result=shown.append)
    try:
        s.request(Settings.of_scenario(sioux, gamma=0.1))     # in flight, will be stale
        assert started.wait(30)
        for g in (0.2, 0.3, 0.4, 0.7):                       # a burst while it solves
            last = s.request(Settings.of_scenario(sioux, gamma=g))
        gate.set()
        out = s.wait(last)
        assert out.generation == last and out.plan.gamma == 0.7
        assert calls == [0.1, 0.7]                           # 0.2 .. 0.4 were never solved
        assert s.dropped == 1                                # 0.1's result was thrown away
        assert [o.plan.gamma for o in shown] == [0.7]        # nothing stale reached the page
    finally:
        gate.set()
        s.close()


def test_the_curve_covers_gamma_without_and_with_drones(sioux, lm):
    s = PlanSession(sioux, lm, curve=True, curve_gammas=(0.0, 0.5, 1.0))
    try:
        s.start(Settings.of_scenario(sioux))
        c = s.wait_curve(120)
        assert c is not None and c.error is None
        for d in (False, True):
            assert [q[0] for q in c.points[d]] == [0.0, 0.5, 1.0]
            want = plan(sioux, lm, gamma=0.5, drones=d)
            assert c.points[d][1][2] == pytest.approx(want.metrics.parcel_latency_min, rel=1e-6)
    finally:
        s.close()
    assert CURVE_GAMMAS[0] == 0.0 and CURVE_GAMMAS[-1] == 1.0 and len(CURVE_GAMMAS) == 11


def test_the_curve_decomposes_no_paths(sioux, lm, monkeypatch):
    """The curve needs each plan's metrics only: its plans leave their truck paths undecomposed,
    with the same metrics."""
    import bimodal.layouts.link as link_mod

    key = Settings.of_scenario(sioux).replace(formulation="link")  # (the path form certifies by decomposing)
    want = session_mod._curve_points(sioux, lm, key, "auto", 60.0, (0.5,))

    def refuse(*a, **k):
        raise AssertionError("the curve decomposed a plan's paths")

    monkeypatch.setattr(link_mod, "decompose_flows", refuse)
    got = session_mod._curve_points(sioux, lm, key, "auto", 60.0, (0.5,))
    for d in (False, True):
        assert got[d][0][0] == 0.5
        assert got[d][0][1:] == pytest.approx(want[d][0][1:], rel=1e-9)


def test_a_new_request_interrupts_the_curve(sioux, lm, monkeypatch):
    s = PlanSession(sioux, lm, curve=True)
    seen = []
    real = session_mod.run_grid

    def grid(*a, progress=None, **kw):
        def prog(p):
            seen.append(p.gamma)
            if len(seen) == 2:
                s.request(Settings.of_scenario(sioux, gamma=0.3))
            progress(p)
        return real(*a, progress=prog, **kw)

    monkeypatch.setattr(session_mod, "run_grid", grid)
    try:
        s.start(Settings.of_scenario(sioux))
        out = s.wait(1, timeout=120)
        assert out is not None and out.plan.gamma == 0.3
        assert len(seen) >= 2 and seen[:2] == [0.0, 0.1]     # stopped after two gammas, then started again
    finally:
        s.close()


def test_drone_speed_changes_every_hubs_flights(networks_dir, lm):
    sc = load_scenario("sioux-falls-hubs", data_dir=networks_dir)
    st = Settings.of_scenario(sc).replace(drone_speed_km_h=50.0)
    fast = scenario_for(sc, st)
    assert np.all(fast.ops.hubs.drone_speed_km_h == 50.0)
    np.testing.assert_allclose(fast.ops.drone_edges.latency_h, sc.ops.drone_edges.distance_km / 50.0)
    assert scenario_for(sc, Settings.of_scenario(sc)) is sc
    paper = load_scenario("sioux-falls", data_dir=networks_dir)
    assert scenario_for(paper, Settings.of_scenario(paper).replace(drone_speed_km_h=50.0)).drone_speed_km_h == 50.0


def test_drone_range_rebuilds_every_hubs_flights(networks_dir, lm):
    sc = load_scenario("sioux-falls-hubs", data_dir=networks_dir)
    s0 = Settings.of_scenario(sc)
    assert s0.drone_range_km == 10.0
    short = scenario_for(sc, s0.replace(drone_range_km=3.0))
    assert np.all(short.ops.hubs.drone_range_km == 3.0)
    assert short.ops.drone_edges.n_edges < sc.ops.drone_edges.n_edges
    assert np.all(short.ops.drone_edges.distance_km <= 3.0 + 1e-9)
    both = scenario_for(sc, s0.replace(drone_range_km=3.0, drone_speed_km_h=50.0))
    np.testing.assert_allclose(both.ops.drone_edges.latency_h, both.ops.drone_edges.distance_km / 50.0)
    s = _session(sc, lm)
    try:
        far = s.wait(s.request(s0))
        near = s.wait(s.request(s0.replace(drone_range_km=3.0)))
        assert near.plan is not None and far.plan is not None
        assert near.plan.metrics.drone_share < far.plan.metrics.drone_share
        assert np.all(near.plan.scenario.ops.hubs.drone_range_km == 3.0)
    finally:
        s.close()
    paper = load_scenario("sioux-falls", data_dir=networks_dir)
    assert Settings.of_scenario(paper).drone_range_km is None            # no range control there


# ---------------------------------------------------------------------------------------
# isolate=True: solves in the session's process, stopped when a newer request arrives

def slow_plan_job(base, model, solver, limit, st):
    """A plan job whose gamma 0.1 solve takes two minutes (run in the child, by name)."""
    import time

    if st.gamma == 0.1:
        time.sleep(120)
    return session_mod._plan_job(base, model, solver, limit, st)


def _running(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _wait_for(cond, timeout=60.0):
    import time

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def test_isolated_a_burst_ends_with_the_last_plan_and_the_superseded_solve_is_stopped(sioux, lm, monkeypatch):
    monkeypatch.setattr(session_mod, "_plan_job", slow_plan_job)
    shown = []
    s = _session(sioux, lm, isolate=True, on_result=shown.append)
    try:
        s.request(Settings.of_scenario(sioux, gamma=0.1))             # two minutes, in flight
        assert _wait_for(lambda: s.worker.busy and s.worker.pid is not None)
        pid = s.worker.pid
        assert _running(pid)
        for g in (0.2, 0.3, 0.4, 0.7):                                # a burst while it solves
            last = s.request(Settings.of_scenario(sioux, gamma=g))
        out = s.wait(last, timeout=120)
        assert out.generation == last and out.plan.gamma == 0.7
        want = plan(sioux, lm, gamma=0.7, drones=True)
        assert out.plan.metrics.parcel_latency_min == pytest.approx(want.metrics.parcel_latency_min, rel=1e-12)
        killed = s.worker.killed_pids
        assert killed[0] == pid and s.cancelled >= 1
        # the stale solves no longer run (0.2 .. 0.4 are killed too if one started before the next came)
        assert all(_wait_for(lambda k=k: not _running(k), 10) for k in killed)
        assert s.worker.pid not in killed and _running(s.worker.pid)  # a fresh process solved 0.7
        assert [o.plan.gamma for o in shown] == [0.7]                 # nothing stale reached the page
        assert s.solved == s.cancelled + 1                            # every other solve was stopped
    finally:
        s.close()
    assert _wait_for(lambda: not _running(pid), 10)


def test_isolated_a_solve_past_the_wall_limit_is_stopped_with_a_message(sioux, lm, monkeypatch):
    monkeypatch.setattr(session_mod, "_plan_job", slow_plan_job)
    s = _session(sioux, lm, isolate=True, wall_limit_s=1.0)
    try:
        out = s.wait(s.request(Settings.of_scenario(sioux, gamma=0.1)), timeout=60)
        assert out.plan is None and out.error == "the solve took longer than 1 s and was stopped"
        (pid,) = s.worker.killed_pids
        assert _wait_for(lambda: not _running(pid), 10)
        s.wall_limit_s = 60.0                                          # (a fresh process starts within it)
        out = s.wait(s.request(Settings.of_scenario(sioux, gamma=0.6)), timeout=60)
        assert out.plan is not None and out.plan.gamma == 0.6          # the next solve works
    finally:
        s.close()


def test_isolated_errors_and_the_curve_come_back_from_the_process(sioux, lm):
    s = PlanSession(sioux, lm, curve=True, curve_gammas=(0.0, 1.0), isolate=True)
    try:
        s.start(Settings.of_scenario(sioux))
        c = s.wait_curve(120)
        assert c is not None and c.error is None
        for d in (False, True):
            want = plan(sioux, lm, gamma=1.0, drones=d)
            assert c.points[d][1][2] == pytest.approx(want.metrics.parcel_latency_min, rel=1e-9)
        with pytest.raises(BimodalError) as err:
            plan(sioux, lm, gamma=0.5, budget_usd_h=0.0)
        out = s.wait(s.request(Settings.of_scenario(sioux).replace(budget_usd_h=0.0)), timeout=60)
        assert out.plan is None and out.error == " ".join(str(err.value).split())
        assert s.worker.started == 1                                   # one process did it all
    finally:
        s.close()


def test_hubs_and_fleets_reach_the_planner(networks_dir, sioux, lm):
    from bimodal.errors import InputError
    from bimodal.explorer.session import hubs_for

    assert hubs_for(sioux, Settings.of_scenario(sioux)) is sioux     # unchanged: the paper's set-up itself
    two = scenario_for(sioux, Settings.of_scenario(sioux).replace(hubs=(9, 3)))
    assert two.ops.hubs.node.tolist() == [9, 3] and two.demand_parcels_h[3] == 0.0
    hubs = load_scenario("sioux-falls-hubs", data_dir=networks_dir)
    s0 = Settings.of_scenario(hubs)
    fl = scenario_for(hubs, s0.replace(drone_fleet_parcels_h=(100.0, float("inf"), 50.0)))
    assert fl.ops.hubs.drone_fleet_parcels_h.tolist() == [100.0, np.inf, 50.0]
    assert fl.ops.drone_edges.n_edges == hubs.ops.drone_edges.n_edges      # fleets do not move flights
    p = plan(fl, lm, gamma=0.5)
    assert p.drone_flow_parcels_h[fl.ops.drone_edges.hub == 2].sum() <= 50.0 + 1e-6
    s = _session(hubs, lm)
    try:
        out = s.wait(s.request(s0.replace(drone_fleet_parcels_h=(100.0, float("inf"), 50.0))))
        assert out.plan.metrics.parcel_latency_min == pytest.approx(p.metrics.parcel_latency_min, rel=1e-12)
        out = s.wait(s.request(s0.replace(hubs=())))
        assert out.plan is None and out.error.startswith("hubs: at least one hub is needed")
    finally:
        s.close()
    with pytest.raises(InputError, match="truck_fleet_trucks_h: 2 values for 3 hubs"):
        scenario_for(hubs, s0.replace(truck_fleet_trucks_h=(1.0, 2.0)))
    with pytest.raises(InputError, match=r"hubs\[0\].truck_fleet_trucks_h is -1.0"):
        scenario_for(hubs, s0.replace(truck_fleet_trucks_h=(-1.0, 2.0, 3.0)))


def test_sessions_solve_with_auto_and_clarabel_keeps_its_time_limit_there():
    # the network solver where it was measured faster; where auto hands a problem to Clarabel
    # (small networks, path forms) Clarabel keeps the session's time limit
    from bimodal.explorer.app import ExplorerApp

    assert PlanSession.__init__.__kwdefaults__["solver"] == "auto"
    assert ExplorerApp.__dataclass_fields__["solver"].default == "auto"
    assert session_mod._settings("auto", 7.0) == {"time_limit": 7.0}
    assert session_mod._settings("clarabel", 7.0) == {"time_limit": 7.0}
    assert session_mod._settings("osqp", 7.0) is None
    sc = load_scenario("chicago-regional")
    s = Settings.of_scenario(sc)
    p = session_mod._solve(sc, default_latency_model(), s, "auto", 30.0)
    assert "network" in p.strategy and p.status == "optimal"
    with pytest.raises(BimodalError, match="time_limit"):  # (Clarabel under auto, stopped at once)
        session_mod._solve(load_scenario("sioux-falls"), default_latency_model(),
                           Settings.of_scenario(load_scenario("sioux-falls")), "auto", 1e-6)
