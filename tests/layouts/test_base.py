"""Tests of bimodal.layouts.base (Layout, QPRows, freeze) and of the problem over each layout:
which layout each formulation gets (bimodal.problem.layout_for), DeliveryProblem's
formulation / is_relaxation, with_gamma, and the errors build_problem raises."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp

from bimodal.errors import InfeasibleError, InputError
from bimodal.formulation import AllPaths, GivenPaths, KShortestPaths, LinkForm, PathWriting
from bimodal.layouts import (ExplicitPathLayout, HopLayout, Layout, LiftedPathLayout, LinkLayout, QPRows)
from bimodal.layouts.base import freeze
from bimodal.paths import PathSet
from bimodal.problem import build_problem, check_gamma, layout_for

from conftest import small_scenario, unit_model

EDGES = [(0, 1), (1, 2), (0, 2), (2, 3), (2, 0)]


def _scenario(**kw):
    args = dict(n_nodes=4, demand=[0, 4, 6, 0], m=1, truck_usd_h=0.2, drone_usd_h=0.5, budget_usd_h=3.5,
                drone_km=[0, 1, 2, 3], formulation="path", max_path_edges=2)
    args.update(kw)
    return small_scenario(EDGES, **args)


class _Minimal(Layout):
    """The least a layout must define."""

    formulation = "link"
    diagonal_hessian = True

    def path_flows(self, network, hub, z, x, tolerance):  # pragma: no cover - not called
        raise NotImplementedError


def _minimal(y_offset=None):
    X = sp.csr_matrix(np.array([[2.0, 0.0], [0.0, 0.0], [0.0, 1.0]]))
    Y = sp.csr_matrix(np.array([[0.0, 0.0], [1.0, 0.0]]))
    return _Minimal(x_of_z=X, y_of_z=Y, y_offset=y_offset, lb=np.zeros(2), ub=np.full(2, np.inf))


# ---------------------------------------------------------------------------- freeze
def test_freeze_makes_arrays_and_sparse_parts_read_only():
    a = np.arange(3.0)
    csr = sp.csr_matrix(np.eye(3))
    csc = sp.csc_matrix(np.eye(3))
    freeze(a, None, csr, csc)
    for arr in (a, csr.data, csr.indices, csr.indptr, csc.data, csc.indices, csc.indptr):
        assert not arr.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 5


def test_freeze_works_in_place_and_accepts_nothing():
    a = np.zeros(2)
    freeze(a)
    assert not a.flags.writeable
    freeze()  # no arrays: nothing to do
    freeze(None, None)


# ---------------------------------------------------------------------------- Layout
def test_layout_is_abstract():
    with pytest.raises(TypeError, match="abstract"):
        Layout(x_of_z=sp.csr_matrix((1, 1)), y_of_z=sp.csr_matrix((1, 1)), y_offset=None,  # type: ignore[abstract]
               lb=np.zeros(1), ub=np.zeros(1))


def test_layout_defaults():
    lay = _minimal()
    assert lay.n_z == 2 and lay.n_paths is None and lay.decomposes is True


def test_layout_freezes_what_it_is_given():
    lay = _minimal(np.array([0.0, 3.0]))
    for arr in (lay.x_of_z.data, lay.y_of_z.indices, lay.y_offset, lay.lb, lay.ub):
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        lay.lb = np.ones(2)


def test_split_maps_z_and_adds_the_offset():
    x, y = _minimal().split(np.array([1.5, 4.0]))
    np.testing.assert_array_equal(x, [3.0, 0.0, 4.0])
    np.testing.assert_array_equal(y, [0.0, 1.5])
    x, y = _minimal(np.array([7.0, 3.0])).split(np.array([1.5, 4.0]))
    np.testing.assert_array_equal(x, [3.0, 0.0, 4.0])
    np.testing.assert_array_equal(y, [7.0, 4.5])


def test_qp_rows_are_frozen():
    rows = QPRows(A_eq=None, b_eq=None, A_ineq=None, b_ineq=None)
    with pytest.raises(dataclasses.FrozenInstanceError):
        rows.b_eq = np.zeros(1)


def test_every_layout_kind_declares_its_formulation_and_hessian():
    assert (LinkLayout.formulation, LinkLayout.diagonal_hessian, LinkLayout.decomposes) == ("link", True, True)
    assert (HopLayout.formulation, HopLayout.diagonal_hessian, HopLayout.decomposes) == ("path", False, True)
    assert (LiftedPathLayout.formulation, LiftedPathLayout.diagonal_hessian,
            LiftedPathLayout.decomposes) == ("path", True, False)
    assert (ExplicitPathLayout.formulation, ExplicitPathLayout.diagonal_hessian,
            ExplicitPathLayout.decomposes) == ("path", False, False)


# ---------------------------------------------------------------------------- which layout
def _given():
    sc = _scenario()
    return GivenPaths(PathSet.from_edge_lists(sc.network, 0, [[0], [2], [0, 1]]))


@pytest.mark.parametrize("form, kind", [
    (LinkForm(), LinkLayout),
    (AllPaths(2), LinkLayout),
    (AllPaths(2, PathWriting.HOP_LAYERED), HopLayout),
    (AllPaths(2, PathWriting.LIFTED), LiftedPathLayout),
    (AllPaths(2, PathWriting.EXPLICIT), ExplicitPathLayout),
    (KShortestPaths(2), LiftedPathLayout),
    (KShortestPaths(2, PathWriting.LIFTED), LiftedPathLayout),
    (KShortestPaths(2, PathWriting.EXPLICIT), ExplicitPathLayout),
    (GivenPaths(None), LiftedPathLayout),  # type: ignore[arg-type]
    (GivenPaths(None, PathWriting.EXPLICIT), ExplicitPathLayout),  # type: ignore[arg-type]
])
def test_layout_for(form, kind):
    assert layout_for(form) is kind


@pytest.mark.parametrize("how, kind, formulation, relaxation", [
    (dict(formulation="link"), LinkLayout, "link", False),
    (dict(), LinkLayout, "link", True),                              # P_K written AUTO
    (dict(path_hessian="hop-layered"), HopLayout, "path", False),
    (dict(path_hessian="lifted"), LiftedPathLayout, "path", False),
    (dict(path_hessian="explicit"), ExplicitPathLayout, "path", False),
    (dict(k_shortest=2), LiftedPathLayout, "path", False),
    (dict(k_shortest=2, path_hessian="explicit"), ExplicitPathLayout, "path", False),
    (dict(formulation=AllPaths(2), layout=LinkLayout), LinkLayout, "link", True),
    (dict(formulation=KShortestPaths(2), layout=LinkLayout), LinkLayout, "link", True),
    (dict(formulation=LinkForm(), layout=LinkLayout), LinkLayout, "link", False),
])
def test_problem_formulation_and_relaxation_are_truthful(how, kind, formulation, relaxation):
    prob = build_problem(_scenario(), unit_model(), gamma=0.5, **how)
    assert type(prob.layout) is kind
    assert prob.formulation == formulation == prob.layout.formulation
    assert prob.is_relaxation is relaxation
    # the formulation asked for is kept: a relaxation still names the path form
    assert prob.form.name == ("link" if isinstance(prob.form, LinkForm) else "path")
    assert (prob.n_paths is None) == isinstance(prob.form, LinkForm)


def test_given_paths_get_a_lifted_layout_over_them():
    g = _given()
    prob = build_problem(_scenario(), unit_model(), gamma=0.5, formulation=g)
    assert type(prob.layout) is LiftedPathLayout and prob.layout.paths is g.paths and prob.paths is g.paths
    assert prob.form is g and not prob.is_relaxation


def test_relaxation_is_over_the_destinations_P_K_reaches():
    # K = 1 reaches nodes 1 and 2 directly: the same link QP as the link form here, but the
    # scope says "within 1 edges" and the path set is P_1
    sc = _scenario(max_path_edges=1)
    prob = build_problem(sc, unit_model(), gamma=0.5)
    assert prob.is_relaxation and prob.n_paths == 2
    np.testing.assert_array_equal(prob.reachable, [False, True, True, False])
    assert prob.scope.how == "within 1 edges"
    # a destination beyond K: the relaxation's link QP has no arrival there
    sc = small_scenario([(0, 1), (1, 2)], n_nodes=3, demand=[0, 1, 1], formulation="path", max_path_edges=1,
                        m=1, truck_usd_h=0.2, budget_usd_h=100)
    prob = build_problem(sc, unit_model(), gamma=0.5)
    np.testing.assert_array_equal(prob.layout.destinations, [1])
    link = build_problem(sc, unit_model(), gamma=0.5, formulation="link")
    np.testing.assert_array_equal(link.layout.destinations, [1, 2])


def test_unknown_layout_is_refused_naming_the_parameter():
    with pytest.raises(InputError, match="unknown layout") as info:
        build_problem(_scenario(), unit_model(), gamma=0.5, layout=dict)  # type: ignore[arg-type]
    assert info.value.parameter == "layout"


# ---------------------------------------------------------------------------- with_gamma
@pytest.mark.parametrize("how", [dict(formulation="link"), dict(), dict(path_hessian="hop-layered"),
                                 dict(path_hessian="lifted"), dict(path_hessian="explicit")])
@pytest.mark.parametrize("drones", [True, False])
def test_with_gamma_keeps_rows_and_changes_only_the_objective(how, drones):
    sc = _scenario(budget_usd_h=3.5 if drones else 100.0)
    model = unit_model((1.0, 0.5, 0.25))
    a = build_problem(sc, model, gamma=0.2, drones=drones, **how)
    b = a.with_gamma(0.9)
    fresh = build_problem(sc, model, gamma=0.9, drones=drones, **how)
    assert b.gamma == 0.9 and a.gamma == 0.2
    assert b.layout is a.layout and b.scope is a.scope and b.weights is a.weights and b.form is a.form
    for name in ("A_eq", "A_ineq"):
        A, B = getattr(a.qp, name), getattr(b.qp, name)
        assert (A is None) == (B is None)
        if A is not None:
            assert (A != B).nnz == 0
    for name in ("b_eq", "b_ineq", "lb", "ub"):
        u, v = getattr(a.qp, name), getattr(b.qp, name)
        assert (u is None) == (v is None)
        if u is not None:
            np.testing.assert_array_equal(u, v)
    # the objective is the fresh problem's, and differs from the old one
    np.testing.assert_allclose(b.qp.P.toarray(), fresh.qp.P.toarray(), rtol=1e-14)
    np.testing.assert_allclose(b.qp.q, fresh.qp.q, rtol=1e-14)
    assert b.qp.constant == pytest.approx(fresh.qp.constant, rel=1e-14)
    assert not np.allclose(a.qp.q, b.qp.q)
    assert b.terms.p_x is not a.terms.p_x


def test_with_gamma_checks_gamma():
    prob = build_problem(_scenario(), unit_model(), gamma=0.5)
    with pytest.raises(InputError, match="gamma is 2") as info:
        prob.with_gamma(2)
    assert info.value.parameter == "gamma" and info.value.values["value"] == 2


@pytest.mark.parametrize("g, want", [(0, 0.0), (1, 1.0), ("0.25", 0.25), (np.float32(0.5), 0.5)])
def test_check_gamma_accepts(g, want):
    assert check_gamma(g) == want and type(check_gamma(g)) is float


@pytest.mark.parametrize("g", [-1e-12, 1.0000001, float("inf"), float("nan"), "x", None, [0.5]])
def test_check_gamma_refuses(g):
    with pytest.raises(InputError, match="expected a number in \\[0, 1\\]") as info:
        check_gamma(g)
    assert info.value.parameter == "gamma" and "--" not in str(info.value)


# ---------------------------------------------------------------------------- infeasible input
def test_budget_below_the_cheapest_carries_parameter_and_values():
    # cheapest: 10 parcels/h by truck at $0.2 = $2/h
    with pytest.raises(InfeasibleError) as info:
        build_problem(_scenario(budget_usd_h=1.5), unit_model(), gamma=0.5)
    err = info.value
    assert err.parameter == "budget_usd_h"
    assert err.values["needed"] == pytest.approx(2.0) and err.values["value"] == pytest.approx(1.5)
    assert "budget_usd_h" in str(err) and "--" not in str(err)
    assert "short by $0.50/h" in str(err)


def test_budget_override_is_checked():
    with pytest.raises(InfeasibleError) as info:
        build_problem(_scenario(budget_usd_h=100.0), unit_model(), gamma=0.5, budget_usd_h=1.0)
    assert info.value.values["value"] == 1.0


def test_budget_below_all_trucks_without_drones():
    # all by truck: 10 trucks/h at $0.2... = $2/h
    with pytest.raises(InfeasibleError, match="every parcel by truck") as info:
        build_problem(_scenario(budget_usd_h=1.9), unit_model(), gamma=0.5, drones=False)
    assert info.value.parameter == "budget_usd_h" and info.value.values["needed"] == pytest.approx(2.0)
    assert "--" not in str(info.value)


def test_unreachable_destination_without_drones_carries_the_nodes():
    sc = small_scenario([(0, 1), (2, 1)], n_nodes=3, demand=[0, 10, 10], m=1, truck_usd_h=0.2,
                        budget_usd_h=100, formulation="path")
    for form in ("link", "path"):
        with pytest.raises(InfeasibleError) as info:
            build_problem(sc, unit_model(), gamma=0.5, drones=False, formulation=form)
        err = info.value
        assert err.parameter == "drones" and err.values["unreachable_nodes"] == [2]
        assert "--" not in str(err)
        assert str(err).endswith("allow drones" if form == "link" else "allow drones or use the link formulation")


def test_budget_exactly_the_cheapest_is_accepted():
    prob = build_problem(_scenario(budget_usd_h=2.0), unit_model(), gamma=0.5)
    assert prob.cheapest_budget_usd_h == pytest.approx(2.0)
