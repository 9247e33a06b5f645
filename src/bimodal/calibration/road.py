"""The simulated roads and vehicles of the SUMO calibration, and one sweep point's run.

Everything here follows SPEC section 6 (paper Tables I and II); every setting that the
paper does not give is a field of :class:`SimSettings` with a stated default, and
:func:`setup_description` returns all of them so that the latency model can record them.

One point = one SUMO simulation of one road class at one (truck ratio, total flow, seed):

* the road is one straight edge of ``length_m`` with ``lanes`` lanes; the net is built
  once per class with ``netconvert`` and cached by a hash of its content;
* ``n_stops`` equally spaced ``busStop``s of ``stop_length_m`` in the rightmost lane
  (SUMO lane index 0);
* cars: one Poisson flow per lane (rate ``car_flow / lanes``), so cars spread evenly;
* trucks: one Poisson flow per stop (rate ``truck_flow / n_stops``; a sum of Poisson
  flows is Poisson, so each truck stops once at a stop chosen uniformly), each with an
  explicit route and its stop, departing on the best lane (``departLane="best"``). Trips
  (``from``/``to``) would let SUMO reroute waiting trucks, which then cannot reach their
  stop and abort with "no valid route";
* every vehicle is scheduled in ``[0, duration)``; the run continues after ``duration``
  until every scheduled vehicle has arrived, or until ``duration * (1 + drain_factor)``.
  Vehicles still on the road or not yet inserted at that cap count with their latency so
  far, so the point's latency is then a lower bound, and the record says so
  (``latency_lower_bound``, ``n_unfinished``).

Latency of a vehicle = arrival - scheduled departure = SUMO's tripinfo ``duration`` +
``departDelay`` (travel time plus insertion delay).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import InputError, SumoError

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
    "write_routes",
    "run_point",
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

    def __post_init__(self) -> None:
        for name in ("stop_duration_s", "stop_length_m", "step_length_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"SimSettings.{name}: expected a number > 0, got {v!r}")
        if not (self.drain_factor >= 0):
            raise InputError(f"SimSettings.drain_factor: expected a number >= 0, got {self.drain_factor!r}")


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
RUNNER_VERSION = 1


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
        "arrivals": "Poisson flows (SUMO period=exp(rate)), scheduled in [0, duration)",
        "latency": "arrival - scheduled departure (tripinfo duration + departDelay), mean over all scheduled vehicles",
        "unfinished vehicles": "simulate until all arrived or duration*(1+drain_factor); unfinished count with "
                               "their latency so far (a lower bound, flagged)",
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
def _file_mode() -> int:
    """0666 minus the umask: the mode ``open()`` would give a new file."""
    um = os.umask(0o022)
    os.umask(um)
    return 0o666 & ~um


def _atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.chmod(tmp, _file_mode())  # mkstemp makes 0600; outputs are ordinary files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _stops_xml(road: RoadClass, settings: SimSettings) -> str:
    spacing = road.length_m / road.n_stops
    half = min(settings.stop_length_m, spacing) / 2
    lines = ["<additional>"]
    for i in range(road.n_stops):
        c = (i + 0.5) * spacing
        lines.append(f'    <busStop id="bs{i}" lane="road_0" startPos="{c - half:.2f}" endPos="{c + half:.2f}"/>')
    lines.append("</additional>")
    return "\n".join(lines) + "\n"


def build_net(setup: ClassSetup, net_dir: str | Path | None = None) -> tuple[Path, Path]:
    """Build (once) the road's ``.net.xml`` and its busStop file; return both paths.

    The files are cached in ``net_dir`` (default: a folder in the system temp dir) under a
    hash of their content, so concurrent builders and reruns reuse them.
    """
    road = setup.road
    nod = f'<nodes>\n    <node id="A" x="0" y="0"/>\n    <node id="B" x="{road.length_m:.2f}" y="0"/>\n</nodes>\n'
    edg = (
        f'<edges>\n    <edge id="road" from="A" to="B" numLanes="{road.lanes}" '
        f'speed="{road.speed_limit_kmh * KMH:.4f}"/>\n</edges>\n'
    )
    stops = _stops_xml(road, setup.settings)
    key = hashlib.sha256((nod + edg + stops + sumo_version()).encode()).hexdigest()[:16]
    base = Path(net_dir) if net_dir is not None else Path(tempfile.gettempdir()) / "bimodal-sumo-nets"
    net = base / f"{road.name}-{key}.net.xml"
    add = base / f"{road.name}-{key}.stops.add.xml"
    if net.is_file() and add.is_file():
        return net, add
    base.mkdir(parents=True, exist_ok=True)
    import subprocess

    with tempfile.TemporaryDirectory(dir=base) as tmp:
        t = Path(tmp)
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
    _atomic_write_text(add, stops)
    return net, add


def point_seed(seed: int, road: str, ratio: float, total_flow_veh_h: float) -> int:
    """SUMO's random seed for one point: a hash of (seed, class, ratio, flow), same everywhere."""
    s = f"{int(seed)}|{road}|{ratio:.9g}|{total_flow_veh_h:.9g}"
    return int.from_bytes(hashlib.sha256(s.encode()).digest()[:4], "big") & 0x7FFFFFFF


