"""Scenarios: a TOML file that names a network and every parameter of SPEC section 1.

A scenario file states the network (a catalogue dataset, TNTP files, or inline nodes and
edges) and the rules that derive the model from it: edge length, road class, nominal flow,
hub, demand, prices, budget, drone speed, gammas and formulation. :func:`load_scenario`
validates it once into a frozen :class:`Scenario` that downstream code trusts.

Built-in scenarios live in ``bimodal/scenarios/*.toml`` (``example``, ``sioux-falls``, ...).
"""

from __future__ import annotations

import contextvars
import dataclasses
import difflib
import numbers
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ._arrays import unique
from .errors import BimodalError, InputError
from .latency import LatencyKind, one_line
from .network import FOOT_KM, MAX_LENGTH_KM, MAX_RATE_H, RoadNetwork, freeze, great_circle_km, planar_distance_km
from .operations import Hubs, Operations, drone_edges, pair_distance_km

__all__ = ["Scenario", "load_scenario", "builtin_scenarios", "scenario_from_dict"]

#: Slower than 10 m/h is no drone (and its latencies would swamp the QP).
MIN_DRONE_SPEED_KM_H = 0.01
LENGTH_UNITS_KM = {"km": 1.0, "m": 1e-3, "mi": 1.609344, "ft": FOOT_KM}
FORMULATIONS = ("link", "path")


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated delivery scenario (SPEC section 1).

    Attributes
    ----------
    name, title
        Identifier and one-line description.
    network
        The road network (lengths, classes and nominal flows already derived).
    hub
        Node index of the delivery hub v0.
    demand_parcels_h
        Parcel demand per node, parcels/h, 0 at the hub, shape (n_nodes,).
    drone_distance_km
        Hub-to-node flight distance, km, shape (n_nodes,).
    parcels_per_truck
        m, parcels carried by one truck.
    truck_cost_usd_h, drone_cost_usd_h
        Hourly cost of one truck / one drone (one drone = one parcel), $/h.
    budget_usd_h
        Operating budget C0, $/h.
    drone_speed_km_h
        s_D, km/h.
    beta_veh_h
        Total nominal flow used to normalise societal latency, veh/h.
    gammas
        The weights run by default (``bimodal solve`` without ``--gamma``).
    formulation
        ``"path"`` (the paper's) or ``"link"`` (exact).
    max_path_edges
        K, the longest path (in edges) of the path formulation.
    k_shortest
        If set, the path formulation uses the k shortest paths per destination instead.
    source
        Where the scenario came from (file path or ``builtin:NAME``).
    settings
        The parsed TOML document, for provenance in reports.
    operations
        Several hubs, drone limits, payload shares, no-fly zones (SPEC section 8), or None
        for the paper's set-up (one hub at ``hub``, no limits); :attr:`ops` gives either.
        With operations, ``hub`` is the first hub.
    coord_system, coord_unit_km
        How ``network.xy`` is read: ``"lonlat"`` degrees, or ``"planar"`` in units of
        ``coord_unit_km`` km (for drone distances to hubs placed later, e.g. by siting);
        ``"none"`` for a network without node coordinates (``network.xy`` is None).
    coord_epsg
        The EPSG code of the coordinates if the scenario states one (``[network.coordinates]
        epsg``), for writing them out in lon/lat (GeoJSON), else None.
    assumptions
        What the scenario assumed rather than read (nominal flows as a share of capacity,
        flows from a trip table's user equilibrium and its gap, drones off for want of
        coordinates), one sentence each, for the plan's summary and JSON.
    drones_unavailable
        Why drones cannot fly in this scenario ("" if they can): a network without node
        coordinates and no ``[drone] distances`` file. Its operations then let no parcel fly.
    latency
        The latency the planner charges (``[solve] latency``, SPEC section 9), or None for
        the latency model's; a model's explicit selection (``--latency``) wins.
    """

    name: str
    title: str
    network: RoadNetwork
    hub: int
    demand_parcels_h: np.ndarray
    drone_distance_km: np.ndarray
    parcels_per_truck: float
    truck_cost_usd_h: float
    drone_cost_usd_h: float
    budget_usd_h: float
    drone_speed_km_h: float
    beta_veh_h: float
    gammas: tuple[float, ...] = (0.0, 0.5, 1.0)
    formulation: str = "path"
    max_path_edges: int = 8
    k_shortest: int | None = None
    source: str = ""
    settings: Mapping[str, Any] = field(default_factory=dict, repr=False)
    operations: Operations | None = field(default=None, repr=False)
    coord_system: str = "planar"
    coord_unit_km: float = 1.0
    coord_epsg: int | None = None
    assumptions: tuple[str, ...] = ()
    drones_unavailable: str = ""
    latency: LatencyKind | None = None

    def __post_init__(self) -> None:
        where = f"scenario {self.name!r}"
        if not isinstance(self.network, RoadNetwork):
            raise InputError(f"{where}: network is {type(self.network).__name__}, expected a RoadNetwork")
        for nm in ("name", "title", "source", "drones_unavailable"):
            if not isinstance(getattr(self, nm), str):
                raise InputError(f"{where}: {nm} is {getattr(self, nm)!r}, expected a string")
        if self.latency is not None and not isinstance(self.latency, LatencyKind):
            raise InputError(f"{where}: latency is {self.latency!r}, expected a LatencyKind or None",
                             parameter="latency", value=self.latency)
        for nm, optional in (("hub", False), ("max_path_edges", False), ("k_shortest", True),
                             ("coord_epsg", True)):
            v = getattr(self, nm)
            if v is None and optional:
                continue
            if not _is_integer(v) or nm in ("max_path_edges", "k_shortest") and v < 1:
                expected = "an integer >= 1" if nm in ("max_path_edges", "k_shortest") else "an integer"
                raise InputError(f"{where}: {nm} is {v!r}, expected {expected}")
            object.__setattr__(self, nm, int(v))
        n = self.network.n_nodes
        # copies: the caller's arrays stay writable and cannot change the validated scenario
        d = np.array(self.demand_parcels_h, dtype=float, order="C", copy=True)
        dist = np.array(self.drone_distance_km, dtype=float, order="C", copy=True)
        for nm, a in (("demand_parcels_h", d), ("drone_distance_km", dist)):
            if a.shape != (n,):
                raise InputError(f"{where}: {nm} has shape {a.shape}, expected ({n},)")
            a.setflags(write=False)
        object.__setattr__(self, "demand_parcels_h", d)
        object.__setattr__(self, "drone_distance_km", dist)
        if not 0 <= self.hub < n:
            raise InputError(f"{where}: hub index {self.hub} outside the network's {n} nodes")
        if not np.all(np.isfinite(d)) or np.any(d < 0):
            v = int(np.flatnonzero(~(np.isfinite(d) & (d >= 0)))[0])
            raise InputError(
                f"{where}: demand of node {int(self.network.node_ids[v])} is {float(d[v])!r} parcels/h, expected >= 0"
            )
        if d[self.hub] != 0:
            raise InputError(
                f"{where}: the hub (node {int(self.network.node_ids[self.hub])}) has demand {d[self.hub]:g}, expected 0"
            )
        if d.sum() <= 0:
            raise InputError(f"{where}: total demand is 0 parcels/h; at least one destination needs demand")
        if np.any(d > MAX_RATE_H):
            v = int(np.argmax(d))
            raise InputError(f"{where}: demand of node {int(self.network.node_ids[v])} is {float(d[v]):g} parcels/h, "
                             f"expected at most {MAX_RATE_H:g}")
        if not np.all(np.isfinite(dist)) or np.any(dist < 0):
            raise InputError(f"{where}: drone distances must be finite and >= 0 km")
        if np.any(dist > MAX_LENGTH_KM):
            v = int(np.argmax(dist))
            raise InputError(f"{where}: the drone distance to node {int(self.network.node_ids[v])} is "
                             f"{float(dist[v]):g} km, expected at most {MAX_LENGTH_KM:g} km (a coordinate unit "
                             "mistaken?)")
        positive = {
            "parcels_per_truck": self.parcels_per_truck,
            "drone_speed_km_h": self.drone_speed_km_h,
            "beta_veh_h": self.beta_veh_h,
        }
        for nm, v in positive.items():
            if not (_is_number(v) and np.isfinite(v) and v > 0):
                raise InputError(f"{where}: {nm} is {_show(v)}, expected a number > 0")
        if self.drone_speed_km_h < MIN_DRONE_SPEED_KM_H:
            raise InputError(f"{where}: drone_speed_km_h is {_show(self.drone_speed_km_h)}, expected at least "
                             f"{MIN_DRONE_SPEED_KM_H:g} km/h")
        trucks = float(d.sum()) / self.parcels_per_truck
        if not trucks <= MAX_RATE_H:  # (a tiny parcels_per_truck, say; the QP would overflow)
            raise InputError(f"{where}: {float(d.sum()):g} parcels/h at parcels_per_truck = "
                             f"{_show(self.parcels_per_truck)} are {trucks:g} trucks/h, expected at most "
                             f"{MAX_RATE_H:g}")
        for nm in ("truck_cost_usd_h", "drone_cost_usd_h", "budget_usd_h"):
            v = getattr(self, nm)
            if not (_is_number(v) and np.isfinite(v) and v >= 0):
                raise InputError(f"{where}: {nm} is {_show(v)}, expected a number >= 0")
        if isinstance(self.gammas, (str, bytes, Mapping)) or not hasattr(self.gammas, "__iter__"):
            raise InputError(f"{where}: gammas is {self.gammas!r}, expected a sequence of weights in [0, 1]")
        object.__setattr__(self, "gammas", tuple(self.gammas))
        if not self.gammas:
            raise InputError(f"{where}: no gammas; expected at least one weight in [0, 1]")
        for g in self.gammas:
            if not (_is_number(g) and 0.0 <= float(g) <= 1.0):
                raise InputError(f"{where}: gamma {_show(g)} outside [0, 1]")
        object.__setattr__(self, "gammas", tuple(float(g) for g in self.gammas))
        if not isinstance(self.formulation, str) or self.formulation not in FORMULATIONS:
            raise InputError(f"{where}: formulation {self.formulation!r}, expected one of {FORMULATIONS}")
        if not isinstance(self.settings, Mapping):
            raise InputError(f"{where}: settings is {type(self.settings).__name__}, expected a mapping")
        object.__setattr__(self, "settings", freeze(self.settings))  # deeply read-only (FrozenDict, tuples)
        if not (isinstance(self.assumptions, (list, tuple)) and all(isinstance(a, str) for a in self.assumptions)):
            raise InputError(f"{where}: assumptions is {self.assumptions!r}, expected a sequence of strings")
        object.__setattr__(self, "assumptions", tuple(self.assumptions))
        if self.coord_system not in ("planar", "lonlat", "none"):
            raise InputError(f"{where}: coord_system is {self.coord_system!r}, expected planar, lonlat or none")
        if not (_is_number(self.coord_unit_km) and np.isfinite(self.coord_unit_km) and self.coord_unit_km > 0):
            raise InputError(f"{where}: coord_unit_km is {_show(self.coord_unit_km)}, expected a number > 0")
        ops = self.operations
        if ops is not None and not isinstance(ops, Operations):
            raise InputError(f"{where}: operations is {type(ops).__name__}, expected Operations or None")
        if ops is not None:
            if int(ops.hubs.node[0]) != self.hub:
                raise InputError(f"{where}: hub is node index {self.hub}, but the first of the operations' hubs "
                                 f"is {int(ops.hubs.node[0])}")
            if ops.payload_share.shape != (n,):
                raise InputError(f"{where}: payload_share has shape {ops.payload_share.shape}, expected ({n},)")
            busy = ops.hubs.node[d[ops.hubs.node] != 0]
            if busy.size:
                raise InputError(f"{where}: hub node {int(self.network.node_ids[busy[0]])} has demand "
                                 f"{d[busy[0]]:g}, expected 0 (hubs have no demand)")

    # ------------------------------------------------------------------ derived
    @property
    def total_demand_parcels_h(self) -> float:
        return float(self.demand_parcels_h.sum())

    @property
    def drone_latency_h(self) -> np.ndarray:
        """lA_v = dist_km(v0, v) / s_D, hours."""
        return self.drone_distance_km / self.drone_speed_km_h

    @property
    def destinations(self) -> np.ndarray:
        """Indices of the nodes with positive demand."""
        return np.flatnonzero(self.demand_parcels_h > 0)

    @cached_property  # derived from frozen fields; built once (plots and tables ask often)
    def ops(self) -> Operations:
        """The operations: :attr:`operations`, or the paper's one hub with no limits."""
        if self.operations is not None:
            return self.operations
        hubs = Hubs.single(self.hub, drone_speed_km_h=self.drone_speed_km_h, truck_cost_usd_h=self.truck_cost_usd_h,
                           drone_cost_usd_h=self.drone_cost_usd_h)
        dist = np.broadcast_to(self.drone_distance_km, (1, self.network.n_nodes))
        edges, far, zone = drone_edges(None, "planar", 1.0, hubs, self.destinations, distance_km=dist)
        return Operations(hubs=hubs, payload_share=np.ones(self.network.n_nodes), drone_edges=edges,
                          out_of_range=far, behind_zone=zone)

    def with_hubs(self, nodes) -> "Scenario":
        """This scenario with its hubs at ``nodes`` (node indices), for hub siting.

        Every new hub takes the limits and prices of the scenario's first hub (none and the
        scenario's prices in the paper's set-up); payload shares and zones stay; the demand
        of a node that becomes a hub is dropped (hubs have no demand).

        Raises
        ------
        InputError
            No coordinates to fly from, or nodes that are not distinct node indices.
        """
        nodes = np.asarray(nodes, dtype=np.int64)
        n = self.network.n_nodes
        if nodes.ndim != 1 or nodes.size == 0 or np.unique(nodes).size != nodes.size or nodes.min() < 0 \
                or nodes.max() >= n:
            raise InputError(f"hubs: expected distinct node indices in [0, {n}), got {nodes.tolist()}",
                             parameter="hubs")
        if self.network.xy is None:
            raise InputError(f"scenario {self.name!r}: placing hubs needs node coordinates", parameter="hubs")
        base = self.ops
        H = base.hubs
        k = nodes.size
        rep = lambda a: np.full(k, float(a[0]))  # noqa: E731
        hubs = Hubs(node=nodes, truck_fleet_trucks_h=rep(H.truck_fleet_trucks_h),
                    drone_fleet_parcels_h=rep(H.drone_fleet_parcels_h), drone_range_km=rep(H.drone_range_km),
                    drone_speed_km_h=rep(H.drone_speed_km_h), truck_cost_usd_h=rep(H.truck_cost_usd_h),
                    drone_cost_usd_h=rep(H.drone_cost_usd_h))
        d = np.array(self.demand_parcels_h, dtype=float)
        d[nodes] = 0.0
        edges, far, zone = drone_edges(self.network.xy, self.coord_system, self.coord_unit_km, hubs,
                                       np.flatnonzero(d > 0), base.zones)
        ops = Operations(hubs=hubs, payload_share=base.payload_share, drone_edges=edges, zones=base.zones,
                         out_of_range=far, behind_zone=zone)
        dist = pair_distance_km(np.broadcast_to(self.network.xy[nodes[0]], self.network.xy.shape), self.network.xy,
                                self.coord_system, self.coord_unit_km)
        return dataclasses.replace(self, hub=int(nodes[0]), demand_parcels_h=d, drone_distance_km=dist,
                                   operations=ops)

    @property
    def is_paper_case(self) -> bool:
        """One hub and no limits: SPEC sections 3-5 exactly."""
        return self.operations is None or self.operations.is_paper_case

    def replace(self, **changes: Any) -> "Scenario":
        """A copy with some fields changed, validated again."""
        return dataclasses.replace(self, **changes)


def _is_number(v: Any) -> bool:
    """A real number (int, float or numpy scalar), not a bool or a string."""
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def _is_integer(v: Any) -> bool:
    """An integer (int or numpy integer, or a float with an integral value), not a bool."""
    if isinstance(v, (bool, np.bool_)):
        return False
    return isinstance(v, numbers.Integral) or isinstance(v, numbers.Real) and float(v).is_integer()


def _show(v: Any) -> str:
    """A value for a message: numbers plainly (``0.5``, not ``np.float64(0.5)``)."""
    return repr(float(v)) if _is_number(v) else repr(v)


# ---------------------------------------------------------------------- loading
def builtin_scenarios() -> dict[str, str]:
    """Built-in scenario name -> title."""
    out = {}
    for ref in sorted(resources.files("bimodal").joinpath("scenarios").iterdir(), key=lambda r: r.name):
        if ref.name.endswith(".toml"):
            data = tomllib.loads(ref.read_text(encoding="utf-8"))
            out[ref.name[:-5]] = str(data.get("title", ""))
    return out


def load_scenario(name_or_path: str | Path, *, data_dir: str | Path | None = None) -> Scenario:
    """Load a built-in scenario by name, or a scenario TOML file by path.

    Parameters
    ----------
    name_or_path
        A built-in name (``example``, ``sioux-falls``, ...) or a path to a ``.toml`` file.
    data_dir
        Folder laid out like the TransportationNetworks repository, overriding
        ``BIMODAL_DATA`` for catalogue networks.
    """
    try:
        return _load_scenario(name_or_path, data_dir=data_dir)
    except BimodalError as err:
        one_line(err)  # a file name may hold a line break
        raise


def _load_scenario(name_or_path: str | Path, *, data_dir: str | Path | None) -> Scenario:
    s = str(name_or_path)
    ref = resources.files("bimodal").joinpath("scenarios", f"{s}.toml")
    if not s.endswith(".toml") and ref.is_file():
        text, source, base = ref.read_text(encoding="utf-8"), f"builtin:{s}", None
    else:
        p = Path(s)
        if not p.is_file():
            known = ", ".join(builtin_scenarios())
            raise InputError(f"{s}: no such scenario file or built-in scenario (built-ins: {known})")
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as err:
            raise InputError(f"{p}: cannot read scenario ({err.strerror})") from err
        except UnicodeDecodeError as err:
            raise InputError(f"{p}: not UTF-8 text (byte {err.start}: {err.reason}); TOML files are UTF-8") from err
        source, base = str(p), p.resolve().parent
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"{source}: not valid TOML ({err})") from err
    except RecursionError as err:  # arrays or inline tables nested thousands deep
        raise InputError(f"{source}: not a scenario (TOML nested too deeply)") from err
    return scenario_from_dict(data, source=source, base_dir=base, data_dir=data_dir)


