"""Tests of bimodal.solution.verified_flows: verify, snap round-off, decompose, re-derive x and y.

The network of most tests (hub 0, demand 4 and 6 at nodes 1 and 2, m = 1, so D / m = 10
trucks/h and the verification tolerance is 1e-4 trucks/h; values below 1e-7 are snapped)::

    e0: 0 -> 1    e1: 1 -> 2    e2: 0 -> 2    e3: 2 -> 3    e4: 2 -> 0
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bimodal.errors import SolverError
from bimodal.layouts import build_hop_layout
from bimodal.problem import budget_in_trucks, build_problem
from bimodal.reach import truck_capacity_trucks_h
from bimodal.solution import VerifiedFlows, verified_flows

from conftest import small_scenario, unit_model

EDGES = [(0, 1), (1, 2), (0, 2), (2, 3), (2, 0)]


def _scenario(**kw):
    args = dict(n_nodes=4, demand=[0, 4, 6, 0], m=1, truck_usd_h=0.2, drone_usd_h=0.5, budget_usd_h=3.5,
                drone_km=[0, 1, 2, 3], formulation="path", max_path_edges=2)
    args.update(kw)
    return small_scenario(EDGES, **args)


def _link(**kw):
    return build_problem(_scenario(**kw), unit_model(), gamma=0.5, formulation="link")


def _as_dict(pf):
    return {tuple(int(e) for e in pf.paths.edges_of(p)): float(f) for p, f in enumerate(pf.flow_veh_h)}


# ---------------------------------------------------------------------------- link layout
def test_round_off_is_snapped_to_exact_flows():
    prob = _link()
    lay = prob.layout
    z = lay.z_of(np.array([2.0, 0.0, 6.0, 0, 0]), np.array([0, 2.0, 6.0, 0]))
    z[1] = -1e-9        # x12 = -1e-8 veh/h: round-off below the tolerance
    z[4] += 1e-8        # y2 a hair above d / m
    out = verified_flows(prob, z, what="test", solver="none")
    assert isinstance(out, VerifiedFlows) and out.verification.ok
    np.testing.assert_array_equal(out.x_veh_h, [2.0, 0.0, 6.0, 0.0, 0.0])
    np.testing.assert_array_equal(out.y_trucks_h, [0.0, 2.0, 6.0, 0.0])
    assert np.all(out.x_veh_h >= 0) and out.y_trucks_h[2] <= 6.0


def test_decomposed_paths_x_and_y_agree_exactly():
    prob = _link()
    lay = prob.layout
    z = lay.z_of(np.array([3.0, 1.0, 5.0, 0, 0]), np.array([0, 2.0, 6.0, 0]))
    out = verified_flows(prob, z, what="test", solver="none")
    pf = out.path_flows
    np.testing.assert_array_equal(pf.edge_flow_veh_h(), out.x_veh_h)
    y = pf.end_flow()
    y[0] = 0.0
    np.testing.assert_array_equal(y, out.y_trucks_h)
    assert pf.residual_max == 0.0 and pf.cycle_edge_flow_veh_h is None
    assert _as_dict(pf) == {(0,): pytest.approx(2.0), (0, 1): pytest.approx(1.0), (2,): pytest.approx(5.0)}
    pf.paths.validate(prob.scenario.network)


def test_cycles_are_cancelled_and_x_rederived_from_the_paths():
    # 0 -> 1 <-> 2: 3 trucks into 1, 2 delivered there, 1 on to 2; plus 0.5 circling 1-2-1
    sc = small_scenario([(0, 1), (1, 2), (2, 1)], n_nodes=3, demand=[0, 2, 1], m=1, truck_usd_h=0.2,
                        budget_usd_h=100, drone_km=[0, 1, 1])
    prob = build_problem(sc, unit_model(), gamma=0.5)
    z = prob.layout.z_of(np.array([3.0, 1.5, 0.5]), np.array([0.0, 2.0, 1.0]))
    out = verified_flows(prob, z, what="test", solver="none")
    np.testing.assert_allclose(out.x_veh_h, [3.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(out.y_trucks_h, [0.0, 2.0, 1.0], atol=1e-12)
    assert out.path_flows.cycle_flow_cancelled_veh_h == pytest.approx(0.5)
    assert out.path_flows.cycle_edge_flow_veh_h is None and out.path_flows.residual_max == 0.0


def test_a_z_that_breaks_conservation_is_refused():
    prob = _link()
    z = prob.layout.z_of(np.array([3.0, 0.0, 6.0, 0, 0]), np.array([0, 2.0, 6.0, 0]))  # 1 truck lost at node 1
    with pytest.raises(SolverError) as info:
        verified_flows(prob, z, what="gamma=0.5, link form", solver="mysolver")
    msg = str(info.value)
    assert msg.startswith("gamma=0.5, link form: solver mysolver returned a solution that fails verification")
    assert "max_conservation_trucks_h=1" in msg
    assert info.value.values["solver"] == "mysolver"


def test_conservation_just_within_the_tolerance_is_accepted():
    prob = _link()
    z = prob.layout.z_of(np.array([2.0 + 5e-5, 0.0, 6.0, 0, 0]), np.array([0, 2.0, 6.0, 0]))
    out = verified_flows(prob, z, what="test", solver="none")
    # decomposed with the arrivals of x: the extra 5e-5 ends at node 1
    assert out.verification.ok
    assert out.y_trucks_h[1] == pytest.approx(2.0 + 5e-5)
    with pytest.raises(SolverError):
        verified_flows(prob, prob.layout.z_of(np.array([2.0 + 2e-4, 0.0, 6.0, 0, 0]), np.array([0, 2.0, 6.0, 0])),
                       what="test", solver="none")


def test_round_off_of_the_problems_scale_on_tiny_truck_flows_is_accepted():
    # nearly everything by drone: trucks carry 1e-6 trucks/h, and the solver's round-off of
    # the problem's scale (6e-12) leaves node 1 with more out than in; the verification
    # accepts it (its tolerance is 1e-4 trucks/h here), and so must the decomposition, whose
    # tolerance relative to the truck flows alone (1e-12) refused it
    prob = _link(budget_usd_h=100.0)
    f, r = 1e-6, 6e-12
    z = prob.layout.z_of(np.array([f, f + r, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, f + r, 0.0]))
    out = verified_flows(prob, z, what="test", solver="none")
    assert out.verification.ok
    assert out.path_flows.paths.n_paths == 1 and out.path_flows.flow_veh_h[0] == pytest.approx(f, rel=1e-5)


@pytest.mark.parametrize("change, x, y, field", [
    # the plan costs 0.2 * 8 + 0.5 * 2 = 2.6
    (dict(budget_usd_h=2.59), [2, 0, 6, 0, 0], [0, 2, 6, 0], "budget_excess_usd_h=0.01"),
    (dict(), [2, 0, 7, 0, 0], [0, 2, 7, 0], "max_over_demand_parcels_h=1"),
    (dict(), [2, 0, 6, 0, 0], [0, 2.5, 6, 0], "max_conservation_trucks_h=0.5"),
])
def test_other_violations_are_refused(change, x, y, field):
    prob = _link(**change)
    z = np.array(x, float)[prob.layout.edges] / prob.layout.x_unit_veh_h
    z = np.concatenate([z, np.array(y, float)[prob.layout.destinations]])
    with pytest.raises(SolverError, match=field):
        verified_flows(prob, z, what="test", solver="none")


# ---------------------------------------------------------------------------- path variables
def test_path_variables_keep_the_solvers_flows_snapped():
    prob = build_problem(_scenario(), unit_model(), gamma=0.5, path_hessian="lifted")
    lay = prob.layout
    assert not lay.decomposes
    f = np.array([2.0, 6.0 + 1e-8, 1e-12])  # paths 0-1, 0-2, 0-1-2 (the last is round-off)
    A = lay.paths.edge_incidence().toarray()
    x = A @ f
    x[2] += 3e-8  # the solver's x differs from A f by round-off
    out = verified_flows(prob, np.concatenate([f, x]), what="test", solver="none")
    np.testing.assert_array_equal(out.x_veh_h, np.where(x <= 1e-7, 0.0, x))
    np.testing.assert_array_equal(out.y_trucks_h, [0.0, 2.0, 6.0, 0.0])  # clipped to d / m
    pf = out.path_flows
    assert pf.paths.n_paths == 2 and pf.residual_max == pytest.approx(3e-8, rel=1e-6)


# ---------------------------------------------------------------------------- hop-layered
def test_hop_walks_are_rederived_as_simple_paths():
    # hop layout over K = 3 on 0 -> 1 <-> 2: 0.5 trucks walk 0-1-2-1 and end at 1 after 3 edges
    sc = small_scenario([(0, 1), (1, 2), (2, 1)], n_nodes=3, demand=[0, 3, 1], m=1, truck_usd_h=0.2,
                        budget_usd_h=100, drone_km=[0, 1, 1], formulation="path", max_path_edges=3)
    prob = build_problem(sc, unit_model(), gamma=0.5, path_hessian="hop-layered")
    c, r = budget_in_trucks(sc)
    lay, _ = build_hop_layout(sc, True, prob.reachable, 3, truck_capacity_trucks_h(sc), c, r, prob.n_paths)
    prob = dataclasses.replace(prob, layout=lay)  # the flows only need the layout
    z = np.array([3.5, 1.5, 0.5, 2.0, 1.0, 0.5])
    out = verified_flows(prob, z, what="test", solver="none")
    np.testing.assert_allclose(out.x_veh_h, [3.5, 1.0, 0.0])
    np.testing.assert_allclose(out.y_trucks_h, [0.0, 2.5, 1.0])
    assert _as_dict(out.path_flows) == {(0,): pytest.approx(2.5), (0, 1): pytest.approx(1.0)}
    assert out.path_flows.residual_max == 0.0


# ---------------------------------------------------------------------------- decompose later or never
def test_lazy_and_none_keep_the_verified_solver_flows_and_defer_the_paths():
    from bimodal.errors import InputError
    from bimodal.lazy_paths import DeferredPathFlows

    # the cycle example: decomposing would cancel the 0.5 circling 1-2-1; deferred, x keeps it
    sc = small_scenario([(0, 1), (1, 2), (2, 1)], n_nodes=3, demand=[0, 2, 1], m=1, truck_usd_h=0.2,
                        budget_usd_h=100, drone_km=[0, 1, 1])
    prob = build_problem(sc, unit_model(), gamma=0.5)
    z = prob.layout.z_of(np.array([3.0, 1.5, 0.5]), np.array([0.0, 2.0, 1.0]))
    full = verified_flows(prob, z, what="test", solver="none")
    lazy = verified_flows(prob, z, what="test", solver="none", decompose="lazy")
    none = verified_flows(prob, z, what="test", solver="none", decompose="none")
    for out in (lazy, none):
        assert isinstance(out.path_flows, DeferredPathFlows) and out.verification.ok
        np.testing.assert_array_equal(out.x_veh_h, [3.0, 1.5, 0.5])
        np.testing.assert_array_equal(out.y_trucks_h, [0.0, 2.0, 1.0])
    assert not lazy.path_flows.decomposed
    assert _as_dict(lazy.path_flows) == _as_dict(full.path_flows)  # on first use: the same paths
    assert lazy.path_flows.decomposed and lazy.path_flows.cycle_flow_cancelled_veh_h == pytest.approx(0.5)
    with pytest.raises(InputError, match="not decomposed .decompose is 'none'") as err:
        none.path_flows.paths
    assert err.value.parameter == "decompose"



def test_path_variables_are_their_paths_whatever_decompose_says():
    """decompose only defers a decomposition: a path form's paths are its variables."""
    from bimodal.decomposition import PathFlows

    prob = build_problem(_scenario(), unit_model(), gamma=0.5, path_hessian="lifted")
    f = np.array([2.0, 6.0, 0.0])
    z = np.concatenate([f, prob.layout.paths.edge_incidence().toarray() @ f])
    out = verified_flows(prob, z, what="test", solver="none", decompose="none")
    assert isinstance(out.path_flows, PathFlows) and out.path_flows.paths.n_paths == 2