def write_routes(setup: ClassSetup, ratio: float, total_flow_veh_h: float, path: str | Path) -> None:
    """Write the point's vehicle types, explicit route and Poisson flows to ``path``."""
    road, st = setup.road, setup.settings
    truck_h = total_flow_veh_h * ratio
    car_h = total_flow_veh_h - truck_h
    T = road.duration_s
    lines = ["<routes>", "    " + setup.car.xml(), "    " + setup.truck.xml(), '    <route id="r" edges="road"/>']
    if car_h > 0:
        rate = car_h / road.lanes / 3600.0
        for lane in range(road.lanes):
            lines.append(
                f'    <flow id="car_l{lane}" type="car" route="r" begin="0" end="{T:g}" period="exp({rate:.12g})" '
                f'departLane="{lane}" departSpeed="{st.depart_speed}"/>'
            )
    if truck_h > 0:
        rate = truck_h / road.n_stops / 3600.0
        for i in range(road.n_stops):
            lines.append(
                f'    <flow id="truck_s{i}" type="truck" route="r" begin="0" end="{T:g}" period="exp({rate:.12g})" '
                f'departLane="{st.truck_depart_lane}" departSpeed="{st.depart_speed}">'
                f'<stop busStop="bs{i}" duration="{st.stop_duration_s:g}"/></flow>'
            )
    lines.append("</routes>")
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


_TRIP_RE = re.compile(
    r'<tripinfo id="([^"]+)" depart="[^"]*" departLane="[^"]*" departPos="[^"]*" departSpeed="[^"]*" '
    r'departDelay="([^"]+)" arrival="([^"]+)"[^>]*? duration="([^"]+)"'
)


def parse_tripinfo(text: str) -> tuple[list[str], np.ndarray, np.ndarray]:
    """(ids, latency_s, arrived) from a tripinfo file's text (with write-unfinished)."""
    ids, lat, arrived = [], [], []
    for m in _TRIP_RE.finditer(text):
        ids.append(m.group(1))
        lat.append(float(m.group(4)) + float(m.group(2)))
        arrived.append(float(m.group(3)) >= 0)
    n_tags = text.count("<tripinfo ")
    if n_tags != len(ids):
        raise SumoError(f"tripinfo output: parsed {len(ids)} of {n_tags} records (unexpected format)")
    return ids, np.asarray(lat, dtype=float), np.asarray(arrived, dtype=bool)


# libsumo is one simulation per process: serialise runs from threads (Dask workers with
# several threads) in this process.
_SIM_LOCK = threading.Lock()


def _scratch_dir() -> Path:
    shm = Path("/dev/shm")
    base = shm if shm.is_dir() and os.access(shm, os.W_OK) else Path(tempfile.gettempdir())
    d = base / f"bimodal-sumo-{os.getpid()}"
    d.mkdir(parents=True, exist_ok=True)
    return d


def _class_means(ids: list[str], lat: np.ndarray, prefix: str) -> tuple[int, float | None]:
    mask = np.fromiter((i.startswith(prefix) for i in ids), dtype=bool, count=len(ids))
    n = int(mask.sum())
    return n, (float(lat[mask].mean()) if n else None)