#: While :func:`scenario_from_dict` reads a document: id of every table read -> (the table,
#: source, prefix, the keys looked up in it). What is in a table but was never looked up is
#: refused (a misspelt or misplaced field must not be silently ignored).
_TABLES: contextvars.ContextVar[dict | None] = contextvars.ContextVar("bimodal_scenario_tables", default=None)


class _Tracked(Mapping):
    """A read-only view of a table that records every key looked up (``in``, ``[]``, ``get``;
    iterating counts as looking at every key)."""

    __slots__ = ("raw", "read")

    def __init__(self, raw: Mapping[str, Any], read: set) -> None:
        self.raw, self.read = raw, read

    def __getitem__(self, key):
        self.read.add(key)
        return self.raw[key]

    def __contains__(self, key) -> bool:
        self.read.add(key)
        return key in self.raw

    def get(self, key, default=None):
        self.read.add(key)
        return self.raw.get(key, default)

    def __iter__(self):
        self.read.update(self.raw)
        return iter(self.raw)

    def __len__(self) -> int:
        return len(self.raw)

    def __repr__(self) -> str:
        return repr(self.raw)


class _Fields:
    """Typed access to a TOML table with messages naming file and field.

    Inside :func:`scenario_from_dict` every key looked up is recorded, so that the fields
    nobody read can be refused at the end (:func:`_refuse_unread`).
    """

    def __init__(self, data: Mapping[str, Any], source: str, prefix: str = ""):
        if isinstance(data, _Tracked):
            data = data.raw
        if not isinstance(data, Mapping):
            raise InputError(f"{source}: [{prefix.rstrip('.')}] must be a table")
        tables = _TABLES.get()
        read: set = set()
        if tables is not None:
            read = tables.setdefault(id(data), (data, source, prefix, set()))[3]
        self.data, self.source, self.prefix = _Tracked(data, read), source, prefix

    def _misspelt(self, key: str) -> str:
        """`` (is 'x' a misspelling of it?)`` for an unread key of this table close to ``key``."""
        near = difflib.get_close_matches(key, [k for k in self.data.raw if isinstance(k, str) and k != key], n=1,
                                         cutoff=0.8)  # close: "edges" is no misspelling of "nodes"
        if near:
            return f" (is '{self.prefix}{near[0]}' a misspelling of it?)"
        # A misspelt alternative ("espg" for "epsg", "files" for "file") makes a later key
        # missing: name it, the likelier fault, rather than only the key found missing.
        looked = [k for k in self.data.read if isinstance(k, str) and k not in self.data.raw]
        for k in self.data.raw:
            if isinstance(k, str) and k not in self.data.read:
                alt = difflib.get_close_matches(k, looked, n=1, cutoff=0.6)
                if alt:
                    return f" (is '{self.prefix}{k}' a misspelling of '{self.prefix}{alt[0]}'?)"
        return ""

    def sub(self, key: str, required: bool = True) -> "_Fields":
        if key not in self.data:
            if required:
                raise InputError(f"{self.source}: missing table [{self.prefix}{key}]{self._misspelt(key)}")
            return _Fields({}, self.source, f"{self.prefix}{key}.")
        return _Fields(self.data[key], self.source, f"{self.prefix}{key}.")

    def get(self, key: str, default: Any = ..., kind: type | tuple = object) -> Any:
        if key not in self.data:
            if default is ...:
                raise InputError(f"{self.source}: missing field '{self.prefix}{key}'{self._misspelt(key)}")
            return default
        v = self.data[key]
        if kind is float and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if kind is not object and not isinstance(v, kind) or isinstance(v, bool) and kind in (float, int):
            names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
            raise InputError(f"{self.source}: field '{self.prefix}{key}' is {v!r}, expected {names}")
        return v

    def number(self, key: str, default: Any = ..., *, minimum: float | None = None) -> float:
        v = self.get(key, default, float)
        if v is not None and not np.isfinite(v):
            raise InputError(f"{self.source}: field '{self.prefix}{key}' is {v!r}, expected a finite number")
        if v is not None and minimum is not None and v < minimum:
            raise InputError(f"{self.source}: field '{self.prefix}{key}' is {v!r}, expected >= {minimum}")
        return v

    def choice(self, key: str, options: tuple[str, ...], default: Any = ...) -> str:
        v = self.get(key, default, str)
        if v not in options:
            near = difflib.get_close_matches(v, options, n=1, cutoff=0.8) if isinstance(v, str) else []
            raise InputError(f"{self.source}: field '{self.prefix}{key}' is {v!r}, expected one of {', '.join(options)}"
                             + (f" (did you mean {near[0]!r}?)" if near else ""))
        return v

    def where(self, key: str) -> str:
        return f"{self.source}: field '{self.prefix}{key}'"


