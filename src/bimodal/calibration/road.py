"""The simulated roads and vehicles of the SUMO calibration, and one sweep point's run.

Everything here follows SPEC section 6 (paper Tables I and II); every setting that the
paper does not give is a field of :class:`SimSettings` with a stated default, and
:func:`setup_description` returns all of them so that the latency model can record them.

One point = one SUMO simulation of one road class at one (truck ratio, total flow, seed):

* the road is one straight edge of ``length_m`` with ``lanes`` lanes; the net is built
  once per class with ``netconvert`` and cached by a hash of its content;
* ``n_stops`` equally spaced ``busStop``s of ``stop_length_m`` in the rightmost lane
  (SUMO lane index 0);
* cars: one Poisson process per lane (rate ``car_flow / lanes``), so cars spread evenly;
* trucks: one Poisson process per stop (rate ``truck_flow / n_stops``; a sum of Poisson
  processes is Poisson, so each truck stops once at a stop chosen uniformly), each with an
  explicit route and its stop, departing on the best lane (``departLane="best"``). Trips
  (``from``/``to``) would let SUMO reroute waiting trucks, which then cannot reach their
  stop and abort with "no valid route";
* the departures are drawn before the run (numpy, seeded by the point's seed; see
  :func:`draw_schedule`) and written as one ``<vehicle>`` each, so the number of vehicles
  and every scheduled departure are known before SUMO starts;
* every vehicle is scheduled in ``[0, duration)``; the run continues after ``duration``
  until every scheduled vehicle has arrived, or until ``duration * (1 + drain_factor)``.
  Vehicles still on the road or not yet inserted at that cap count with their latency so
  far, so the point's latency is then a lower bound, and the record says so
  (``latency_lower_bound``, ``n_unfinished``);
* early stop (``SimSettings.early_stop``, ``run_point(..., stop_above_s=...)``): every
  ``check_interval_s`` the runner bounds the point's final mean latency from below (see
  :class:`LatencyBound`); once that bound reaches ``stop_above_s`` (the sweep passes the fit
  domain's limit, ``latency_multiple`` x the free-flow latency measured at the lowest flow)
  the point is provably outside the fit domain (SPEC section 6) and the run stops there.
  Its record carries the bound (``latency_s`` and the class means are then lower bounds,
  ``stopped_early_s`` says when, ``stop_above_s`` the limit); the fit checks that every
  such bound lies at or above its domain limit.

Latency of a vehicle = arrival - scheduled departure (travel time plus insertion delay),
the same number as SUMO's tripinfo ``duration`` + ``departDelay``; the runner reads each
arrival step by step (``simulation.getArrivedIDList``) instead of attaching SUMO's tripinfo
device, which costs a large share of the stepping at high flow.
"""

from __future__ import annotations

import atexit
import hashlib
import json
import math
import os
import re
import secrets
import shutil
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .._processes import pid_alive
from ..errors import InputError, SumoError
from ..fileio import atomic_write_text

__all__ = [
    "INSTALL_HINT",
    "VehicleType",
    "RoadClass",
    "SimSettings",
    "ClassSetup",
    "CAR",
    "TRUCK",
    "ROADS",
    "default_setup",
    "setup_description",
    "sumo_version",
    "sumo_binary",
    "netconvert_binary",
    "build_net",
    "point_seed",
    "Schedule",
    "draw_schedule",
    "write_routes",
    "min_travel_s",
    "LatencyBound",
    "sumo_args",
    "run_point",
    "remove_stale_temporaries",
]

INSTALL_HINT = "pip install 'bimodal[sumo]'  (or: pip install eclipse-sumo libsumo)"

KMH = 1.0 / 3.6  # km/h -> m/s


@dataclass(frozen=True)
class VehicleType:
    """A SUMO vehicle type (paper Table I); speeds in km/h, accelerations in m/s^2."""

    id: str
    vclass: str
    length_m: float
    max_speed_kmh: float
    max_accel_m_s2: float
    max_decel_m_s2: float
    sigma: float = 0.5
    # SUMO's default speed distribution, written out so it is recorded and does not depend
    # on vClass-specific defaults.
    speed_factor: str = "normc(1,0.1,0.2,2)"

    def xml(self) -> str:
        return (
            f'<vType id="{self.id}" vClass="{self.vclass}" length="{self.length_m:.2f}" '
            f'maxSpeed="{self.max_speed_kmh * KMH:.4f}" accel="{self.max_accel_m_s2:.2f}" '
            f'decel="{self.max_decel_m_s2:.2f}" sigma="{self.sigma:g}" speedFactor="{self.speed_factor}"/>'
        )


