"""Small scenarios and set-ups for the validation tests (a helper module, not tests)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from bimodal.scenario import load_scenario
from bimodal.validation.demand import Background
from bimodal.validation.network import export_network
from bimodal.validation.run import RunSettings, SeedSetup


def write_scenario(folder: Path, name: str, nodes: list[tuple[int, float, float]],
                   edges: list[tuple[int, int, str, float, float]], demand: dict[int, float], hub: int = 0):
    """An inline scenario: nodes (id, x_km, y_km), edges (from, to, class, length_km, f0)."""
    node_s = ",\n".join(f"  {{ id = {i}, x_km = {x}, y_km = {y} }}" for i, x, y in nodes)
    edge_s = ",\n".join(f'  {{ from = {a}, to = {b}, class = "{c}", length_km = {L}, nominal_flow_veh_h = {f} }}'
                        for a, b, c, L, f in edges)
    dem = ", ".join(f"{k} = {v}" for k, v in demand.items())
    text = f'''name = "{name}"
[network]
kind = "inline"
classes = ["two-lane", "three-lane"]
nodes = [
{node_s}
]
edges = [
{edge_s}
]
[hub]
node = {hub}
[demand]
rule = "per-node"
parcels_h = {{ {dem} }}
[costs]
truck_usd_h = 30.0
drone_usd_h = 0.5
parcels_per_truck = 125
budget_usd_h = 1000000.0
[drone]
speed_km_h = 25.0
'''
    p = folder / f"{name}.toml"
    p.write_text(text)
    return load_scenario(p)


def line_scenario(folder: Path, f0: float = 30.0, cls: str = "two-lane", length_km: float = 0.5):
    """0 -> 1 -> 2, two edges of one class."""
    return write_scenario(folder, "line", [(0, 0, 0), (1, length_km, 0), (2, 2 * length_km, 0)],
                          [(0, 1, cls, length_km, f0), (1, 2, cls, length_km, f0)], {2: 1000})


def line_setup(folder: Path, *, car_veh_h: float, truck_veh_h: float, settings: RunSettings,
               cls: str = "two-lane", junctions: str = "links", length_km: float = 0.5) -> SeedSetup:
    """A hand-made set-up on :func:`line_scenario`: cars and trucks along both edges."""
    sc = line_scenario(folder, car_veh_h, cls, length_km)
    net = export_network(sc, junctions, folder / "nets")
    bg = Background(((0, 1),), np.array([car_veh_h]), np.array([car_veh_h] * 2), np.array([car_veh_h] * 2), 1)
    return SeedSetup("line", str(net.path), net.content_hash, net.edge_ids, net.length_m, bg.routes,
                     (float(car_veh_h),), ((0, 1),) if truck_veh_h > 0 else (),
                     (float(truck_veh_h),) if truck_veh_h > 0 else (), settings)


def stable(doc: dict) -> dict:
    """A validation document without SUMO's wall and CPU times (what differs run to run)."""
    d = json.loads(json.dumps(doc))
    for p in d["plans"]:
        for s in p["seeds"]:
            s.pop("sumo_wall_s")
            s.pop("sumo_cpu_s")
    return d