def scenario_from_dict(
    data: Mapping[str, Any],
    *,
    source: str = "<scenario>",
    base_dir: Path | None = None,
    data_dir: str | Path | None = None,
) -> Scenario:
    """Build a :class:`Scenario` from a parsed scenario document (see the built-in files).

    The document is checked strictly: types, ranges and conflicts where each field is read,
    and at the end every field that nothing read (a misspelt ``formulaton``, a ``[solv]``
    table, ``unit`` for lon/lat coordinates) is refused naming the file and the field, with
    the nearest field the table does have.

    Raises
    ------
    InputError
        Naming ``source``, the field and the value.
    """
    tables: dict = {}
    token = _TABLES.set(tables)
    try:
        sc = _scenario_from_dict(data, source=source, base_dir=base_dir, data_dir=data_dir)
        _refuse_unread(tables)
    except BimodalError as err:
        one_line(err)
        raise
    finally:
        _TABLES.reset(token)
    return sc


def _refuse_unread(tables: dict) -> None:
    """Refuse the first field of a table read by :func:`scenario_from_dict` that nothing read."""
    for data, source, prefix, read in tables.values():
        for key in data:
            if key in read:
                continue
            known = sorted(k for k in read if isinstance(k, str))
            near = difflib.get_close_matches(str(key), known, n=1, cutoff=0.6)
            table = f"[{prefix.rstrip('.')}]" if prefix else "the top level"
            if near:
                hint = f"did you mean {prefix + near[0]!r}?"
            else:
                hint = f"{table} has {', '.join(repr(prefix + k) for k in known) or 'no fields here'}"
            raise InputError(f"{source}: unknown field {prefix + str(key)!r} ({hint}); a field this scenario does "
                             "not read is refused, not ignored")


