"""A SUMO network from a scenario's road network (SPEC section 10).

Built with ``netconvert`` from plain XML (nodes and edges), once per content, cached
under a hash of that content:

* every node ``n<id>`` at its coordinates in metres: lon/lat projected with a local
  equirectangular projection around the network's mean latitude (x = R cos(lat0) dlon,
  y = R dlat, R = 6371.0088 km); planar coordinates times the scenario's unit;
* every edge ``e<k>`` (k = the edge's index in the network) with the model's length len_e
  (netconvert's ``length`` attribute, so the geometry does not change it), the lanes and
  speed limit of its class as on the calibration road (SPEC section 6: two-lane = 2 lanes
  at 48.28 km/h, three-lane = 3 lanes at 80.47 km/h; :data:`bimodal.calibration.road.ROADS`),
  and a priority (three-lane 2, two-lane 1: priority junctions favour arterials);
* the junction mode, stated in the export: ``links`` = every node SUMO ``unregulated``
  (no conflicts at junctions: the link latency model's world; SUMO detects the collisions
  this causes past the junction and teleports them, which the health of a run counts),
  ``priority`` = every node a SUMO ``priority`` junction (right of way from the edge
  priorities, no signals), or ``signals`` = every node a SUMO ``traffic_light`` with
  netconvert's default static programme (90 s cycle split over the phases it builds);
  netconvert makes nodes with roads only in or only out ``dead_end``s in every mode;
* ``--no-turnarounds``: vehicles never U-turn at a node.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration.road import INSTALL_HINT, KMH, ROADS, RoadClass, netconvert_binary
from ..errors import InputError, SumoError
from ..network import EARTH_RADIUS_KM
from ..scenario import Scenario

__all__ = ["JUNCTION_MODES", "SumoNet", "project_xy_m", "export_network", "sumo_env"]

#: junction mode -> SUMO node type
JUNCTION_MODES: dict[str, str] = {"links": "unregulated", "priority": "priority", "signals": "traffic_light"}

#: edge priority per class (priority junctions give way to the higher one)
CLASS_PRIORITY = {"two-lane": 1, "three-lane": 2}

#: bump when the export changes, so cached nets and seed records become foreign
EXPORT_VERSION = 1


def sumo_env() -> dict[str, str]:
    """The environment for SUMO's tools: ``SUMO_HOME`` set to the eclipse-sumo package's."""
    from ..calibration.road import _sumo_module

    env = dict(os.environ)
    env["SUMO_HOME"] = str(_sumo_module().SUMO_HOME)
    return env


def project_xy_m(scenario: Scenario) -> np.ndarray:
    """Node coordinates in metres, (n_nodes, 2).

    lon/lat: local equirectangular projection around the mean latitude and longitude;
    planar: the coordinates times ``scenario.coord_unit_km`` km. A network without
    coordinates gets a circle of radius 1 km (the lengths are forced anyway).
    """
    net = scenario.network
    if net.xy is None:
        a = 2 * np.pi * np.arange(net.n_nodes) / max(net.n_nodes, 1)
        return np.column_stack([1000 * np.cos(a), 1000 * np.sin(a)])
    xy = np.asarray(net.xy, dtype=float)
    if scenario.coord_system == "lonlat":
        lon0, lat0 = float(xy[:, 0].mean()), float(xy[:, 1].mean())
        r_m = EARTH_RADIUS_KM * 1000.0
        x = r_m * np.cos(np.radians(lat0)) * np.radians(xy[:, 0] - lon0)
        y = r_m * np.radians(xy[:, 1] - lat0)
        return np.column_stack([x, y])
    return xy * scenario.coord_unit_km * 1000.0


@dataclass(frozen=True)
class SumoNet:
    """An exported SUMO network.

    Attributes
    ----------
    path
        The ``.net.xml``.
    edge_ids
        SUMO edge id of every network edge (``e<k>``), in the network's edge order.
    junctions
        The junction mode (``links`` or ``priority``) and ``node_type`` its SUMO node type.
    content_hash
        SHA-256 of the plain XML and the netconvert options (what the net depends on).
    """

    path: Path
    edge_ids: tuple[str, ...]
    junctions: str
    node_type: str
    content_hash: str
    lanes: tuple[int, ...]
    speed_m_s: tuple[float, ...]
    length_m: tuple[float, ...]

    def describe(self) -> dict[str, Any]:
        return {
            "junctions": self.junctions,
            "sumo_node_type": self.node_type,
            "net_sha256": self.content_hash,
            "projection": "lon/lat: local equirectangular around the mean lat/lon; planar: x unit",
            "lengths": "the model's len_e (netconvert length attribute)",
            "lanes_speed": {c: {"lanes": r.lanes, "speed_kmh": r.speed_limit_kmh} for c, r in ROADS.items()},
            "edge_priority": dict(CLASS_PRIORITY),
            "netconvert": NETCONVERT_OPTIONS,
        }


NETCONVERT_OPTIONS = ["--no-turnarounds", "true", "--offset.disable-normalization", "true"]


def _road_class(name: str) -> RoadClass:
    if name not in ROADS:
        raise InputError(f"road class {name!r} has no SUMO road (lanes, speed) in SPEC section 6; expected one of "
                         f"{sorted(ROADS)}", parameter="scenario")
    return ROADS[name]


def plain_xml(scenario: Scenario, junctions: str) -> tuple[str, str, tuple[int, ...], tuple[float, ...]]:
    """The plain-XML node and edge files of the scenario's network, and each edge's lanes and speed."""
    if junctions not in JUNCTION_MODES:
        raise InputError(f"junctions: expected one of {', '.join(JUNCTION_MODES)}, got {junctions!r}",
                         parameter="junctions", value=junctions)
    net = scenario.network
    ntype = JUNCTION_MODES[junctions]
    xy = project_xy_m(scenario)
    nodes = ["<nodes>"] + [f'    <node id="n{int(i)}" x="{x:.3f}" y="{y:.3f}" type="{ntype}"/>'
                           for i, (x, y) in zip(net.node_ids.tolist(), xy.tolist())] + ["</nodes>"]
    ids = net.node_ids
    lanes, speeds, edges = [], [], ["<edges>"]
    for k in range(net.n_edges):
        cname = net.class_names[int(net.edge_class[k])]
        road = _road_class(cname)
        v = road.speed_limit_kmh * KMH
        lanes.append(road.lanes)
        speeds.append(v)
        edges.append(f'    <edge id="e{k}" from="n{int(ids[net.tail[k]])}" to="n{int(ids[net.head[k]])}" '
                     f'numLanes="{road.lanes}" speed="{v:.4f}" length="{1000.0 * float(net.length_km[k]):.3f}" '
                     f'priority="{CLASS_PRIORITY.get(cname, 1)}"/>')
    edges.append("</edges>")
    return "\n".join(nodes) + "\n", "\n".join(edges) + "\n", tuple(lanes), tuple(speeds)


def export_network(scenario: Scenario, junctions: str, net_dir: str | Path) -> SumoNet:
    """Build (once) the scenario's SUMO net in ``net_dir`` and return it.

    Raises
    ------
    InputError
        An unknown junction mode or a road class without a SUMO road.
    SumoError
        netconvert is missing or fails.
    """
    nod, edg, lanes, speeds = plain_xml(scenario, junctions)
    from ..calibration.road import sumo_version

    h = hashlib.sha256(json_bytes([nod, edg, NETCONVERT_OPTIONS, sumo_version(), EXPORT_VERSION])).hexdigest()
    base = Path(net_dir)
    base.mkdir(parents=True, exist_ok=True)
    net_path = base / f"{scenario.name}-{junctions}-{h[:16]}.net.xml"
    n = scenario.network
    out = SumoNet(net_path, tuple(f"e{k}" for k in range(n.n_edges)), junctions, JUNCTION_MODES[junctions], h,
                  lanes, speeds, tuple((1000.0 * n.length_km).tolist()))
    if net_path.is_file():
        return out
    t = base / f".build-{os.getpid()}-{secrets.token_hex(4)}"
    t.mkdir()
    try:
        (t / "n.nod.xml").write_text(nod, encoding="utf-8")
        (t / "e.edg.xml").write_text(edg, encoding="utf-8")
        cmd = [netconvert_binary(), "--node-files", str(t / "n.nod.xml"), "--edge-files", str(t / "e.edg.xml"),
               *NETCONVERT_OPTIONS, "--output-file", str(t / "out.net.xml")]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=sumo_env())
        except OSError as err:
            raise SumoError(f"cannot run netconvert ({err}); install SUMO with: {INSTALL_HINT}") from err
        if proc.returncode != 0:
            raise SumoError(f"netconvert failed for scenario {scenario.name!r}: {proc.stderr.strip()[-500:]}")
        os.replace(t / "out.net.xml", net_path)
    finally:
        shutil.rmtree(t, ignore_errors=True)
    return out


def json_bytes(obj: Any) -> bytes:
    import json

    return json.dumps(obj, sort_keys=True).encode()
