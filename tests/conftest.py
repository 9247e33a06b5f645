"""Shared fixtures: the shared network folder, latency models made in the test, small networks."""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import numpy as np
import pytest

from bimodal.latency import LatencyModel
from bimodal.network import RoadNetwork
from bimodal.scenario import Scenario

REPO = Path(__file__).resolve().parents[1]
SHARED_NETWORKS = Path(os.environ.get("BIMODAL_DATA", REPO.parent / "shared" / "networks"))
DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="session")
def networks_dir() -> Path:
    if not (SHARED_NETWORKS / "SiouxFalls").is_dir():
        pytest.fail(f"shared networks not found at {SHARED_NETWORKS}; set BIMODAL_DATA")
    return SHARED_NETWORKS


def test_model(w_two=(0.011, 4.4e-5, 9.4e-7), w_three=(0.025, 1.0e-5, 8.0e-7)) -> LatencyModel:
    """A latency model with weights typed in the test (hours, hours per veh/h), *not* calibrated.

    The defaults are of the size SPEC section 6 measured for the two-lane road (w0 = 39.5 s,
    w1 = 0.159 s per truck/h, w2 = 0.0034 s per veh/h on 0.5 km).
    """
    return LatencyModel.from_weights(
        {"two-lane": w_two, "three-lane": w_three},
        {"two-lane": 0.5, "three-lane": 2.0},
        provenance={"source": "test"},
    )


test_model.__test__ = False  # a helper, not a test


@pytest.fixture
def model() -> LatencyModel:
    return test_model()


def unit_model(w=(1.0, 1.0, 1.0)) -> LatencyModel:
    """One class 'road' on a 1 km reference road: an edge of length 1 km has weights w."""
    return LatencyModel.from_weights({"road": w}, {"road": 1.0}, provenance={"source": "test"})


def with_domain(model: LatencyModel, **domain) -> LatencyModel:
    """``model`` with every class's fit domain ``FitDomain(**domain)``."""
    import dataclasses

    from bimodal.latency import FitDomain

    classes = {n: dataclasses.replace(c, domain=FitDomain(**domain)) for n, c in model.classes.items()}
    return dataclasses.replace(model, classes=classes)


def small_scenario(
    edges: list[tuple[int, int]],
    *,
    n_nodes: int,
    demand: list[float],
    f0: list[float] | None = None,
    length_km: list[float] | None = None,
    drone_km: list[float] | None = None,
    through: list[bool] | None = None,
    hub: int = 0,
    m: float = 1.0,
    truck_usd_h: float = 30.0,
    drone_usd_h: float = 0.5,
    budget_usd_h: float = 1e9,
    drone_speed_km_h: float = 1.0,
    beta: float | None = None,
    formulation: str = "link",
    max_path_edges: int = 8,
) -> Scenario:
    """A scenario over a network built in code, one road class 'road'."""
    tail = np.array([e[0] for e in edges])
    head = np.array([e[1] for e in edges])
    ne = len(edges)
    f0a = np.ones(ne) if f0 is None else np.asarray(f0, float)
    net = RoadNetwork(
        name="small",
        node_ids=np.arange(n_nodes),
        tail=tail,
        head=head,
        length_km=np.ones(ne) if length_km is None else np.asarray(length_km, float),
        edge_class=np.zeros(ne, dtype=np.int64),
        class_names=("road",),
        nominal_flow_veh_h=f0a,
        through=np.ones(n_nodes, bool) if through is None else np.asarray(through),
        xy=np.c_[np.arange(n_nodes), np.zeros(n_nodes)].astype(float),
    )
    return Scenario(
        name="small",
        title="",
        network=net,
        hub=hub,
        demand_parcels_h=np.asarray(demand, float),
        drone_distance_km=np.zeros(n_nodes) if drone_km is None else np.asarray(drone_km, float),
        parcels_per_truck=m,
        truck_cost_usd_h=truck_usd_h,
        drone_cost_usd_h=drone_usd_h,
        budget_usd_h=budget_usd_h,
        drone_speed_km_h=drone_speed_km_h,
        beta_veh_h=float(f0a.sum()) if beta is None else beta,
        formulation=formulation,
        max_path_edges=max_path_edges,
    )


def pytest_configure(config):
    # Catalogue networks resolve to the shared copy, never to a download.
    os.environ.setdefault("BIMODAL_DATA", str(SHARED_NETWORKS))


def random_scenario(seed: int, n: int = 6, p_edge: float = 0.45, formulation: str = "link"):
    """A seeded random scenario on n nodes (hub 0; the last node a zone for odd seeds)."""
    rng = np.random.default_rng(seed)
    edges = [(i, j) for i in range(n) for j in range(n) if i != j and rng.random() < p_edge]
    edges += [(0, 1)] if (0, 1) not in edges else []
    ne = len(edges)
    return small_scenario(
        edges, n_nodes=n, demand=[0] + list(rng.uniform(5, 20, n - 1)),
        f0=list(rng.uniform(0.5, 5, ne)), length_km=list(rng.uniform(0.5, 2, ne)),
        drone_km=[0] + list(rng.uniform(1, 4, n - 1)), m=2.0, truck_usd_h=0.4, drone_usd_h=0.5,
        budget_usd_h=0.5 * 0.8 * 60, formulation=formulation, max_path_edges=n - 1,
        through=[True] * (n - 1) + [bool(seed % 2)],
    )


def check_plan(p):
    """Verified, metrics recomputed, and the decomposition reproduces x and y exactly."""
    from bimodal.metrics import compute_metrics

    sc = p.scenario
    net = sc.network
    assert p.verification.ok, p.verification.worst()
    m = compute_metrics(sc, p.latency_model.edge_latency(net.class_names, net.edge_class, net.length_km), p.x_veh_h,
                        p.y_trucks_h, gamma=p.gamma)
    assert m.objective_h == pytest.approx(p.metrics.objective_h, rel=1e-12)
    assert p.qp_objective_h == pytest.approx(p.metrics.objective_h, rel=1e-6)
    pf = p.path_flows
    scale = max(1.0, float(p.x_veh_h.max()))
    np.testing.assert_allclose(pf.edge_flow_veh_h(), p.x_veh_h, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(pf.end_flow(), p.y_trucks_h, rtol=0, atol=1e-5 * scale)
    ps = pf.paths
    first = ps.edges[ps.indptr[:-1]]
    assert np.all(net.tail[first] == sc.hub)
    assert not np.any(net.head[ps.edges] == sc.hub)
    # no path passes through a zone: every edge but the first leaves a through node
    inner = np.ones(ps.edges.size, dtype=bool)
    inner[ps.indptr[:-1]] = False
    assert np.all(net.through[net.tail[ps.edges[inner]]])


# ------------------------------------------------------------------------------ TOML writing
def _toml_key(k) -> str:
    k = str(k)
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(v)


def to_toml(data: dict, prefix: str = "") -> str:
    """A TOML document of ``data`` (tables as [sections], everything else inline), for tests
    that write scenario files (test_scenario, test_input_fuzz)."""
    lines = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines += ["", f"[{prefix}{_toml_key(k)}]", to_toml(v, f"{prefix}{_toml_key(k)}.").rstrip("\n")]
    return "\n".join(lines) + "\n"