def _scenario_from_dict(
    data: Mapping[str, Any],
    *,
    source: str,
    base_dir: Path | None,
    data_dir: str | Path | None,
) -> Scenario:
    top = _Fields(data, source)
    name = top.get("name", kind=str)
    net_f = top.sub("network")
    kind = net_f.choice("kind", ("inline", "tntp", "gmns"))
    extra: dict = {"epsg": None, "assumptions": []}
    if kind == "inline":
        network, coords_km = _inline_network(net_f, name)
        coord_system, coord_unit_km = "planar", 1.0
        xy = coords_km
    else:
        # (a reader's message names its file and line; this names the scenario too)
        network, xy, coord_system, coord_unit_km, extra = _named(
            source, lambda: _tntp_network(net_f, name, base_dir, data_dir, kind))

    demand_f = top.sub("demand")
    given, points, demand_note = _demand(demand_f, network, coord_system, coord_unit_km, extra["epsg"], base_dir)
    if points is not None and points.depots:  # depot points of the demand file are the hubs
        hub_tables, hub_nodes = _depot_hubs(top, demand_f, points, network)
        hub = int(hub_nodes[0])
    elif "hubs" in top.data:
        if "hub" in top.data:
            raise InputError(f"{source}: both [hub] and [[hubs]]; give one (several hubs: [[hubs]] tables)",
                             parameter="hubs")
        hub_tables = top.get("hubs", kind=list)
        hub_nodes = _hub_nodes(top, hub_tables, network)
        hub = int(hub_nodes[0])
    else:
        hub_tables, hub_nodes = None, None
        if points is not None and "hub" not in top.data:
            raise InputError(f"{demand_f.where('file')}: no depot point (kind = \"depot\") and no [hub] table; "
                             "give the hub as a depot point of the file or as [hub] node = N")
        hub = _hub(top.sub("hub"), network, xy, coord_system, coord_unit_km, given)
    demand = given.copy()
    demand[hub] = 0.0  # the hub delivers to itself at no cost
    if hub_nodes is not None:
        demand[hub_nodes] = 0.0  # hubs have no demand
    if given.sum() > 0 and demand.sum() <= 0:  # else "total demand is 0" hides where it went
        at = ", ".join(str(int(network.node_ids[i])) for i in np.flatnonzero(given > demand))
        raise InputError(f"{demand_f.where('rule')}: all {float(given.sum()):,.6g} parcels/h of the demand are at "
                         f"the hub node(s) {at}, which deliver to themselves; no destination has demand")
    if points is None and demand_note and given.sum() > demand.sum():  # a per-node file's rows at a hub
        at = ", ".join(str(int(network.node_ids[i])) for i in np.flatnonzero(given > demand))
        demand_note += (f"; its {float(given.sum() - demand.sum()):,.6g} parcels/h at hub node(s) {at} are "
                        "dropped (a hub delivers to itself)")
    if points is not None:
        demand_note = points.describe(network, dropped_parcels_h=float(given.sum() - demand.sum()))
    if demand_note:
        extra["assumptions"].append(demand_note)
    drone_f = top.sub("drone")
    no_drones = ""
    if "distances" in drone_f.data:  # [drone] distances = "file.csv": node,km from the hub
        dist = _drone_distances(drone_f, network, hub, base_dir, demand)
        extra["assumptions"].append(f"drone distances from the hub are read from {drone_f.data['distances']}")
    elif xy is None:
        dist = np.zeros(network.n_nodes)  # no parcel may fly (operations below): never used
        no_drones = (f"network {network.name!r} has no node coordinates, so no drone distances: drones are off "
                     "(give [drone] distances = \"file.csv\" with columns node,km, or a node file)")
        extra["assumptions"].append(no_drones)
    else:
        dist = _distance_from_hub(xy, hub, coord_system, coord_unit_km)
    costs = top.sub("costs")
    solve = top.sub("solve", required=False)
    f0 = network.nominal_flow_veh_h
    beta = solve.number("beta_veh_h", None, minimum=0.0)
    gammas = solve.get("gammas", [0.0, 0.5, 1.0], list)
    if not gammas or not all(_is_number(g) and 0.0 <= g <= 1.0 for g in gammas):
        raise InputError(f"{solve.where('gammas')} is {gammas!r}, expected a non-empty list of numbers in [0, 1]")
    k_short = solve.get("k_shortest", None, int)
    if k_short is not None and k_short >= 1 and "max_path_edges" in solve.data:
        raise InputError(f"{solve.where('k_shortest')} and 'solve.max_path_edges' both choose the path form's "
                         "paths (the k shortest per destination, or all within K edges); give one")
    operations = None
    if no_drones and (hub_tables is not None or "payload" in top.data or "zones" in top.data):
        raise InputError(f"{source}: [[hubs]], [payload] and [zones] need node coordinates; {no_drones}")
    if "distances" in drone_f.data and (hub_tables is not None or "payload" in top.data or "zones" in top.data):
        raise InputError(f"{drone_f.where('distances')}: drone distances from a file are for the one-hub set-up; "
                         "[[hubs]], [payload] and [zones] take their flights from the node coordinates")
    if no_drones:
        operations = _named(source, lambda: _grounded(network, hub, demand, speed=drone_f.number("speed_km_h"),
                                                      truck_usd=costs.number("truck_usd_h"),
                                                      drone_usd=costs.number("drone_usd_h")))
    elif hub_tables is not None or "payload" in top.data or "zones" in top.data:
        operations = _named(source, lambda: _operations(
            top, hub_tables, hub, network, xy, coord_system, coord_unit_km, demand, base_dir,
            speed=drone_f.number("speed_km_h"), truck_usd=costs.number("truck_usd_h"),
            drone_usd=costs.number("drone_usd_h")))
    return _named(source, lambda: Scenario(
        name=name,
        title=top.get("title", "", str),
        network=network,
        hub=hub,
        demand_parcels_h=demand,
        drone_distance_km=dist,
        parcels_per_truck=costs.number("parcels_per_truck"),
        truck_cost_usd_h=costs.number("truck_usd_h"),
        drone_cost_usd_h=costs.number("drone_usd_h"),
        budget_usd_h=costs.number("budget_usd_h"),
        drone_speed_km_h=drone_f.number("speed_km_h"),
        beta_veh_h=float(f0.sum()) if beta is None else beta,
        gammas=tuple(gammas),
        formulation=solve.choice("formulation", FORMULATIONS, "path"),
        max_path_edges=solve.get("max_path_edges", 8, int),
        k_shortest=k_short,
        source=source,
        settings=dict(data),
        operations=operations,
        coord_system=coord_system,
        coord_unit_km=coord_unit_km,
        coord_epsg=extra["epsg"],
        assumptions=tuple(extra["assumptions"]),
        drones_unavailable=no_drones,
        latency=None if "latency" not in solve.data
        else LatencyKind(solve.choice("latency", tuple(k.value for k in LatencyKind))),
    ))


