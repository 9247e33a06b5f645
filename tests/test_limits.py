"""The limits' marginal values (bimodal.limits): read off the duals, equal to finite differences."""

from __future__ import annotations

import dataclasses

import pytest

from bimodal.latency import LatencyModel, default_latency_model
from bimodal.planner import plan
from bimodal.problem import build_problem
from bimodal.scenario import load_scenario


def _one_plane_cone(model: LatencyModel) -> LatencyModel:
    """``model``'s all-vehicle plane as a maximum of one plane: the same optimum, as a cone program."""
    classes = {n: dataclasses.replace(c, planes=(c.w,), truck_planes=None, car_planes=None)
               for n, c in model.classes.items()}
    return LatencyModel(classes=classes, provenance={"source": "test"}).with_latency("max-of-planes")


PAPER = default_latency_model().with_latency("paper").with_fit_domain("extrapolate")
CONE = _one_plane_cone(PAPER)
KSP = {"formulation": "path", "k_shortest": 3}  # explicit path variables (the path form is the link relaxation)
CASES = {"link": ({"formulation": "link"}, PAPER), "link-cone": ({"formulation": "link"}, CONE),
         "path": ({"formulation": "path"}, PAPER), "path-cone": ({"formulation": "path"}, CONE),
         "path-variables": (KSP, PAPER), "path-variables-cone": (KSP, CONE)}


@pytest.mark.parametrize("kw, model", CASES.values(), ids=CASES.keys())
def test_a_binding_budget_is_worth_its_finite_difference(kw, model, networks_dir):
    """The budget's value (minutes of J per $/h) in the QP and in the cone program, whose car
    rows follow the layout's own rows."""
    sc = load_scenario("example", data_dir=networks_dir)
    b = 1.02 * build_problem(sc, model, gamma=0.5, **kw).cheapest_budget_usd_h

    def j_min(c: float) -> float:
        return plan(sc, model, gamma=0.5, budget_usd_h=c, **kw).metrics.objective_h * 60.0

    p = plan(sc, model, gamma=0.5, budget_usd_h=b, **kw)
    (lv,) = [v for v in p.limits if v.kind == "budget"]
    assert lv.binding and lv.used == pytest.approx(b, rel=1e-6)
    h = 1e-3 * b
    fd = (j_min(b - h) - j_min(b + h)) / (2 * h)
    assert fd > 0
    assert lv.value_min_per_unit == pytest.approx(fd, rel=5e-3)