@dataclass(frozen=True)
class RoadClass:
    """One simulated road (paper Table II)."""

    name: str
    length_m: float
    lanes: int
    speed_limit_kmh: float
    n_stops: int
    duration_s: float
    max_total_flow_veh_h: float

    @property
    def free_flow_latency_s(self) -> float:
        """Length over speed limit: the latency of an unhindered vehicle, seconds."""
        return self.length_m / (self.speed_limit_kmh * KMH)


@dataclass(frozen=True)
class SimSettings:
    """Settings the paper does not give (SPEC section 6 defaults and SUMO options)."""

    stop_duration_s: float = 60.0
    stop_length_m: float = 10.0
    step_length_s: float = 1.0  # SUMO's default
    depart_speed: str = "max"  # insert at the highest safe speed (vehicles enter from upstream)
    car_depart_lane: str = "one flow per lane"  # cars spread evenly over the lanes
    truck_depart_lane: str = "best"
    drain_factor: float = 1.0  # keep simulating up to duration * (1 + drain_factor)
    time_to_teleport_s: float = 300.0  # SUMO's default
    collision_action: str = "teleport"  # SUMO's default
    distortion_share: float = 0.01  # flag a point when teleports + collisions exceed this share of vehicles
    # stop a point once its mean latency is proven above the fit domain's limit (the sweep
    # passes that limit to run_point as stop_above_s); False: simulate every point to the end
    early_stop: bool = True
    check_interval_s: float = 30.0  # simulated seconds between two lower-bound checks

    def __post_init__(self) -> None:
        for name in ("stop_duration_s", "stop_length_m", "step_length_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"SimSettings.{name}: expected a number > 0, got {v!r}")
        if not (self.drain_factor >= 0):
            raise InputError(f"SimSettings.drain_factor: expected a number >= 0, got {self.drain_factor!r}")
        if not isinstance(self.early_stop, bool):
            raise InputError(f"SimSettings.early_stop: expected True or False, got {self.early_stop!r}")
        c = self.check_interval_s
        if not (isinstance(c, (int, float)) and math.isfinite(c) and c >= self.step_length_s):
            raise InputError(f"SimSettings.check_interval_s: expected a number >= step_length_s, got {c!r}")


CAR = VehicleType("car", "passenger", 4.00, 160.93, 2.87, 4.33)
TRUCK = VehicleType("truck", "truck", 7.82, 96.56, 1.00, 0.88)

ROADS: dict[str, RoadClass] = {
    "two-lane": RoadClass("two-lane", 500.0, 2, 48.28, 25, 60 * 60.0, 3000.0),
    "three-lane": RoadClass("three-lane", 2000.0, 3, 80.47, 100, 90 * 60.0, 5000.0),
}


@dataclass(frozen=True)
class ClassSetup:
    """Everything that determines one road class's simulations (hashed into the cache key)."""

    road: RoadClass
    car: VehicleType = CAR
    truck: VehicleType = TRUCK
    settings: SimSettings = field(default_factory=SimSettings)

    def describe(self) -> dict[str, Any]:
        return {
            "road": asdict(self.road),
            "car": asdict(self.car),
            "truck": asdict(self.truck),
            "settings": asdict(self.settings),
        }

    def config_hash(self) -> str:
        """SHA-256 of the full set-up and the SUMO version: what a cached point depends on."""
        doc = {"setup": self.describe(), "sumo_version": sumo_version(), "runner": RUNNER_VERSION}
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


# bump when the runner's semantics change, so old cache records become foreign
RUNNER_VERSION = 3  # 3: departures drawn by numpy, written as vehicles; arrivals read per step; early stop


def default_setup(road: str, settings: SimSettings | None = None) -> ClassSetup:
    """The SPEC section 6 set-up of road class ``road`` (``two-lane`` or ``three-lane``)."""
    if road not in ROADS:
        raise InputError(f"road class {road!r}: expected one of {sorted(ROADS)}")
    return ClassSetup(ROADS[road], settings=settings or SimSettings())


def setup_description(setup: ClassSetup) -> dict[str, Any]:
    """The set-up as a JSON-ready dict, with which values are the paper's and which are defaults."""
    d = setup.describe()
    d["paper"] = ["road.length_m", "road.speed_limit_kmh", "road.n_stops", "road.duration_s",
                  "road.max_total_flow_veh_h", "car/truck length, max speed, accel, decel"]
    d["not_in_paper"] = {
        "road.lanes": "two-lane = 2 lanes, three-lane = 3 lanes (class names)",
        "stop placement": "n_stops busStops, centres at (i + 0.5) * length / n_stops, rightmost lane",
        "truck stop choice": "each truck stops once, at a stop chosen uniformly (one Poisson flow per stop)",
        "arrivals": "Poisson processes drawn by numpy (default_rng(sumo seed)): per stream a Poisson(rate x duration) "
                    "count of uniform departures in [0, duration), rounded down to the centisecond; one <vehicle> each",
        "latency": "arrival - scheduled departure (= tripinfo duration + departDelay; arrivals read every step), "
                   "mean over all scheduled vehicles",
        "unfinished vehicles": "simulate until all arrived or duration*(1+drain_factor); unfinished count with "
                               "their latency so far (a lower bound, flagged)",
        "early stop": "if settings.early_stop: the lowest-flow points run first and give the free-flow latency; "
                      "every other point is stopped once a lower bound of its mean latency (every check_interval_s: "
                      "vehicles waiting to be inserted: time waited + minimum travel time; on the road: time since "
                      "scheduled departure; others: minimum travel time, (length - vehicle length) / min(max speed, "
                      "max speed factor x limit) - one step) reaches the fit domain's limit, latency_multiple x "
                      "free-flow; its record keeps that bound",
        "car/truck sigma": setup.car.sigma,
        "speed_factor": setup.car.speed_factor,
        "car following / lane change": "SUMO defaults (Krauss, LC2013), tau 1 s, minGap 2.5 m",
        **{f"settings.{k}": v for k, v in asdict(setup.settings).items()},
    }
    return d


# ---------------------------------------------------------------------- SUMO discovery
def _sumo_module():
    try:
        import sumo  # the eclipse-sumo wheel
    except ImportError as err:
        raise SumoError(f"SUMO is not installed (the 'eclipse-sumo' package is missing); install it with: {INSTALL_HINT}") from err
    return sumo


def _binary(name: str) -> str:
    sumo = _sumo_module()
    home = Path(sumo.SUMO_HOME)
    for cand in (home / "bin" / name, home / "bin" / f"{name}.exe"):
        if cand.is_file():
            return str(cand)
    found = shutil.which(name)
    if found:
        return found
    raise SumoError(f"SUMO's {name} binary was not found under {home / 'bin'}; reinstall with: {INSTALL_HINT}")


def sumo_binary() -> str:
    """Path of the ``sumo`` command-line binary from the eclipse-sumo package."""
    return _binary("sumo")


def netconvert_binary() -> str:
    """Path of ``netconvert`` from the eclipse-sumo package."""
    return _binary("netconvert")


_VERSION: str | None = None


def sumo_version() -> str:
    """The installed SUMO version (for example ``'1.28.0'``)."""
    global _VERSION
    if _VERSION is None:
        try:
            from importlib.metadata import PackageNotFoundError, version

            _VERSION = version("eclipse-sumo")
        except PackageNotFoundError as err:
            raise SumoError(f"SUMO is not installed (package 'eclipse-sumo' not found); install it with: {INSTALL_HINT}") from err
    return _VERSION


def _sim_api():
    """libsumo (in-process) if available, else traci (a sumo subprocess)."""
    try:
        import libsumo

        return libsumo, "libsumo"
    except ImportError:
        try:
            import traci

            return traci, "traci"
        except ImportError as err:
            raise SumoError(f"neither libsumo nor traci is installed; install them with: {INSTALL_HINT}") from err


# ---------------------------------------------------------------------- files
def _stops_xml(road: RoadClass, settings: SimSettings) -> str:
    spacing = road.length_m / road.n_stops
    half = min(settings.stop_length_m, spacing) / 2
    lines = ["<additional>"]
    for i in range(road.n_stops):
        c = (i + 0.5) * spacing
        lines.append(f'    <busStop id="bs{i}" lane="road_0" startPos="{c - half:.2f}" endPos="{c + half:.2f}"/>')
    lines.append("</additional>")
    return "\n".join(lines) + "\n"


def _net_base(net_dir: str | Path | None) -> Path:
    """Where :func:`build_net` keeps the nets: ``net_dir``, else a folder in the system temp dir."""
    return Path(net_dir) if net_dir is not None else Path(tempfile.gettempdir()) / "bimodal-sumo-nets"


def build_net(setup: ClassSetup, net_dir: str | Path | None = None) -> tuple[Path, Path]:
    """Build (once) the road's ``.net.xml`` and its busStop file; return both paths.

    The files are cached in ``net_dir`` (default: a folder in the system temp dir) under a
    hash of their content, so concurrent builders and reruns reuse them. netconvert works
    in a folder ``.build-<pid>-<random>`` there, and the net is renamed into place when it
    is complete; such a folder left by a killed process is removed by the next build or
    sweep (:func:`remove_stale_temporaries`).
    """
    road = setup.road
    nod = f'<nodes>\n    <node id="A" x="0" y="0"/>\n    <node id="B" x="{road.length_m:.2f}" y="0"/>\n</nodes>\n'
    edg = (
        f'<edges>\n    <edge id="road" from="A" to="B" numLanes="{road.lanes}" '
        f'speed="{road.speed_limit_kmh * KMH:.4f}"/>\n</edges>\n'
    )
    stops = _stops_xml(road, setup.settings)
    key = hashlib.sha256((nod + edg + stops + sumo_version()).encode()).hexdigest()[:16]
    base = _net_base(net_dir)
    net = base / f"{road.name}-{key}.net.xml"
    add = base / f"{road.name}-{key}.stops.add.xml"
    if net.is_file() and add.is_file():
        return net, add
    base.mkdir(parents=True, exist_ok=True)
    _remove_dead_entries(base, _BUILD_DIR)
    import subprocess

    t = base / f".build-{os.getpid()}-{secrets.token_hex(4)}"
    t.mkdir()
    try:
        (t / "n.nod.xml").write_text(nod)
        (t / "e.edg.xml").write_text(edg)
        cmd = [netconvert_binary(), "--node-files", str(t / "n.nod.xml"), "--edge-files", str(t / "e.edg.xml"),
               "--no-turnarounds", "true", "--output-file", str(t / "out.net.xml")]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        except OSError as err:
            raise SumoError(f"cannot run netconvert ({err}); install SUMO with: {INSTALL_HINT}") from err
        if proc.returncode != 0:
            raise SumoError(f"netconvert failed for road {road.name!r}: {proc.stderr.strip()[-500:]}")
        os.replace(t / "out.net.xml", net)
    finally:
        shutil.rmtree(t, ignore_errors=True)
    atomic_write_text(add, stops, parameter="net_dir")
    return net, add


# ---------------------------------------------------------------------- temporaries
# A process's temporaries carry its process id: netconvert's work folder next to the nets
# (``.build-<pid>-<random>``) and the per-process scratch folder of route files
# (``bimodal-sumo-<pid>``). A process killed with SIGKILL cannot remove them, so every
# build and sweep removes those whose process is no longer running.
_BUILD_DIR = re.compile(r"\.build-(\d+)-[0-9a-f]{8}")
_SCRATCH_DIR = re.compile(r"bimodal-sumo-(\d+)")


def _remove_dead_entries(folder: Path, pattern: re.Pattern[str]) -> None:
    """Remove the entries of ``folder`` named by ``pattern`` (group 1: a pid) whose process is gone."""
    try:
        names = [e.name for e in os.scandir(folder)]
    except OSError:
        return
    me = os.getpid()
    for name in names:
        m = pattern.fullmatch(name)
        if m is None or int(m.group(1)) == me or pid_alive(int(m.group(1))):
            continue
        p = folder / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            try:
                p.unlink()
            except OSError:
                pass


def remove_stale_temporaries(net_dir: str | Path | None = None) -> None:
    """Remove the netconvert work folders and route-file scratch folders of dead processes."""
    _remove_dead_entries(_net_base(net_dir), _BUILD_DIR)
    _remove_dead_entries(_scratch_base(), _SCRATCH_DIR)


def point_seed(seed: int, road: str, ratio: float, total_flow_veh_h: float) -> int:
    """SUMO's random seed for one point: a hash of (seed, class, ratio, flow), same everywhere."""
    s = f"{int(seed)}|{road}|{ratio:.9g}|{total_flow_veh_h:.9g}"
    return int.from_bytes(hashlib.sha256(s.encode()).digest()[:4], "big") & 0x7FFFFFFF


@dataclass(frozen=True)
class Schedule:
    """The scheduled departures of one point, sorted by time.

    Vehicle ``i`` is called ``car.i`` or ``truck.i`` in SUMO, so an id maps back to its row.

    Attributes
    ----------
    depart_s
        Scheduled departure, seconds (whole centiseconds), sorted.
    is_truck
        True for trucks.
    lane
        A car's departure lane; -1 for trucks (they take the best lane).
    stop
        A truck's ``busStop`` index; -1 for cars.
    """

    depart_s: np.ndarray
    is_truck: np.ndarray
    lane: np.ndarray
    stop: np.ndarray

    @property
    def n(self) -> int:
        return int(self.depart_s.size)


def draw_schedule(setup: ClassSetup, ratio: float, total_flow_veh_h: float, sumo_seed: int) -> Schedule:
    """Draw the point's Poisson departures: one process per car lane and per truck stop.

    Each stream gets a Poisson(rate x duration) count of uniform departures in
    ``[0, duration)`` (the same law as exponential gaps), from ``default_rng(sumo_seed)``.
    """
    road = setup.road
    truck_h = total_flow_veh_h * ratio
    car_h = total_flow_veh_h - truck_h
    T = road.duration_s
    rates = np.concatenate([np.full(road.lanes, car_h / road.lanes / 3600.0),
                            np.full(road.n_stops, truck_h / road.n_stops / 3600.0)])
    rng = np.random.default_rng(sumo_seed)
    counts = rng.poisson(rates * T)
    stream = np.repeat(np.arange(rates.size), counts)
    # whole centiseconds: SUMO reads them exactly and writes them (2 decimals) exactly
    depart = np.floor(rng.uniform(0.0, T, stream.size) * 100.0) / 100.0
    order = np.lexsort((stream, depart))
    depart, stream = depart[order], stream[order]
    is_truck = stream >= road.lanes
    return Schedule(depart, is_truck, np.where(is_truck, -1, stream), np.where(is_truck, stream - road.lanes, -1))


def write_routes(setup: ClassSetup, ratio: float, total_flow_veh_h: float, path: str | Path, sumo_seed: int) -> Schedule:
    """Write the point's vehicle types, explicit route and drawn vehicles to ``path``.

    Returns the :class:`Schedule` written (see :func:`draw_schedule`).
    """
    st = setup.settings
    sched = draw_schedule(setup, ratio, total_flow_veh_h, sumo_seed)
    head = ["<routes>", "    " + setup.car.xml(), "    " + setup.truck.xml(), '    <route id="r" edges="road"/>']
    car = f'" type="car" route="r" departSpeed="{st.depart_speed}" departLane="'
    truck = (f'" type="truck" route="r" departSpeed="{st.depart_speed}" departLane="{st.truck_depart_lane}" '
             f'depart="')
    stop = f'" duration="{st.stop_duration_s:g}"/></vehicle>'
    body = [
        f'    <vehicle id="truck.{i}{truck}{d:.2f}"><stop busStop="bs{k}{stop}' if t
        else f'    <vehicle id="car.{i}{car}{ln}" depart="{d:.2f}"/>'
        for i, (d, t, ln, k) in enumerate(zip(sched.depart_s.tolist(), sched.is_truck.tolist(),
                                               sched.lane.tolist(), sched.stop.tolist()))
    ]
    Path(path).write_text("\n".join(head + body + ["</routes>"]) + "\n", encoding="utf-8")
    return sched


def _max_speed_factor(spec: str) -> float:
    """Upper end of a ``normc(mean, dev, min, max)`` speed factor; inf if the spec has none."""
    m = re.fullmatch(r"\s*normc\(([^)]*)\)\s*", spec)
    if m:
        parts = m.group(1).split(",")
        if len(parts) == 4:
            return float(parts[3])
    return math.inf


def min_travel_s(setup: ClassSetup, vtype: VehicleType) -> float:
    """A provable minimum time on the road for ``vtype``, seconds.

    From the insertion position (the vehicle's length past the start) to the end at the
    fastest speed SUMO allows, min(max speed, max speed factor x limit), less one step for
    the step at which insertion and arrival are recorded. Stops are not counted.
    """
    road, st = setup.road, setup.settings
    vmax = min(vtype.max_speed_kmh, _max_speed_factor(vtype.speed_factor) * road.speed_limit_kmh) * KMH
    return max(0.0, (road.length_m - vtype.length_m) / vmax - st.step_length_s)


class LatencyBound:
    """A running lower bound of every scheduled vehicle's latency (arrival - scheduled departure).

    Starts at each vehicle's :func:`min_travel_s`; :meth:`arrive` sets an arrived vehicle's
    bound to its latency, and :meth:`observe` raises the others with what is seen at a
    simulated time ``t``: a vehicle still waiting to be inserted has latency
    >= ``t - depart + min travel``, one still on the road >= ``t - depart``. So the mean is
    a lower bound of the point's final mean latency at any time.
    """

    def __init__(self, setup: ClassSetup, schedule: Schedule):
        self.depart_s = schedule.depart_s
        self.is_truck = schedule.is_truck
        self.tau_s = np.where(schedule.is_truck, min_travel_s(setup, setup.truck), min_travel_s(setup, setup.car))
        self.bound_s = self.tau_s.copy()

    @staticmethod
    def _rows(ids: Any) -> np.ndarray:
        return np.fromiter((int(v[v.index(".") + 1:]) for v in ids), dtype=np.int64, count=len(ids))

    def arrive(self, rows: np.ndarray, arrival_s: float) -> None:
        """Vehicles ``rows`` arrived at ``arrival_s``: their bound is their latency."""
        self.bound_s[rows] = arrival_s - self.depart_s[rows]

    def observe(self, t_s: float, pending_ids: Any, running_ids: Any) -> None:
        """Raise the bounds with the vehicles waiting (``pending_ids``) and running at ``t_s``."""
        if len(pending_ids):
            i = self._rows(pending_ids)
            self.bound_s[i] = np.maximum(self.bound_s[i], t_s - self.depart_s[i] + self.tau_s[i])
        if len(running_ids):
            i = self._rows(running_ids)
            self.bound_s[i] = np.maximum(self.bound_s[i], t_s - self.depart_s[i])

    def mean_s(self, mask: np.ndarray | None = None) -> float | None:
        b = self.bound_s if mask is None else self.bound_s[mask]
        return float(b.mean()) if b.size else None


# libsumo is one simulation per process: serialise runs from threads (Dask workers with
# several threads) in this process.
_SIM_LOCK = threading.Lock()


def _scratch_base() -> Path:
    """/dev/shm where it can be written (route files never touch a disk), else the temp dir."""
    shm = Path("/dev/shm")
    return shm if shm.is_dir() and os.access(shm, os.W_OK) else Path(tempfile.gettempdir())


_SCRATCH: dict[int, Path] = {}


def _scratch_dir() -> Path:
    """This process's folder for route files, ``bimodal-sumo-<pid>``, removed when it exits.

    The first call in a process also removes the folders of processes that are gone (a
    worker killed mid-point cannot remove its own).
    """
    pid = os.getpid()
    d = _SCRATCH.get(pid)
    if d is None:
        base = _scratch_base()
        _remove_dead_entries(base, _SCRATCH_DIR)
        d = base / f"bimodal-sumo-{pid}"
        _SCRATCH[pid] = d
        atexit.register(_remove_own_scratch, d, pid)
    d.mkdir(parents=True, exist_ok=True)
    return d


def _remove_own_scratch(d: Path, pid: int) -> None:
    if os.getpid() == pid:  # not in a forked child that inherited the hook
        shutil.rmtree(d, ignore_errors=True)


def sumo_args(setup: ClassSetup, net: Path, add: Path, routes: Path, sumo_seed: int) -> list[str]:
    """SUMO's command-line options for one point (without the binary)."""
    st = setup.settings
    return [
        "-n", str(net), "-r", str(routes), "-a", str(add),
        "--seed", str(sumo_seed),
        "--step-length", f"{st.step_length_s:g}",
        "--time-to-teleport", f"{st.time_to_teleport_s:g}",
        "--collision.action", st.collision_action,
        "--no-step-log", "true", "--duration-log.disable", "true", "--no-warnings", "true",
    ]


def run_point(
    setup: ClassSetup,
    ratio: float,
    total_flow_veh_h: float,
    seed: int,
    net_dir: str | Path | None = None,
    stop_above_s: float | None = None,
) -> dict[str, Any]:
    """Run one sweep point in this process (libsumo, else traci) and return its record.

    Parameters
    ----------
    setup
        Road, vehicles and settings (including the early stop).
    ratio
        Truck flow / total flow, in [0, 1].
    total_flow_veh_h
        Cars + trucks, veh/h (> 0).
    seed
        The sweep seed; SUMO's seed is :func:`point_seed` of it and the point.
    net_dir
        Where the road's net is cached (see :func:`build_net`).
    stop_above_s
        Early stop (needs ``setup.settings.early_stop``): end the run as soon as the
        point's mean latency is proven to be at least this many seconds; None: run to the end.

    Returns
    -------
    dict
        The point's measurements (latencies in seconds); see the module docstring.

    Raises
    ------
    SumoError
        If SUMO is missing or the simulation fails.
    """
    return _simulate(setup, ratio, total_flow_veh_h, seed, net_dir, stop_above_s)[0]


def _simulate(
    setup: ClassSetup, ratio: float, total_flow_veh_h: float, seed: int, net_dir: str | Path | None = None,
    stop_above_s: float | None = None, observe: bool | None = None,
) -> tuple[dict[str, Any], np.ndarray | None, LatencyBound]:
    """:func:`run_point`, also returning each vehicle's latency (None if stopped early) and the bound.

    ``observe`` (default: whether there is a stop limit) keeps the bound up to date.
    """
    observe = stop_above_s is not None if observe is None else observe
    if not (0 <= ratio <= 1):
        raise InputError(f"ratio: expected a number in [0, 1], got {ratio!r}")
    if not (total_flow_veh_h > 0 and math.isfinite(total_flow_veh_h)):
        raise InputError(f"total flow: expected a number > 0 veh/h, got {total_flow_veh_h!r}")
    road, st = setup.road, setup.settings
    if stop_above_s is not None and not (st.early_stop and math.isfinite(stop_above_s) and stop_above_s > 0):
        raise InputError(f"stop_above_s={stop_above_s!r}: needs settings.early_stop and a number of seconds > 0")
    net, add = build_net(setup, net_dir)
    api, api_name = _sim_api()
    sseed = point_seed(seed, road.name, ratio, total_flow_veh_h)
    scratch = _scratch_dir()
    tag = f"{road.name}-{ratio:.9g}-{total_flow_veh_h:.9g}-{seed}-{threading.get_ident()}"
    rou = scratch / f"{tag}.rou.xml"
    sched = write_routes(setup, ratio, total_flow_veh_h, rou, sseed)
    bound = LatencyBound(setup, sched)
    args = [sumo_binary() if api_name == "traci" else "sumo", *sumo_args(setup, net, add, rou, sseed)]
    T = road.duration_s
    cap = T * (1 + st.drain_factor)
    dt = st.step_length_s
    check_every = max(1, int(round(st.check_interval_s / dt)))
    n = sched.n
    # arrival time of each vehicle, read step by step: SUMO's tripinfo device would give
    # the same numbers but costs up to a third of the stepping at high flow
    arrival_s = np.full(n, np.nan)
    stopped_s = None
    with _SIM_LOCK:
        t0 = time.perf_counter()
        c0 = time.process_time()  # libsumo runs in this process: its CPU time, robust to other load
        try:
            api.start(args)
        except Exception as err:  # libsumo raises its own TraCIException / FatalTraCIError
            _cleanup(rou)
            raise SumoError(f"SUMO failed to start for {road.name} ratio={ratio:g} flow={total_flow_veh_h:g}: {err}") from err
        try:
            sim, step = api.simulation, api.simulationStep
            k = 0
            t = 0.0
            while t < T or (t < cap and sim.getMinExpectedNumber() > 0):
                step()
                k += 1
                t = k * dt
                arrived = sim.getArrivedIDList()
                if arrived:  # they arrived during the step that began at t - dt (SUMO's arrival time)
                    rows = LatencyBound._rows(arrived)
                    arrival_s[rows] = t - dt
                    bound.arrive(rows, t - dt)
                if observe and k % check_every == 0:
                    # only while an insertion queue exists (how congestion shows here): a
                    # skipped look leaves the bound valid, just lower, and saves the
                    # per-vehicle query on the free-flowing points
                    waiting = sim.getPendingVehicles()
                    if waiting:
                        bound.observe(t, waiting, api.vehicle.getIDList())
                        if stop_above_s is not None and bound.mean_s() >= stop_above_s:
                            stopped_s = t
                            break
            loaded = int(float(sim.getParameter("", "stats.vehicles.loaded")))
            inserted = int(float(sim.getParameter("", "stats.vehicles.inserted")))
            teleports = int(float(sim.getParameter("", "stats.teleports.total")))
            collisions = int(float(sim.getParameter("", "stats.safety.collisions")))
            end_time = float(sim.getTime())
        except BaseException as err:  # an interrupt (Ctrl-C, SIGTERM) too: close SUMO, remove the routes
            try:
                api.close()
            except Exception:
                pass
            _cleanup(rou)
            if not isinstance(err, Exception):
                raise
            raise SumoError(f"SUMO failed for {road.name} ratio={ratio:g} flow={total_flow_veh_h:g}: {err}") from err
        try:
            api.close()
        except Exception as err:
            _cleanup(rou)
            raise SumoError(f"SUMO failed to close for {road.name}: {err}") from err
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0 if api_name == "libsumo" else None
    _cleanup(rou)
    if abs(end_time - t) > 1e-6:
        raise SumoError(f"{road.name}: SUMO's clock reads {end_time:g} s after {k} steps of {dt:g} s")
    done = ~np.isnan(arrival_s)
    n_arrived = int(done.sum())
    common = {
        "road": road.name,
        "ratio": float(ratio),
        "total_flow_veh_h": float(total_flow_veh_h),
        "truck_flow_veh_h": float(total_flow_veh_h * ratio),
        "seed": int(seed),
        "sumo_seed": sseed,
        "n_scheduled": n,
        "n_inserted": inserted,
        "n_arrived": n_arrived,
        "n_unfinished": n - n_arrived,
        "n_cars": int((~sched.is_truck).sum()),
        "n_trucks": int(sched.is_truck.sum()),
    }
    tail = {
        "teleports": teleports,
        "collisions": collisions,
        "distorted": bool(n and teleports + collisions > st.distortion_share * n),
        "stopped_early_s": stopped_s,
        "stop_above_s": None if stop_above_s is None else float(stop_above_s),
        "end_time_s": end_time,
        "sumo_wall_s": wall,
        "sumo_cpu_s": cpu,
        "api": api_name,
    }
    if stopped_s is not None:
        # provably outside the fit domain: the record carries the lower bounds
        return {**common, "latency_s": bound.mean_s(), "car_latency_s": bound.mean_s(~sched.is_truck),
                "truck_latency_s": bound.mean_s(sched.is_truck), "latency_lower_bound": True, **tail}, None, bound
    if loaded != n:
        raise SumoError(f"{road.name} ratio={ratio:g} flow={total_flow_veh_h:g}: SUMO loaded {loaded} vehicles, "
                        f"{n} scheduled")
    # a vehicle still on the road or never inserted at the cap counts with its latency so far
    lat = np.where(done, arrival_s, end_time) - sched.depart_s
    return {**common, "latency_s": float(lat.mean()) if n else None,
            "car_latency_s": _mean_or_none(lat[~sched.is_truck]),
            "truck_latency_s": _mean_or_none(lat[sched.is_truck]),
            "latency_lower_bound": n_arrived < n, **tail}, lat, bound


def _mean_or_none(x: np.ndarray) -> float | None:
    return float(x.mean()) if x.size else None


def _cleanup(*paths: Path) -> None:
    for p in paths:
        try:
            p.unlink()
        except FileNotFoundError:
            pass


def record_is_valid(rec: Mapping[str, Any]) -> bool:
    """Minimal shape check of a point record (used when reading caches)."""
    need = ("ratio", "total_flow_veh_h", "seed", "n_scheduled", "latency_s", "teleports", "collisions")
    return all(k in rec for k in need)