def _grounded(network: RoadNetwork, hub: int, demand: np.ndarray, *, speed: float, truck_usd: float,
              drone_usd: float) -> Operations:
    """The one hub with no parcel allowed to fly (payload share 0): drones off for want of distances."""
    hubs = Hubs.single(hub, drone_speed_km_h=speed, truck_cost_usd_h=truck_usd, drone_cost_usd_h=drone_usd)
    n = network.n_nodes
    edges, far, zone = drone_edges(None, "planar", 1.0, hubs, np.flatnonzero(demand > 0),
                                   distance_km=np.zeros((1, n)))
    return Operations(hubs=hubs, payload_share=np.zeros(n), drone_edges=edges, out_of_range=far, behind_zone=zone)


def _drone_distances(f: _Fields, network: RoadNetwork, hub: int, base_dir: Path | None,
                     demand: np.ndarray) -> np.ndarray:
    """``[drone] distances``: a CSV with columns node,km (hub-to-node flight distance); every
    node with demand must be listed (others are never flown to: 0), the hub is 0."""
    import csv

    path = _data_file(f, "distances", base_dir)
    dist = np.full(network.n_nodes, np.nan)
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None or not {"node", "km"} <= set(reader.fieldnames):
                raise InputError(f"{path}: expected a CSV with columns node,km (got {reader.fieldnames})")
            for i, r in enumerate(reader):
                try:
                    node, km = int(r["node"]), float(r["km"])
                except (TypeError, ValueError) as err:
                    raise InputError(f"{path}: line {i + 2}: node {r['node']!r} km {r['km']!r}, expected a node "
                                     "number and a distance") from err
                if node not in network.node_index:
                    raise InputError(f"{path}: line {i + 2}: node {node} is not in network {network.name!r}")
                if not (np.isfinite(km) and km >= 0):
                    raise InputError(f"{path}: line {i + 2}: node {node} has distance {km!r}, expected km >= 0")
                if not np.isnan(dist[network.index_of(node)]):
                    raise InputError(f"{path}: line {i + 2}: node {node} is listed twice (expected each node once)")
                dist[network.index_of(node)] = km
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise InputError(f"{f.where('distances')}: cannot read {path} ({err})") from err
    dist[hub] = 0.0
    missing = np.flatnonzero(np.isnan(dist) & (demand > 0))
    if missing.size:
        raise InputError(f"{path}: no distance for node {int(network.node_ids[missing[0]])} (and "
                         f"{missing.size - 1} more); expected every node with demand")
    return np.nan_to_num(dist, nan=0.0)


HUB_KEYS = ("node", "truck_fleet_trucks_h", "drone_fleet_parcels_h", "drone_range_km", "drone_speed_km_h",
            "truck_usd_h", "drone_usd_h")


def _hub_nodes(top: _Fields, tables: list, network: RoadNetwork) -> np.ndarray:
    if not tables:
        raise InputError(f"{top.where('hubs')} is empty; expected at least one [[hubs]] table", parameter="hubs")
    out = []
    for i, t in enumerate(tables):
        if not isinstance(t, dict):
            raise InputError(f"{top.where('hubs')}[{i}] is {t!r}, expected a table", parameter="hubs")
        f = _Fields(t, top.source, f"hubs[{i}].")
        node = f.get("node", kind=int)
        if node not in network.node_index:
            raise InputError(f"{f.where('node')} is {node}, which is not a node of network {network.name!r}")
        out.append(network.index_of(node))
    if len(set(out)) != len(out):
        raise InputError(f"{top.where('hubs')}: hub nodes repeat ({[int(network.node_ids[v]) for v in out]})")
    return np.array(out, dtype=np.int64)


def _operations(top: _Fields, hub_tables: list | None, hub: int, network: RoadNetwork, xy, system: str,
                unit_km: float, demand: np.ndarray, base_dir: Path | None, *, speed: float, truck_usd: float,
                drone_usd: float) -> Operations:
    """[[hubs]], [payload] and [zones] into :class:`~bimodal.operations.Operations`."""
    tables = hub_tables if hub_tables is not None else [{"node": int(network.node_ids[hub])}]
    cols: dict[str, list[float]] = {k: [] for k in HUB_KEYS[1:]}
    defaults = {"truck_fleet_trucks_h": np.inf, "drone_fleet_parcels_h": np.inf, "drone_range_km": np.inf,
                "drone_speed_km_h": speed, "truck_usd_h": truck_usd, "drone_usd_h": drone_usd}
    for i, t in enumerate(tables):
        f = _Fields(t, top.source, f"hubs[{i}].")
        for k in cols:
            v = f.number(k, None, minimum=0.0)  # absent: no limit, or the scenario-wide value
            cols[k].append(defaults[k] if v is None else v)
    nodes = _hub_nodes(top, tables, network)
    hubs = Hubs(node=nodes, truck_fleet_trucks_h=np.array(cols["truck_fleet_trucks_h"]),
                drone_fleet_parcels_h=np.array(cols["drone_fleet_parcels_h"]),
                drone_range_km=np.array(cols["drone_range_km"]), drone_speed_km_h=np.array(cols["drone_speed_km_h"]),
                truck_cost_usd_h=np.array(cols["truck_usd_h"]), drone_cost_usd_h=np.array(cols["drone_usd_h"]))
    payload = _payload(top.sub("payload", required=False), network, base_dir)
    zones = _zones(top.sub("zones", required=False), base_dir)
    dests = np.flatnonzero(demand > 0)
    edges, far, zone = drone_edges(xy, system, unit_km, hubs, dests, zones)
    return Operations(hubs=hubs, payload_share=payload, drone_edges=edges, zones=zones, out_of_range=far,
                      behind_zone=zone)


def _payload(f: _Fields, network: RoadNetwork, base_dir: Path | None) -> np.ndarray:
    """pi_v: ``share`` (uniform), ``[payload.nodes]`` (per node id) and/or ``file`` (CSV node,share)."""
    pi = np.full(network.n_nodes, f.number("share", 1.0, minimum=0.0))
    if pi[0] > 1.0:
        raise InputError(f"{f.where('share')} is {pi[0]:g}, expected a share in [0, 1]")
    rows: list[tuple[str, Any, str]] = []
    if "nodes" in f.data:
        rows += [(str(k), v, f.where("nodes")) for k, v in f.get("nodes", kind=dict).items()]
    if "file" in f.data:
        import csv

        path = _data_file(f, "file", base_dir)
        try:
            with open(path, newline="", encoding="utf-8") as fh:
                reader = csv.DictReader(fh)
                if reader.fieldnames is None or not {"node", "share"} <= set(reader.fieldnames):
                    raise InputError(f"{path}: expected a CSV with columns node,share (got {reader.fieldnames})")
                rows += [(r["node"], r["share"], f"{path}: line {i + 2}") for i, r in enumerate(reader)]
        except (OSError, UnicodeDecodeError, csv.Error) as err:
            raise InputError(f"{f.where('file')}: cannot read {path} ({err})") from err
    seen: dict[int, str] = {}
    for key, v, where in rows:
        try:
            node, share = int(key), float(v)
        except (TypeError, ValueError) as err:
            raise InputError(f"{where}: node {key!r} share {v!r}, expected a node number and a share") from err
        if node not in network.node_index:
            raise InputError(f"{where}: node {node} is not in network {network.name!r}")
        if node in seen:  # (in [payload.nodes] and the file, or twice in one)
            raise InputError(f"{where}: node {node} has a payload share already ({seen[node]}); expected each "
                             "node once")
        seen[node] = where
        if not (0.0 <= share <= 1.0):
            raise InputError(f"{where}: node {node} has payload share {share!r}, expected a number in [0, 1]")
        pi[network.index_of(node)] = share
    return pi


