"""QP assembly: link form vs path form, exact path Hessian, Sioux Falls path set, backends."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bimodal.errors import InfeasibleError
from bimodal.paths import PathLimitError
from bimodal.planner import plan
from bimodal.problem import build_problem
from bimodal.scenario import load_scenario
from bimodal.solvers import available_solvers

from conftest import random_scenario, small_scenario, test_model, unit_model


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("gamma", [0.0, 0.3, 1.0])
@pytest.mark.parametrize("drones", [True, False])
def test_link_form_equals_path_form_with_all_simple_paths(seed, gamma, drones):
    sc = random_scenario(seed)
    model = unit_model((0.3, 0.2, 0.05))
    try:
        link = plan(sc, model, gamma=gamma, drones=drones, formulation="link")
    except InfeasibleError as err:  # an unreachable destination without drones: both must refuse
        with pytest.raises(type(err)):
            plan(sc, model, gamma=gamma, drones=drones, formulation="path")
        return
    path = plan(sc, model, gamma=gamma, drones=drones, formulation="path")  # K = n - 1: all paths
    assert link.metrics.objective_h == pytest.approx(path.metrics.objective_h, rel=1e-6, abs=1e-9)
    if gamma > 0:  # edge flows are unique when gamma > 0 (P positive definite on x)
        np.testing.assert_allclose(link.x_veh_h, path.x_veh_h, atol=1e-4 * max(1, link.x_veh_h.max()))
    # gamma = 0: the lexicographic optimum has equal parcel latency too
    assert link.metrics.parcel_latency_h == pytest.approx(path.metrics.parcel_latency_h, rel=1e-5)


def test_objective_constant_and_terms_reproduce_the_metrics():
    sc = random_scenario(5)
    model = unit_model((0.3, 0.2, 0.05))
    p = plan(sc, model, gamma=0.4)
    # the solver's objective (QP with constant) equals J recomputed from x and y
    assert p.qp_objective_h == pytest.approx(p.metrics.objective_h, rel=1e-6)


def test_sioux_falls_has_1133_paths_and_24_three_lane_edges(networks_dir):
    sc = load_scenario("sioux-falls", data_dir=networks_dir)
    assert int((sc.network.edge_class == 1).sum()) == 24
    assert sc.network.class_names[1] == "three-lane"
    prob = build_problem(sc, test_model(), gamma=0.5)
    assert prob.n_paths == 1133
    assert prob.paths.lengths().max() == 8
    assert sc.beta_veh_h == pytest.approx(81000)
    assert sc.network.nominal_flow_veh_h.sum() == pytest.approx(81000)
    assert sc.total_demand_parcels_h == pytest.approx(23 * 5000)


def test_path_count_refusal_names_the_count(networks_dir):
    sc = load_scenario("sioux-falls", data_dir=networks_dir)
    with pytest.raises(PathLimitError, match="more than 1,000 paths"):
        build_problem(sc, test_model(), gamma=0.5, max_path_edges=8, max_paths=1000)


@pytest.mark.parametrize("solver", available_solvers())
@pytest.mark.parametrize("drones", [True, False])
def test_backends_agree_on_sioux_falls(networks_dir, solver, drones):
    sc = load_scenario("sioux-falls", data_dir=networks_dir)
    ref = plan(sc, test_model(), gamma=0.5, drones=drones, solver="clarabel")
    p = plan(sc, test_model(), gamma=0.5, drones=drones, solver=solver)
    assert p.metrics.objective_h == pytest.approx(ref.metrics.objective_h, rel=1e-5)
    assert p.metrics.parcel_latency_h == pytest.approx(ref.metrics.parcel_latency_h, rel=1e-4)
    assert p.metrics.societal_latency_h == pytest.approx(ref.metrics.societal_latency_h, rel=1e-4)


@pytest.mark.parametrize("solver", available_solvers())
def test_backends_agree_on_the_example_link_form(solver):
    sc = load_scenario("example")
    for g in (0.0, 1.0):
        ref = plan(sc, test_model(), gamma=g, solver="clarabel", formulation="link")
        p = plan(sc, test_model(), gamma=g, solver=solver, formulation="link")
        assert p.metrics.objective_h == pytest.approx(ref.metrics.objective_h, rel=1e-5)



# ------------------------------------------------------------------------------ latency per vehicle type
def _equal_planes(model):
    """``model`` with trucks' and cars' planes equal to its all-vehicle plane (per-type selected)."""
    import dataclasses

    from bimodal.latency import LatencyModel

    classes = {n: dataclasses.replace(c, w_truck=c.w, w_car=c.w) for n, c in model.classes.items()}
    return LatencyModel(classes=classes, provenance={"source": "test"}).with_latency("per-type")


@pytest.mark.parametrize("name", ["example", "sioux-falls"])
def test_per_type_with_equal_planes_is_the_papers_model(name, networks_dir):
    from bimodal.latency import LatencyKind, default_latency_model

    sc = load_scenario(name, data_dir=networks_dir)
    paper = default_latency_model().with_latency("paper")
    typed = _equal_planes(paper)
    assert typed.latency is LatencyKind.PER_TYPE and paper.latency is LatencyKind.PAPER
    for gamma, drones in ((0.0, True), (0.5, True), (1.0, False)):
        a = plan(sc, paper, gamma=gamma, drones=drones, formulation="link")
        b = plan(sc, typed, gamma=gamma, drones=drones, formulation="link")
        for k, v in a.metrics.to_dict().items():
            assert getattr(b.metrics, k) == pytest.approx(v, rel=1e-9, abs=1e-12), (gamma, drones, k)
        scale = max(1.0, float(np.abs(a.x_veh_h).max()))
        np.testing.assert_allclose(b.x_veh_h, a.x_veh_h, rtol=0, atol=1e-9 * scale)


def test_per_type_planes_change_the_plan_the_right_way():
    # trucks slower than the all-vehicle mean, cars as the mean: parcel latency rises, and the
    # problem's objective uses the trucks' curvature
    import dataclasses

    from bimodal.latency import LatencyModel

    sc = random_scenario(3)
    base = unit_model((1.0, 0.1, 0.01))
    classes = {n: dataclasses.replace(c, w_truck=tuple(2 * v for v in c.w), w_car=c.w) for n, c in base.classes.items()}
    typed = LatencyModel(classes=classes, provenance={"source": "test"})
    pa = build_problem(sc, base, gamma=0.5)
    pt = build_problem(sc, typed, gamma=0.5)
    np.testing.assert_allclose(pt.terms.p_x, 2 * pa.terms.p_x)
    np.testing.assert_allclose(pt.terms.ls_x, pa.terms.ls_x)
    assert plan(sc, typed, gamma=1.0).metrics.parcel_latency_h > plan(sc, base, gamma=1.0).metrics.parcel_latency_h


def test_scenario_names_the_latency_and_a_chosen_one_wins(tmp_path):
    import dataclasses

    from bimodal.errors import InputError
    from bimodal.latency import LatencyKind, LatencyModel

    base = unit_model((1.0, 0.1, 0.01))
    classes = {n: dataclasses.replace(c, w_truck=tuple(2 * v for v in c.w), w_car=c.w) for n, c in base.classes.items()}
    typed = LatencyModel(classes=classes, provenance={"source": "test"})
    sc = random_scenario(2)
    assert typed.latency is LatencyKind.PER_TYPE and sc.latency is None
    paper_sc = sc.replace(latency=LatencyKind.PAPER)
    assert build_problem(paper_sc, typed, gamma=0.5).latency.kind is LatencyKind.PAPER
    # an explicit selection on the model wins over the scenario's
    assert build_problem(paper_sc, typed.with_latency("per-type"), gamma=0.5).latency.kind is LatencyKind.PER_TYPE
    # read from [solve] latency; an unknown name is refused naming the field
    text = (Path(__file__).resolve().parents[1] / "src/bimodal/scenarios/example.toml").read_text()
    f = tmp_path / "s.toml"
    f.write_text(text.replace("[solve]\n", '[solve]\nlatency = "paper"\n'))
    assert load_scenario(str(f)).latency is LatencyKind.PAPER
    f.write_text(text.replace("[solve]\n", '[solve]\nlatency = "typed"\n'))
    with pytest.raises(InputError, match=r"field 'solve.latency' is 'typed', expected one of paper, per-type"):
        load_scenario(str(f))


# ------------------------------------------------------------------------------ max of planes: a cone program
def _one_plane_cone(model):
    """``model`` with its all-vehicle plane as a maximum of one plane (max-of-planes selected)."""
    import dataclasses

    from bimodal.latency import LatencyModel

    classes = {n: dataclasses.replace(c, planes=(c.w,), truck_planes=None, car_planes=None)
               for n, c in model.classes.items()}
    return LatencyModel(classes=classes, provenance={"source": "test"}).with_latency("max-of-planes")


@pytest.mark.parametrize("name, kw", [("example", {"formulation": "link"}), ("example", {"formulation": "path"}),
                                      ("example", {"formulation": "path", "path_hessian": "lifted"}),
                                      ("sioux-falls", {"formulation": "link"}),
                                      ("sioux-falls-hubs", {"formulation": "link"})])
def test_cone_program_with_one_plane_is_the_qp(name, kw, networks_dir):
    from bimodal.latency import default_latency_model
    from bimodal.planner import solve_problem

    sc = load_scenario(name, data_dir=networks_dir)
    paper = default_latency_model().with_latency("paper")
    cone = _one_plane_cone(paper)
    for gamma, drones in ((0.5, True), (1.0, True), (1.0, False), (0.2, True)):
        pa = build_problem(sc, paper, gamma=gamma, drones=drones, **kw)
        pc = build_problem(sc, cone, gamma=gamma, drones=drones, **kw)
        assert pc.qp.has_cones and not pa.qp.has_cones and pc.qp.n > pa.qp.n
        a, b = solve_problem(pa), solve_problem(pc)
        assert b.verification.ok
        assert b.metrics.objective_h == pytest.approx(a.metrics.objective_h, rel=1e-7), (gamma, drones)
        assert b.metrics.parcel_latency_h == pytest.approx(a.metrics.parcel_latency_h, rel=1e-5)
        assert b.metrics.societal_latency_h == pytest.approx(a.metrics.societal_latency_h, rel=1e-6)


def _two_planes():
    # two parallel edges hub 0 -> node 1 (1 km), f0 = 0 and 2, planes per km (w0, w1, w2):
    # (1, 1, 0) and (0, 2, 1): l_1(x) = max(1 + x, 3x) (a kink at x = 1/2), l_2(x) = 2 + 3x
    from bimodal.latency import LatencyModel

    sc = small_scenario([(0, 1), (0, 1)], n_nodes=2, demand=[0, 0.6], f0=[0, 2], m=1.0)
    model = LatencyModel.from_weights({"road": (1.0, 1.0, 0.0)}, {"road": 1.0}, provenance={"source": "test"},
                                      planes={"road": [(1.0, 1.0, 0.0), (0.0, 2.0, 1.0)]})
    return sc, model.with_latency("max-of-planes")


def test_cone_program_with_two_planes_has_the_hand_derived_optimum():
    # gamma = 1, no drones, m = 1: minimise x1 l_1(x1) + x2 l_2(x2) with x1 + x2 = 0.6. At the
    # kink x1 = 1/2 the marginal cost of edge 1 is [2, 3], that of edge 2 at x2 = 0.1 is
    # 2 + 6 x2 = 2.6, inside it: the optimum. (Either plane alone would give x1 = 0.575 or 7/15.)
    sc, model = _two_planes()
    p = plan(sc, model, gamma=1.0, drones=False)
    np.testing.assert_allclose(p.x_veh_h, [0.5, 0.1], atol=1e-6)
    assert p.metrics.parcel_latency_h == pytest.approx((0.5 * 1.5 + 0.1 * 2.3) / 0.6, rel=1e-6)
    # LS = f0_2 l_2(x2) / beta = 2 * 2.3 / 2 (the cars' latency is the same maximum)
    assert p.metrics.societal_latency_h == pytest.approx(2.3, rel=1e-6)
    assert p.strategy == "direct"


def test_cone_program_only_clarabel_and_no_hop_layers():
    from bimodal.errors import InputError

    sc, model = _two_planes()
    for solver in ("osqp", "highs"):
        with pytest.raises(InputError, match=rf"solver: {solver} solves quadratic programs only, and this problem is "
                                             r"a second-order cone program") as info:
            plan(sc, model, gamma=1.0, drones=False, solver=solver)
        assert info.value.parameter == "solver"
    # the network solver falls back to Clarabel and says so
    assert plan(sc, model, gamma=1.0, drones=False, solver="network").strategy.startswith(
        "network (not for a cone program: clarabel)")
    ex = load_scenario("example")
    with pytest.raises(InputError, match="a max-of-planes latency .* is written in the link form") as info:
        build_problem(ex, _one_plane_cone(test_model()), gamma=0.5, formulation="path", path_hessian="hop-layered")
    assert info.value.parameter == "formulation"


@pytest.mark.parametrize("gamma", [0.0, 0.3, 1.0])
def test_cone_program_objective_is_the_metrics_J(gamma):
    # trucks with two planes on one class, cars with one: at the optimum every epigraph
    # variable is tight, so the program's objective is J of the plan's own metrics
    from bimodal.latency import LatencyModel
    from bimodal.planner import solve_problem

    model = LatencyModel.load(Path(__file__).resolve().parent / "data/latency/typed_model.json")
    prob = build_problem(load_scenario("example"), model.with_latency("max-of-planes"), gamma=gamma,
                         formulation="link")
    p = solve_problem(prob)
    # (at gamma = 0 the tie-break's program, least parcel latency at that LS, is a second run)
    assert prob.qp.has_cones and p.verification.ok and len(p.solver_runs) == (2 if gamma == 0.0 else 1)
    assert p.solver_runs[0].objective / prob.objective_scale == pytest.approx(p.metrics.objective_h, rel=1e-6)


def test_problems_of_one_scenario_share_its_path_set_and_link_layout():
    from bimodal import problem as problem_module

    sc = random_scenario(3, n=7, formulation="path")
    model = unit_model((0.3, 0.2, 0.05))
    a = build_problem(sc, model, gamma=0.2)
    b = build_problem(sc, model, gamma=0.7)
    assert b.paths is a.paths and b.layout is a.layout  # enumerated and laid out once
    # the QPs share the rows, frozen: nothing can write into them
    assert b.qp.A_eq is a.qp.A_eq and not a.qp.A_eq.data.flags.writeable
    # other forms and drone settings have their own layouts
    assert build_problem(sc, model, gamma=0.2, formulation="link").layout is not a.layout
    assert build_problem(sc, model, gamma=0.2, drones=False).layout is not a.layout
    # a scenario rebuilt from the same fields is another object: its own entries, equal values
    fresh = build_problem(sc.replace(), model, gamma=0.2)
    assert fresh.paths is not a.paths and fresh.layout is not a.layout
    np.testing.assert_array_equal(fresh.paths.edges, a.paths.edges)
    for name in ("P", "A_eq", "A_ineq"):
        assert (getattr(fresh.qp, name) != getattr(a.qp, name)).nnz == 0
    np.testing.assert_array_equal(fresh.qp.q, a.qp.q)
    # writing into one QP does not reach the shared rows
    if a.qp.A_eq.data.flags.writeable:
        a.qp.A_eq.data[:] = 99.0
    assert (build_problem(sc, model, gamma=0.2).qp.A_eq != fresh.qp.A_eq).nnz == 0
    assert len(problem_module._MEMO[sc]) <= problem_module._MEMO_ENTRIES


def test_scenario_memo_is_bounded_and_goes_with_its_scenario(monkeypatch):
    import gc
    import weakref

    from bimodal import problem as problem_module

    sc = random_scenario(4, n=7, formulation="path")
    model = unit_model((0.3, 0.2, 0.05))
    for k in range(1, 7):  # 6 path sets and 6 relaxation layouts: more than a scenario keeps
        build_problem(sc, model, gamma=0.5, max_path_edges=k)
    assert len(problem_module._MEMO[sc]) == problem_module._MEMO_ENTRIES
    # the newest are kept, the oldest dropped
    assert build_problem(sc, model, gamma=0.5, max_path_edges=6).paths is \
        build_problem(sc, model, gamma=0.5, max_path_edges=6).paths
    assert ("paths", 1, 2_000_000) not in problem_module._MEMO[sc]
    # arrays above the size bound are computed anew every time
    monkeypatch.setattr(problem_module, "_MEMO_MAX_SIZE", 0)
    other = random_scenario(5, n=7, formulation="path")
    first, again = build_problem(other, model, gamma=0.5), build_problem(other, model, gamma=0.5)
    assert again.paths is not first.paths and again.layout is not first.layout and again.weights is not first.weights
    # the entries do not keep their scenario alive
    ref = weakref.ref(sc)
    del sc
    gc.collect()
    assert ref() is None


def test_planes_are_kept_for_the_last_model_and_never_mixed_up():
    sc = random_scenario(6, n=7)
    one, two = unit_model((0.3, 0.2, 0.05)), unit_model((0.6, 0.1, 0.02))
    a = build_problem(sc, one, gamma=0.5)
    assert build_problem(sc, one, gamma=0.1).weights is a.weights  # computed once per model
    assert not a.weights.flags.writeable
    net = sc.network
    for model in (two, one, two):  # each model gets its own planes, whichever came before
        p = build_problem(sc, model, gamma=0.5)
        np.testing.assert_array_equal(p.weights, model.edge_weights(net.class_names, net.edge_class, net.length_km))
        np.testing.assert_array_equal(p.latency.truck_plane, p.weights)