def run_point(
    setup: ClassSetup,
    ratio: float,
    total_flow_veh_h: float,
    seed: int,
    net_dir: str | Path | None = None,
) -> dict[str, Any]:
    """Run one sweep point in this process (libsumo, else traci) and return its record.

    Parameters
    ----------
    setup
        Road, vehicles and settings.
    ratio
        Truck flow / total flow, in [0, 1].
    total_flow_veh_h
        Cars + trucks, veh/h (> 0).
    seed
        The sweep seed; SUMO's seed is :func:`point_seed` of it and the point.
    net_dir
        Where the road's net is cached (see :func:`build_net`).

    Returns
    -------
    dict
        The point's measurements (latencies in seconds); see the module docstring.

    Raises
    ------
    SumoError
        If SUMO is missing or the simulation fails.
    """
    if not (0 <= ratio <= 1):
        raise InputError(f"ratio: expected a number in [0, 1], got {ratio!r}")
    if not (total_flow_veh_h > 0 and math.isfinite(total_flow_veh_h)):
        raise InputError(f"total flow: expected a number > 0 veh/h, got {total_flow_veh_h!r}")
    road, st = setup.road, setup.settings
    net, add = build_net(setup, net_dir)
    api, api_name = _sim_api()
    sseed = point_seed(seed, road.name, ratio, total_flow_veh_h)
    scratch = _scratch_dir()
    tag = f"{road.name}-{ratio:.9g}-{total_flow_veh_h:.9g}-{seed}-{threading.get_ident()}"
    rou = scratch / f"{tag}.rou.xml"
    tri = scratch / f"{tag}.tripinfo.xml"
    write_routes(setup, ratio, total_flow_veh_h, rou)
    args = [
        sumo_binary() if api_name == "traci" else "sumo",
        "-n", str(net), "-r", str(rou), "-a", str(add),
        "--seed", str(sseed),
        "--step-length", f"{st.step_length_s:g}",
        "--time-to-teleport", f"{st.time_to_teleport_s:g}",
        "--collision.action", st.collision_action,
        "--tripinfo-output", str(tri), "--tripinfo-output.write-unfinished", "true",
        "--no-step-log", "true", "--duration-log.disable", "true", "--no-warnings", "true",
    ]
    T = road.duration_s
    cap = T * (1 + st.drain_factor)
    chunk = max(60.0, st.step_length_s)
    with _SIM_LOCK:
        t0 = time.perf_counter()
        c0 = time.process_time()  # libsumo runs in this process: its CPU time, robust to other load
        try:
            api.start(args)
        except Exception as err:  # libsumo raises its own TraCIException / FatalTraCIError
            _cleanup(rou, tri)
            raise SumoError(f"SUMO failed to start for {road.name} ratio={ratio:g} flow={total_flow_veh_h:g}: {err}") from err
        try:
            api.simulationStep(T)
            t = T
            while api.simulation.getMinExpectedNumber() > 0 and t < cap:
                t = min(t + chunk, cap)
                api.simulationStep(t)
            sim = api.simulation
            loaded = int(float(sim.getParameter("", "stats.vehicles.loaded")))
            inserted = int(float(sim.getParameter("", "stats.vehicles.inserted")))
            teleports = int(float(sim.getParameter("", "stats.teleports.total")))
            collisions = int(float(sim.getParameter("", "stats.safety.collisions")))
            pending = list(sim.getPendingVehicles())
            pend_delay = np.asarray([api.vehicle.getDepartDelay(v) for v in pending], dtype=float)
            end_time = float(sim.getTime())
        except Exception as err:
            try:
                api.close()
            except Exception:
                pass
            _cleanup(rou, tri)
            raise SumoError(f"SUMO failed for {road.name} ratio={ratio:g} flow={total_flow_veh_h:g}: {err}") from err
        try:
            api.close()  # flushes the tripinfo output (including unfinished vehicles)
        except Exception as err:
            _cleanup(rou, tri)
            raise SumoError(f"SUMO failed to close for {road.name}: {err}") from err
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0 if api_name == "libsumo" else None
    try:
        ids, lat, arrived = parse_tripinfo(tri.read_text(encoding="utf-8"))
    except OSError as err:
        raise SumoError(f"SUMO wrote no tripinfo output for {road.name} ratio={ratio:g} flow={total_flow_veh_h:g}") from err
    finally:
        _cleanup(rou, tri)
    # vehicles never inserted: latency so far = their current depart delay
    ids = ids + list(pending)
    lat = np.concatenate([lat, pend_delay])
    arrived = np.concatenate([arrived, np.zeros(len(pending), dtype=bool)])
    n = len(ids)
    if n != loaded:
        raise SumoError(f"{road.name} ratio={ratio:g} flow={total_flow_veh_h:g}: {n} vehicles accounted for, SUMO loaded {loaded}")
    n_car, car_mean = _class_means(ids, lat, "car")
    n_truck, truck_mean = _class_means(ids, lat, "truck")
    n_unfinished = int((~arrived).sum())
    distorted_n = teleports + collisions
    return {
        "road": road.name,
        "ratio": float(ratio),
        "total_flow_veh_h": float(total_flow_veh_h),
        "truck_flow_veh_h": float(total_flow_veh_h * ratio),
        "seed": int(seed),
        "sumo_seed": sseed,
        "n_scheduled": n,
        "n_inserted": inserted,
        "n_arrived": int(arrived.sum()),
        "n_unfinished": n_unfinished,
        "n_cars": n_car,
        "n_trucks": n_truck,
        "latency_s": float(lat.mean()) if n else None,
        "car_latency_s": car_mean,
        "truck_latency_s": truck_mean,
        "latency_lower_bound": n_unfinished > 0,
        "teleports": teleports,
        "collisions": collisions,
        "distorted": bool(n and distorted_n > st.distortion_share * n),
        "end_time_s": end_time,
        "sumo_wall_s": wall,
        "sumo_cpu_s": cpu,
        "api": api_name,
    }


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