def _zones(f: _Fields, base_dir: Path | None) -> tuple:
    """No-fly zones: ``polygons`` (inline rings of [x, y] in the network's coordinates) and/or
    ``file`` (GeoJSON Polygons / MultiPolygons, same coordinates)."""
    if not f.data:
        return ()
    import shapely
    from shapely.geometry import Polygon, shape

    out = []
    for i, ring in enumerate(f.get("polygons", [], list)):
        try:
            poly = Polygon([(float(x), float(y)) for x, y in ring])
        except (TypeError, ValueError) as err:
            raise InputError(f"{f.where('polygons')}[{i}]: expected a list of [x, y] points ({err})") from err
        if not poly.is_valid or poly.area <= 0:
            raise InputError(f"{f.where('polygons')}[{i}]: not a valid polygon with an area")
        out.append(poly)
    if "file" in f.data:
        import json

        path = _data_file(f, "file", base_dir)
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
            raise InputError(f"{f.where('file')}: cannot read GeoJSON {path} ({err})") from err
        feats = doc.get("features", [doc]) if isinstance(doc, dict) else None
        if not isinstance(feats, list):
            raise InputError(f"{path}: expected a GeoJSON FeatureCollection, Feature or geometry")
        for i, ft in enumerate(feats):
            geom = ft.get("geometry", ft) if isinstance(ft, dict) else None
            if not isinstance(geom, dict) or geom.get("type") not in ("Polygon", "MultiPolygon"):
                raise InputError(f"{path}: feature {i} is not a Polygon or MultiPolygon")
            try:
                g = shape(geom)
            except Exception as err:  # shapely raises several kinds for malformed coordinates
                raise InputError(f"{path}: feature {i}: malformed coordinates ({err})") from err
            if not g.is_valid or g.area <= 0:
                raise InputError(f"{path}: feature {i}: not a valid polygon with an area "
                                 f"({shapely.is_valid_reason(g)})")
            out.append(g)
    return tuple(out)


def _data_file(f: _Fields, key: str, base_dir: Path | None) -> Path:
    """The file named by field ``key`` (relative to the scenario's folder): an existing
    regular file (not a folder, a device such as /dev/zero, or a pipe, which could be read
    for ever)."""
    v = f.get(key, kind=str)
    path = Path(v)
    path = path if path.is_absolute() or base_dir is None else base_dir / path
    if not v.strip():
        raise InputError(f"{f.where(key)} is {v!r}, expected a file name")
    if not path.is_file():
        what = "no such file" if not path.exists() else "not a regular file"
        raise InputError(f"{f.where(key)}: cannot read {path} ({what})")
    return path


def _named(source: str, build):
    """``build()``, with an InputError of the model layer (network, scenario) prefixed by the
    file it came from."""
    try:
        return build()
    except InputError as err:
        if str(err).startswith(f"{source}:"):
            raise
        raise InputError(f"{source}: {err}") from err


def _inline_network(f: _Fields, name: str) -> tuple[RoadNetwork, np.ndarray]:
    nodes = f.get("nodes", kind=list)
    edges = f.get("edges", kind=list)
    classes = tuple(f.get("classes", ["two-lane", "three-lane"], list))
    if not classes or not all(isinstance(c, str) and c for c in classes) or len(set(classes)) != len(classes):
        raise InputError(f"{f.where('classes')} is {list(classes)!r}, expected a list of distinct class names")
    if not nodes:
        raise InputError(f"{f.where('nodes')} is empty; expected at least one node")
    ids, xy, through = [], [], []
    for i, nd in enumerate(nodes):
        nf = _Fields(nd, f.source, f"network.nodes[{i}].")
        ids.append(nf.get("id", kind=int))
        xy.append((nf.number("x_km"), nf.number("y_km")))
        through.append(nf.get("through", True, bool))
    index = {v: i for i, v in enumerate(ids)}
    tail, head, length, cls, f0 = [], [], [], [], []
    for i, ed in enumerate(edges):
        ef = _Fields(ed, f.source, f"network.edges[{i}].")
        for key, lst in (("from", tail), ("to", head)):
            v = ef.get(key, kind=int)
            if v not in index:
                raise InputError(f"{ef.where(key)} names node {v}, which is not in network.nodes")
            lst.append(index[v])
        c = ef.get("class", kind=str)
        if c not in classes:
            raise InputError(f"{ef.where('class')} is {c!r}, expected one of {', '.join(classes)}")
        cls.append(classes.index(c))
        length.append(ef.number("length_km"))
        f0.append(ef.number("nominal_flow_veh_h", minimum=0.0))
    net = _named(f.source, lambda: RoadNetwork(
        name=name,
        node_ids=np.array(ids),
        tail=np.array(tail, dtype=np.int64),
        head=np.array(head, dtype=np.int64),
        length_km=np.array(length),
        edge_class=np.array(cls, dtype=np.int64),
        class_names=classes,
        nominal_flow_veh_h=np.array(f0),
        through=np.array(through),
        xy=np.array(xy),
    ))
    return net, net.xy


def _tntp_network(
    f: _Fields, name: str, base_dir: Path | None, data_dir: str | Path | None, kind: str = "tntp"
) -> tuple[RoadNetwork, np.ndarray | None, str, float, dict]:
    """A TNTP (or GMNS, read into the same raw tables) network with its derived lengths,
    classes and nominal flows; also returns the coordinates' system, unit, EPSG code and
    the assumptions made."""
    from . import datasets, tntp  # local: only TNTP scenarios need the readers

    trips_path: Path | None = None
    centroid_ids = None  # GMNS: node_type "centroid" (TNTP: the nodes below <FIRST THRU NODE>)
    if kind == "gmns":
        from . import gmns

        files = f.sub("files")
        where = lambda k: (lambda p: p if p.is_absolute() or base_dir is None else base_dir / p)(  # noqa: E731
            Path(files.get(k, kind=str)))
        raw = gmns.read_gmns(where("node") if "node" in files.data else None, where("link"), name=name)
        centroid_ids = gmns.centroids(where("node") if "node" in files.data else None)
        gmns_node = where("node") if "node" in files.data else None
        trips_path = where("trips") if "trips" in files.data else None
    elif "dataset" in f.data:
        ds = f.get("dataset", kind=str)
        try:
            ds = datasets.get_dataset(ds)
        except InputError as err:
            raise InputError(f"{f.where('dataset')}: {err}") from err
        raw = datasets.load_dataset(ds, data_dir=data_dir)
        if "trips" in ds.roles:
            trips_path = lambda: datasets.resolve_file(ds, "trips", data_dir=data_dir)  # noqa: E731 (only if used)
    else:
        files = f.sub("files")

        def path(key: str, required: bool = True) -> Path | None:
            v = files.get(key, ... if required else None, str)
            if v is None:
                return None
            if not v.strip():
                raise InputError(f"{files.where(key)} is {v!r}, expected a file name")
            p = Path(v)
            return p if p.is_absolute() or base_dir is None else base_dir / p

        raw = tntp.load_tntp(path("net"), nodes=path("node", False), flows=path("flow", False), name=name)
        trips_path = path("trips", False)
    if raw.node_ids is None or raw.node_xy is None:
        node_ids = unique(np.concatenate([raw.init_node, raw.term_node]))  # no node file: no coordinates
        xy = None
    else:
        node_ids = np.asarray(raw.node_ids, dtype=np.int64)
        xy = np.asarray(raw.node_xy, dtype=float)
    # node_ids are sorted (the readers sort the node file; unique): indices by binary search
    ends = np.concatenate([raw.init_node, raw.term_node])
    pos = np.minimum(np.searchsorted(node_ids, ends), max(node_ids.size - 1, 0))
    unknown = np.flatnonzero(node_ids[pos] != ends) if node_ids.size else np.arange(ends.size)
    if unknown.size:
        raise InputError(f"{f.source}: link end node {int(ends[unknown[0]])} is not in the node file")
    tail, head = pos[:raw.init_node.size].astype(np.int64), pos[raw.init_node.size:].astype(np.int64)
    system, unit_km, epsg = _coordinates(f, xy, name)
    period = f.number("capacity_period_h", 1.0, minimum=0.0)
    if not period > 0:
        raise InputError(f"{f.where('capacity_period_h')} is {period!r}, expected hours > 0")

    lf = f.sub("length")
    rule = lf.choice("rule", ("coordinates", "column"))
    if rule == "coordinates":
        if xy is None:
            raise InputError(f"{lf.where('rule')} is 'coordinates', but network {name!r} has no node coordinates; "
                             "use rule = \"column\" with its unit")
        length = _pair_distance_km(xy[tail], xy[head], system, unit_km)
        floor = lf.number("min_km", 0.001, minimum=0.0)
        length = np.maximum(length, floor)  # coincident coordinates would give a zero-length road
    else:
        length = np.asarray(raw.length, dtype=float) * _unit_km(lf)

    capacity = np.asarray(raw.capacity, dtype=float) / period  # veh per stated period -> veh/h
    edge_class, classes = _road_class(f.sub("road_class"), capacity)

    def best_known() -> np.ndarray:
        if raw.flow is None or np.any(~np.isfinite(raw.flow)):
            raise InputError(f"{f.source}: network {name!r}: the nominal-flow rule needs best-known flows for "
                             "every link (no flow file? rule = \"user-equilibrium\" assigns a trip table, "
                             "rule = \"capacity-share\" assumes a share of capacity)")
        return np.asarray(raw.flow, dtype=float) / period

    def equilibrium(ff: _Fields) -> tuple[np.ndarray, str]:
        from . import assignment

        tp = ff.get("trips", None, str)
        if tp is not None:
            tp = Path(tp) if Path(tp).is_absolute() or base_dir is None else base_dir / tp
        elif trips_path is None:
            raise InputError(f"{ff.where('rule')} is 'user-equilibrium', but network {name!r} has no trip table; "
                             "give one: trips = \"file_trips.tntp\" (or an origin,destination,trips CSV)")
        else:
            tp = trips_path() if callable(trips_path) else trips_path
        table = assignment.read_trips(tp)
        if table.by_zone:  # GMNS demand.csv: zone ids onto the zones' nodes (TNTP zones are nodes 1..n)
            from . import gmns

            table = gmns.trips_to_nodes(table, gmns_node) if kind == "gmns" else \
                dataclasses.replace(table, by_zone=False)
        first = ff.get("first_thru_node", raw.first_thru_node, int)  # the trip table's model's, not the trucks'
        zones = centroid_ids if centroid_ids is not None else node_ids[node_ids < first]
        res = _named(f.source, lambda: assignment.user_equilibrium(
            raw.init_node, raw.term_node, raw.free_flow_time, raw.capacity, raw.b, raw.power, table,
            block_through_zones=bool(zones.size), zones=zones,
            relative_gap=ff.number("relative_gap", assignment.DEFAULT_RELATIVE_GAP, minimum=0.0),
            max_iterations=ff.get("max_iterations", assignment.DEFAULT_MAX_ITERATIONS, int)))
        note = (f"nominal flows are the user-equilibrium flows of {Path(tp).name} ({table.total:,.0f} trips"
                + (f" per {period:g} h" if period != 1 else "") + f"), {res.describe()}")
        return res.flow / period, note

    f0, notes = _nominal_flow(f.sub("nominal_flow"), name, capacity, classes, edge_class, best_known, equilibrium)

    first_thru = int(f.get("first_thru_node", raw.first_thru_node, int))
    network = _named(f.source, lambda: RoadNetwork(
        name=name,
        node_ids=node_ids,
        tail=tail,
        head=head,
        length_km=length,
        edge_class=edge_class,
        class_names=classes,
        nominal_flow_veh_h=f0,
        through=node_ids >= first_thru if centroid_ids is None else ~np.isin(node_ids, centroid_ids),
        capacity_veh_h=capacity,
        xy=xy,
    ))
    return network, xy, system, unit_km, {"epsg": epsg, "assumptions": notes}


def _unit_km(f: _Fields, unit_key: str = "unit") -> float:
    """A length unit: ``unit = "ft"`` / ``"0.01 mi"`` (a number times a unit), or ``scale_km = x``."""
    if "scale_km" in f.data:
        if unit_key in f.data:
            raise InputError(f"{f.where('scale_km')}: give either {unit_key!r} or 'scale_km', not both")
        v = f.number("scale_km")
        if not v > 0:
            raise InputError(f"{f.where('scale_km')} is {v!r}, expected km per unit > 0")
        return v
    text = f.get(unit_key, kind=str).strip()
    parts = text.split()
    try:
        factor = float(parts[0]) if len(parts) == 2 else 1.0
    except ValueError:
        factor = float("nan")
    unit = parts[-1] if parts else ""
    if len(parts) not in (1, 2) or unit not in LENGTH_UNITS_KM or not (factor > 0 and np.isfinite(factor)):
        raise InputError(f"{f.where(unit_key)} is {text!r}, expected one of {', '.join(LENGTH_UNITS_KM)}, "
                         "optionally after a positive number (\"0.01 mi\"), or scale_km = km per unit")
    return factor * LENGTH_UNITS_KM[unit]


def _coordinates(f: _Fields, xy: np.ndarray | None, name: str) -> tuple[str, float, int | None]:
    """[network.coordinates]: ``system`` lonlat/planar with ``unit`` or ``scale_km``, or
    ``epsg = N`` (pyproj: geographic -> lonlat, projected -> planar in the CRS's unit)."""
    if xy is None:
        if "coordinates" in f.data and f.sub("coordinates").data.get("system", "none") != "none":
            raise InputError(f"{f.source}: network {name!r} needs node coordinates (a node file) for drone distances "
                             "and the [network.coordinates] it states; give the node file, or drop "
                             "[network.coordinates] to plan without drones")
        return "none", 1.0, None
    coords = f.sub("coordinates")
    if "epsg" in coords.data:
        code = coords.get("epsg", kind=int)
        for k in ("system", "unit", "scale_km"):
            if k in coords.data and not (k == "system" and coords.data[k] in ("lonlat", "planar")):
                raise InputError(f"{coords.where(k)}: epsg = {code} fixes the coordinates' system and unit; "
                                 f"drop {k!r}")
        try:
            import pyproj

            crs = pyproj.CRS.from_epsg(code)
        except Exception as err:  # pyproj raises CRSError for unknown codes
            raise InputError(f"{coords.where('epsg')} is {code}, not a known EPSG code ({err})") from err
        if crs.is_geographic:
            system, unit_km = "lonlat", 1.0
        else:
            axis = crs.axis_info[0] if crs.axis_info else None
            if axis is None or not axis.unit_conversion_factor:
                raise InputError(f"{coords.where('epsg')}: EPSG:{code} ({crs.name}) states no linear unit")
            system, unit_km = "planar", float(axis.unit_conversion_factor) / 1000.0
        stated = coords.data.get("system")
        if stated is not None and stated != system:
            raise InputError(f"{coords.where('system')} is {stated!r}, but EPSG:{code} ({crs.name}) is {system}")
        return system, unit_km, code
    system = coords.choice("system", ("lonlat", "planar"))
    return system, (_unit_km(coords) if system == "planar" else 1.0), None


def _road_class(cf: _Fields, capacity_veh_h: np.ndarray) -> tuple[np.ndarray, tuple[str, str]]:
    cf.choice("rule", ("capacity-threshold",))
    classes = (cf.get("below", "two-lane", str), cf.get("above", "three-lane", str))
    threshold = cf.number("threshold_veh_h")
    return (capacity_veh_h > threshold).astype(np.int64), classes


NOMINAL_FLOW_RULES = ("flow-capacity-ratio", "best-known-flow", "user-equilibrium", "capacity-share")


def _nominal_flow(ff: _Fields, name: str, capacity: np.ndarray, classes: tuple[str, ...], edge_class: np.ndarray,
                  best_known, equilibrium) -> tuple[np.ndarray, list[str]]:
    """[network.nominal_flow] -> (f0 veh/h per edge, assumption notes).

    ``best-known-flow`` (flow x scale) and ``flow-capacity-ratio`` (beta r / sum r, r = flow /
    capacity) use the flow file; ``user-equilibrium`` assigns a trip table first and then
    uses its flows as ``use`` says (``"flow"``, the default, or ``"flow-capacity-ratio"``);
    ``capacity-share`` assumes f0 = share x capacity, per road class or one share.
    """
    frule = ff.choice("rule", NOMINAL_FLOW_RULES)
    notes: list[str] = []
    if frule == "capacity-share":
        share = ff.data.get("share")
        if isinstance(share, Mapping):
            sf = ff.sub("share")
            unknown = set(share) - set(classes)
            if unknown:
                raise InputError(f"{ff.where('share')}: classes {sorted(unknown)} not in {list(classes)}")
            per = np.array([sf.number(c, minimum=0.0) for c in classes])
        else:
            per = np.full(len(classes), ff.number("share", minimum=0.0))
        if np.any(per > 1):
            raise InputError(f"{ff.where('share')} is {share!r}, expected shares of capacity in [0, 1]")
        f0 = per[edge_class] * capacity
        stated = ", ".join(f"{100 * per[i]:g} % of capacity on {c} roads" for i, c in enumerate(classes))
        notes.append(f"ASSUMPTION: network {name!r} has no flows or trips; its nominal flows are assumed to be "
                     f"{stated} (rule capacity-share), not measured")
        return f0, notes
    if frule == "user-equilibrium":
        flow, note = equilibrium(ff)
        notes.append(note)
        how = ff.choice("use", ("flow", "flow-capacity-ratio"), "flow")
    else:
        flow = best_known()
        how = "flow" if frule == "best-known-flow" else "flow-capacity-ratio"
    if how == "flow-capacity-ratio":
        beta = ff.number("beta_veh_h", minimum=0.0)
        ratio = np.divide(flow, capacity, out=np.zeros_like(flow), where=capacity > 0)
        if not ratio.sum() > 0:
            raise InputError(f"{ff.source}: network {name!r}: the flow-capacity-ratio rule needs a positive flow "
                             "on a link of positive capacity")
        return beta * ratio / ratio.sum(), notes
    return flow * ff.number("scale", 1.0, minimum=0.0), notes


def _pair_distance_km(a: np.ndarray, b: np.ndarray, system: str, unit_km: float) -> np.ndarray:
    if system == "lonlat":
        return great_circle_km(a[..., 0], a[..., 1], b[..., 0], b[..., 1])
    return planar_distance_km(a[..., 0], a[..., 1], b[..., 0], b[..., 1], unit_km)


def _distance_from_hub(xy: np.ndarray, hub: int, system: str, unit_km: float) -> np.ndarray:
    return _pair_distance_km(np.broadcast_to(xy[hub], xy.shape), xy, system, unit_km)


def _hub(f: _Fields, network: RoadNetwork, xy, system, unit_km, dem: np.ndarray) -> int:
    if "node" in f.data:
        node = f.get("node", kind=int)
        if node not in network.node_index:
            raise InputError(f"{f.where('node')} is {node}, which is not a node of network {network.name!r}")
        return network.index_of(node)
    f.choice("rule", ("nearest-demand-centroid",))
    if xy is None:
        raise InputError(f"{f.where('rule')}: network {network.name!r} has no node coordinates, so no demand "
                         "centroid; name the hub with 'hub.node'")
    # The through node nearest to the demand-weighted centroid of the destinations.
    cand = np.flatnonzero(network.through)
    if cand.size == 0:
        raise InputError(f"{f.where('rule')}: network {network.name!r} has no through node to put the hub on; "
                         "name one with 'hub.node'")
    if not dem.sum() > 0:
        raise InputError(f"{f.where('rule')}: the demand is 0 everywhere, so it has no centroid; "
                         "name the hub with 'hub.node'")
    centroid = (xy * dem[:, None]).sum(axis=0) / dem.sum()
    d = _pair_distance_km(np.broadcast_to(centroid, (cand.size, 2)), xy[cand], system, unit_km)
    return int(cand[np.argmin(d)])


DEMAND_RULES = ("uniform", "per-node", "points")


def _demand(f: _Fields, network: RoadNetwork, system: str, unit_km: float, epsg: int | None,
            base_dir: Path | None):
    """[demand] -> (parcels/h per node, the hubs' not yet dropped; the points file read, or
    None; a note on where the demand came from, or "")."""
    n = network.n_nodes
    rule = f.choice("rule", DEMAND_RULES)
    d = np.zeros(n)
    if rule == "uniform":
        rate = f.number("parcels_h", minimum=0.0)
        which = f.choice("destinations", ("all", "zones", "through"), "all")
        mask = {"all": np.ones(n, bool), "zones": ~network.through, "through": network.through.copy()}[which]
        d[mask] = rate
        return d, None, ""
    if rule == "points":  # GeoJSON customers and depots, snapped to the nearest nodes (bimodal.demand)
        from . import demand as demand_files

        path = _data_file(f, "file", base_dir)
        points = demand_files.read_demand_points(
            path, network, system=system, unit_km=unit_km, epsg=epsg,
            coordinates=f.choice("coordinates", ("wgs84", "network"), "wgs84"),
            snap_warning_km=f.number("snap_warning_km", demand_files.DEFAULT_SNAP_WARNING_KM, minimum=0.0),
            hub_keys=HUB_KEYS[1:])
        return np.array(points.parcels_h, dtype=float), points, ""
    if "file" in f.data:  # per-node from a CSV node,parcels_h
        from . import demand as demand_files

        if "parcels_h" in f.data:
            raise InputError(f"{f.where('file')} and 'demand.parcels_h' both give the per-node demand; give one")
        path = _data_file(f, "file", base_dir)
        d = demand_files.read_node_demand(path, network)
        return d, None, (f"demand per node read from {path.name} ({int(np.count_nonzero(d))} node(s), "
                         f"{float(d.sum()):,.6g} parcels/h)")
    table = f.get("parcels_h", kind=dict)
    seen: dict[int, str] = {}
    for key, v in table.items():
        try:
            node = int(key)
        except ValueError as err:
            raise InputError(f"{f.where('parcels_h')}: key {key!r} is not a node number") from err
        if node not in network.node_index:
            raise InputError(f"{f.where('parcels_h')}: node {node} is not in network {network.name!r}")
        if node in seen:
            raise InputError(f"{f.where('parcels_h')}: node {node} is given twice ({seen[node]!r} and {key!r})")
        seen[node] = key
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (np.isfinite(v) and v >= 0):
            raise InputError(f"{f.where('parcels_h')}: node {node} has demand {v!r}, expected a number >= 0")
        d[network.index_of(node)] = float(v)
    return d, None, ""


def _depot_hubs(top: _Fields, f: _Fields, points, network: RoadNetwork) -> tuple[list | None, np.ndarray]:
    """The depot points as the hubs: (``[[hubs]]``-like tables, or None for one depot without
    limits, the paper's set-up; their node indices)."""
    if "hub" in top.data or "hubs" in top.data:
        raise InputError(f"{f.where('file')}: its {len(points.depots)} depot point(s) are the hubs, and the "
                         f"scenario has [{'hub' if 'hub' in top.data else '[hubs]'}] too; give the hubs one way")
    nodes = np.array([d.node for d in points.depots], dtype=np.int64)
    if len(points.depots) == 1 and not points.depots[0].limits:
        return None, nodes
    return [{"node": int(network.node_ids[d.node]), **d.limits} for d in points.depots], nodes
