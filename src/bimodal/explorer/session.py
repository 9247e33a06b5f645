"""The explorer's data layer: settings -> plan, solved in a worker thread, stale results dropped.

Nothing here knows about the browser. A :class:`PlanSession` belongs to one browser
session; :meth:`PlanSession.request` records the newest :class:`Settings` and returns its
generation number. One worker thread solves the newest request only (a burst of slider
moves is coalesced: requests that arrive while a solve is in flight replace each other and
only the last is solved next), and a result whose generation is no longer the newest is
dropped, never shown. A setting the planner refuses gives an :class:`Outcome` with the
planner's one-line message (``str`` of the :class:`~bimodal.errors.BimodalError`) and no
plan; the last good plan stays on the page.

After the current plan, the worker computes the trade-off curve over gamma (without and
with drones) for the settings other than gamma; a new request interrupts that sweep.

With ``isolate=True`` (what the explorer's pages use) every solve and sweep runs in the
session's :class:`~.worker.SolverProcess`, and a new request *stops* the one in flight (its
process is killed and a fresh one takes the next job) instead of letting it finish to be
dropped; a solve that runs past its wall-clock limit is stopped the same way and reported as
the planner's message. Without it (the default, for scripts and tests) solves run in the
worker thread: a solve in flight finishes and is dropped, a sweep stops between two gammas.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import BimodalError, InputError
from ..latency import LatencyModel
from ..operations import Hubs, drone_edges
from ..planner import plan as make_plan
from ..planner import run_grid
from ..results import Plan
from ..scenario import Scenario
from ..solution import Decompose
from .worker import SolveCancelled, SolverProcess

__all__ = ["Settings", "Outcome", "Curve", "PlanSession", "PlanCache", "scenario_for", "hubs_for", "CURVE_GAMMAS",
           "SOLVE_TIME_LIMIT_S", "FORMULATIONS"]

#: The gammas of the trade-off curve.
CURVE_GAMMAS = tuple(round(i / 10, 1) for i in range(11))
#: Each backend solve is stopped after this many seconds (Clarabel's ``time_limit``, also where
#: ``solver="auto"`` hands a problem to Clarabel; the network solver's own solves end by their
#: iteration and stall limits, and an isolated session's process by its wall limit).
SOLVE_TIME_LIMIT_S = 30.0


def _settings(solver: str, time_limit_s: float) -> dict | None:
    """The backend settings of a session's solves: Clarabel's time limit where Clarabel may solve."""
    return {"time_limit": float(time_limit_s)} if solver in ("clarabel", "auto") else None
FORMULATIONS = ("link", "path")


@dataclass(frozen=True)
class Settings:
    """What the controls set: one plan is solved for each."""

    gamma: float
    drones: bool
    budget_usd_h: float
    drone_speed_km_h: float
    formulation: str
    drone_range_km: float | None = None   # every hub's range (several hubs); None: the scenario's
    hubs: tuple[int, ...] | None = None   # hub node indices, in order; None: the scenario's
    truck_fleet_trucks_h: tuple[float, ...] | None = None    # T_h per hub (inf: none); None: the scenario's
    drone_fleet_parcels_h: tuple[float, ...] | None = None   # A_h per hub (inf: none); None: the scenario's

    def __post_init__(self) -> None:
        object.__setattr__(self, "gamma", round(float(self.gamma), 6))
        object.__setattr__(self, "budget_usd_h", round(float(self.budget_usd_h), 6))
        object.__setattr__(self, "drone_speed_km_h", round(float(self.drone_speed_km_h), 6))
        object.__setattr__(self, "drones", bool(self.drones))
        if self.drone_range_km is not None:
            object.__setattr__(self, "drone_range_km", round(float(self.drone_range_km), 6))
        if self.hubs is not None:
            object.__setattr__(self, "hubs", tuple(int(v) for v in self.hubs))
        for name in ("truck_fleet_trucks_h", "drone_fleet_parcels_h"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, tuple(round(float(a), 6) if np.isfinite(a) else float(a) for a in v))
        if self.formulation not in FORMULATIONS:
            raise InputError(f"formulation {self.formulation!r}, expected one of {FORMULATIONS}",
                             parameter="formulation")

    @classmethod
    def of_scenario(cls, sc: Scenario, *, gamma: float | None = None, drones: bool = True) -> "Settings":
        return cls(gamma=sc.gammas[len(sc.gammas) // 2] if gamma is None else gamma, drones=drones,
                   budget_usd_h=sc.budget_usd_h, drone_speed_km_h=sc.drone_speed_km_h, formulation=sc.formulation,
                   drone_range_km=scenario_range_km(sc))

    @classmethod
    def of_plan(cls, p: Plan) -> "Settings":
        return cls(gamma=p.gamma, drones=p.drones, budget_usd_h=p.scenario.budget_usd_h,
                   drone_speed_km_h=p.scenario.drone_speed_km_h, formulation=p.formulation,
                   drone_range_km=scenario_range_km(p.scenario))

    def replace(self, **changes) -> "Settings":
        return dataclasses.replace(self, **changes)

    @property
    def curve_key(self) -> "Settings":
        """The settings the trade-off curve depends on (gamma and the drone switch left out)."""
        return self.replace(gamma=0.0, drones=True)


def scenario_range_km(sc: Scenario) -> float | None:
    """The drone range the range control starts at: the first hub's, where the scenario has
    real operations with a finite range and node coordinates to fly between; else None (no
    range control)."""
    ops = sc.operations
    if ops is None or sc.network.xy is None:
        return None
    r = float(ops.hubs.drone_range_km[0])
    return round(r, 6) if np.isfinite(r) else None


_HUB_FIELDS = ("truck_fleet_trucks_h", "drone_fleet_parcels_h", "drone_range_km", "drone_speed_km_h",
               "truck_cost_usd_h", "drone_cost_usd_h")


def hubs_for(base: Scenario, s: Settings) -> Scenario:
    """``base`` with the hubs and fleets of ``s``: a hub of ``base`` keeps its own limits and
    prices, a new hub takes the first hub's (as :meth:`Scenario.with_hubs` does), a node that
    becomes a hub loses its demand; ``base`` itself where ``s`` changes neither.

    Raises
    ------
    InputError
        No hub left, fleets not one per hub, a negative fleet, or no coordinates to fly from.
    """
    h0 = base.ops.hubs
    nodes = h0.node.tolist() if s.hubs is None else list(s.hubs)
    if not nodes:
        raise InputError("hubs: at least one hub is needed (click a node to make it a hub)", parameter="hubs")
    for name in ("truck_fleet_trucks_h", "drone_fleet_parcels_h"):
        got = getattr(s, name)
        if got is not None and len(got) != len(nodes):
            raise InputError(f"{name}: {len(got)} values for {len(nodes)} hubs", parameter=name)
    same = nodes == h0.node.tolist()
    if same and s.truck_fleet_trucks_h is None and s.drone_fleet_parcels_h is None:
        return base
    sc = base if same else base.with_hubs(nodes)
    pos = {int(v): i for i, v in enumerate(h0.node)}
    src = np.array([pos.get(v, 0) for v in nodes])
    fields = {f: np.asarray(getattr(h0, f), dtype=float)[src] for f in _HUB_FIELDS}
    for name in ("truck_fleet_trucks_h", "drone_fleet_parcels_h"):
        if getattr(s, name) is not None:
            fields[name] = np.asarray(getattr(s, name), dtype=float)
    hubs = Hubs(node=np.asarray(nodes, dtype=np.int64), **fields)
    ops = sc.ops
    if np.array_equal(hubs.drone_range_km, ops.hubs.drone_range_km) and \
            np.array_equal(hubs.drone_speed_km_h, ops.hubs.drone_speed_km_h):
        return sc.replace(operations=dataclasses.replace(ops, hubs=hubs))  # fleets only: the same flights
    edges, far, zone = drone_edges(sc.network.xy, sc.coord_system, sc.coord_unit_km, hubs, sc.destinations,
                                   ops.zones)
    return sc.replace(operations=dataclasses.replace(ops, hubs=hubs, drone_edges=edges, out_of_range=far,
                                                     behind_zone=zone))


def scenario_for(base: Scenario, s: Settings) -> Scenario:
    """``base`` with the hubs and fleets (:func:`hubs_for`), drone range and speed of ``s``
    (range and speed: every hub's, with several hubs); the budget and the formulation are
    passed to the planner as arguments."""
    sc = hubs_for(base, s)
    if s.drone_range_km is not None and s.drone_range_km != scenario_range_km(base) and sc.operations is not None:
        r = float(s.drone_range_km)
        if not (np.isfinite(r) and r > 0):
            raise InputError(f"drone_range_km is {r!r}, expected a number > 0", parameter="drone_range_km")
        ops = sc.operations
        hubs = dataclasses.replace(ops.hubs, drone_range_km=np.full(ops.hubs.n_hubs, r))
        edges, far, zone = drone_edges(sc.network.xy, sc.coord_system, sc.coord_unit_km, hubs,
                                       sc.destinations, ops.zones)
        sc = sc.replace(operations=dataclasses.replace(ops, hubs=hubs, drone_edges=edges, out_of_range=far,
                                                       behind_zone=zone))
    if s.drone_speed_km_h == round(base.drone_speed_km_h, 6):
        return sc
    base = sc
    speed = float(s.drone_speed_km_h)
    if not (np.isfinite(speed) and speed > 0):
        raise InputError(f"drone_speed_km_h is {speed!r}, expected a number > 0", parameter="drone_speed_km_h")
    ops = base.operations
    if ops is None:
        return base.replace(drone_speed_km_h=speed)
    hubs = dataclasses.replace(ops.hubs, drone_speed_km_h=np.full(ops.hubs.n_hubs, speed))
    de = ops.drone_edges
    edges = dataclasses.replace(de, latency_h=np.asarray(de.distance_km) / speed)
    return base.replace(drone_speed_km_h=speed, operations=dataclasses.replace(ops, hubs=hubs, drone_edges=edges))


def _solve(base: Scenario, model: LatencyModel, s: Settings, solver: str, time_limit_s: float) -> Plan:
    sc = scenario_for(base, s)
    settings = _settings(solver, time_limit_s)
    return make_plan(sc, model, gamma=s.gamma, drones=s.drones,
                     formulation=None if s.formulation == base.formulation else s.formulation,
                     budget_usd_h=s.budget_usd_h, solver=solver, settings=settings)


def _curve_points(base: Scenario, model: LatencyModel, key: Settings, solver: str, time_limit_s: float,
                  gammas: tuple[float, ...], progress=None) -> dict[bool, list[tuple[float, float, float]]]:
    """The trade-off curve's points: (gamma, societal min, parcel min) without and with drones."""
    sc = scenario_for(base, key)
    settings = _settings(solver, time_limit_s)
    # the curve needs the metrics only: the truck paths are never decomposed (LAZY, never asked)
    plans = run_grid(sc, model, gammas=gammas, drones=(False, True),
                     formulation=None if key.formulation == base.formulation else key.formulation,
                     budget_usd_h=key.budget_usd_h, solver=solver, settings=settings, progress=progress, workers=1,
                     decompose=Decompose.LAZY)
    return {d: [(p.gamma, p.metrics.societal_latency_min, p.metrics.parcel_latency_min)
                for p in plans if p.drones == d] for d in (False, True)}


# the jobs a SolverProcess runs: the session's (scenario, model, solver, time limit) come first
def _plan_job(base, model, solver, time_limit_s, s: Settings) -> Plan:
    return _solve(base, model, s, solver, time_limit_s)


def _curve_job(base, model, solver, time_limit_s, key: Settings, gammas: tuple[float, ...]):
    return _curve_points(base, model, key, solver, time_limit_s, gammas)


@dataclass(frozen=True)
class Outcome:
    """The answer to one request: a plan, or the planner's one-line message."""

    generation: int
    settings: Settings
    plan: Plan | None
    error: str | None
    seconds: float


@dataclass(frozen=True)
class Curve:
    """The trade-off over :data:`CURVE_GAMMAS`: (gamma, societal min, parcel min) per drone setting."""

    key: Settings
    points: dict[bool, list[tuple[float, float, float]]]
    error: str | None = None


class PlanCache:
    """Solved plans and curves by settings, shared by all sessions of one server (thread-safe, LRU)."""

    def __init__(self, size: int = 48) -> None:
        self._size = size
        self._lock = threading.Lock()
        self._items: OrderedDict = OrderedDict()

    def get(self, key):
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        return None

    def put(self, key, value) -> None:
        with self._lock:
            self._items[key] = value
            self._items.move_to_end(key)
            while len(self._items) > self._size:
                self._items.popitem(last=False)


class _Superseded(Exception):
    """A newer request arrived while the curve was being swept."""


class PlanSession:
    """One browser session's plans: requests in, outcomes out (see the module docstring).

    Parameters
    ----------
    on_result
        Called in the worker thread with every :class:`Outcome` that is still current.
    on_curve
        Called in the worker thread with each new :class:`Curve`.
    on_busy
        Called in the worker thread with the settings a solve starts on.
    isolate
        Solve in a separate process that a new request stops (see the module docstring).
    wall_limit_s
        With ``isolate``: a plan's solve is stopped after this many seconds (default twice
        ``time_limit_s``: a plan may take a backend solve and a re-solve); a sweep after this
        many per gamma.
    """

    def __init__(self, base: Scenario, model: LatencyModel, *, solver: str = "auto",
                 time_limit_s: float = SOLVE_TIME_LIMIT_S, cache: PlanCache | None = None,
                 on_result: Callable[[Outcome], None] | None = None,
                 on_curve: Callable[[Curve], None] | None = None,
                 on_busy: Callable[[Settings], None] | None = None,
                 curve: bool = True, curve_gammas: tuple[float, ...] = CURVE_GAMMAS,
                 isolate: bool = False, wall_limit_s: float | None = None) -> None:
        self.base, self.model, self.solver, self.time_limit_s = base, model, solver, time_limit_s
        self.wall_limit_s = 2.0 * time_limit_s if wall_limit_s is None else float(wall_limit_s)
        self.worker = SolverProcess((base, model, solver, time_limit_s)) if isolate else None
        self._in_flight = False                 # a plan or sweep is running in the worker process
        self.cache = cache if cache is not None else PlanCache()
        self.on_result, self.on_curve, self.on_busy = on_result, on_curve, on_busy
        self.want_curve, self.curve_gammas = curve, tuple(curve_gammas)
        self._cv = threading.Condition()
        self._generation = 0
        self._pending: tuple[int, Settings] | None = None
        self._delivered = -1                    # the newest generation handed to on_result
        self._closed = False
        self._curve_done: Settings | None = None
        self._last_settings: Settings | None = None
        self.current: Outcome | None = None    # the newest outcome with a plan
        self.latest: Outcome | None = None     # the newest outcome, plan or message
        self.curve: Curve | None = None
        self.dropped = 0                        # stale results thrown away
        self.solved = 0                         # solves run (not cache hits)
        self.cancelled = 0                      # plan solves stopped in flight (isolate)
        self._thread = threading.Thread(target=self._run, name="bimodal-explorer-solver", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ API
    @property
    def generation(self) -> int:
        return self._generation

    def request(self, settings: Settings) -> int:
        """Ask for the plan of ``settings``; returns its generation. Earlier requests not yet
        solved are dropped; a solve (or sweep) in flight is stopped with ``isolate``, else it
        finishes and its result is dropped."""
        with self._cv:
            self._generation += 1
            self._pending = (self._generation, settings)
            if self.worker is not None and self._in_flight:
                self.worker.cancel()
            self._cv.notify_all()
            return self._generation

    def wait(self, generation: int | None = None, timeout: float = 60.0) -> Outcome | None:
        """Block until the outcome of ``generation`` (default: the newest), or of a newer request,
        has been handed to ``on_result``; return the newest outcome. For tests and scripts."""
        g = self._generation if generation is None else generation
        end = time.monotonic() + timeout
        with self._cv:
            while self._delivered < g:
                left = end - time.monotonic()
                if left <= 0 or self._closed:
                    return None
                self._cv.wait(left)
            return self.latest

    def wait_curve(self, timeout: float = 120.0) -> Curve | None:
        end = time.monotonic() + timeout
        with self._cv:
            while self.curve is None or self._pending is not None or self.curve.key != self._curve_target():
                left = end - time.monotonic()
                if left <= 0 or self._closed:
                    return self.curve
                self._cv.wait(left)
            return self.curve

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        if self.worker is not None:
            self.worker.close()

    def start(self, settings: Settings, plan: Plan | None = None) -> Outcome:
        """Solve the first settings in this thread (or take ``plan``, already solved for them),
        show them as current and start the curve."""
        out = self.solve_now(settings) if plan is None else Outcome(0, settings, plan, None, 0.0)
        with self._cv:
            self.latest = out
            if out.plan is not None:
                self.current = out
                self._last_settings = settings
            self._delivered = max(self._delivered, 0)
            self._cv.notify_all()
        return out

    def solve_now(self, settings: Settings, *, isolated: bool = False, stale=None) -> Outcome:
        """Solve ``settings`` (no generation check): the synchronous form. In this thread, or
        with ``isolated`` in the worker process (then :class:`~.worker.SolveCancelled` if a
        new request stops it)."""
        t0 = time.perf_counter()
        key = ("plan", settings)
        p = self.cache.get(key)
        try:
            if p is None:
                self.solved += 1
                if isolated and self.worker is not None:
                    try:
                        p = self.worker.run(_plan_job, settings, timeout_s=self.wall_limit_s, stale=stale)
                    except RuntimeError as err:  # the process died or crashed: say so, keep the page
                        return Outcome(0, settings, None, _first_line(err), time.perf_counter() - t0)
                else:
                    p = _solve(self.base, self.model, settings, self.solver, self.time_limit_s)
                self.cache.put(key, p)
            return Outcome(0, settings, p, None, time.perf_counter() - t0)
        except BimodalError as err:
            return Outcome(0, settings, None, _one_line(err), time.perf_counter() - t0)

    # ------------------------------------------------------------------ worker
    def _curve_target(self) -> Settings | None:
        s = self._last_settings
        return None if s is None or not self.want_curve else s.curve_key

    def _run(self) -> None:
        if self.worker is not None:
            with self._cv:
                closed = self._closed
            if not closed:  # the process ready before the first change needs it
                try:
                    self.worker.warm()
                except Exception:  # noqa: BLE001 - the first job starts it again and reports why
                    pass
        while True:
            with self._cv:
                while self._pending is None and not self._closed and (
                        self._curve_target() is None or self._curve_target() == self._curve_done):
                    self._cv.wait()
                if self._closed:
                    return
                job = self._pending
                self._pending = None
            if job is not None:
                self._do_plan(*job)
            else:
                self._do_curve(self._curve_target())

    def _do_plan(self, generation: int, settings: Settings) -> None:
        if self.on_busy is not None:
            self.on_busy(settings)
        with self._cv:
            if generation != self._generation:  # superseded before it started
                self.dropped += 1
                self._cv.notify_all()
                return
            self._in_flight = True
        try:
            out = self.solve_now(settings, isolated=True, stale=lambda: self._generation != generation)
        except SolveCancelled:                  # stopped by a newer request
            out = None
            self.cancelled += 1
        finally:
            with self._cv:
                self._in_flight = False
        with self._cv:
            if out is None or generation != self._generation:  # a newer request exists: this one is stale
                self.dropped += 1
                self._cv.notify_all()
                return
            out = dataclasses.replace(out, generation=generation)
            self.latest = out
            if out.plan is not None:
                self.current = out
                self._last_settings = settings
        if self.on_result is not None:
            self.on_result(out)
        with self._cv:
            self._delivered = max(self._delivered, generation)
            self._cv.notify_all()

    def _do_curve(self, key: Settings) -> None:
        cached = self.cache.get(("curve", key))
        if cached is None:
            def abort(_p):
                if self._pending is not None or self._closed:
                    raise _Superseded

            try:
                if self.worker is not None:
                    with self._cv:
                        if self._pending is not None or self._closed:
                            return
                        self._in_flight = True
                    try:
                        pts = self.worker.run(_curve_job, key, self.curve_gammas,
                                              timeout_s=self.wall_limit_s * 2 * len(self.curve_gammas),
                                              stale=lambda: self._pending is not None or self._closed)
                    finally:
                        with self._cv:
                            self._in_flight = False
                else:
                    pts = _curve_points(self.base, self.model, key, self.solver, self.time_limit_s,
                                        self.curve_gammas, progress=abort)
                cached = Curve(key, pts)
            except (_Superseded, SolveCancelled):
                return
            except RuntimeError as err:  # the solver process died or crashed
                cached = Curve(key, {False: [], True: []}, _first_line(err))
            except BimodalError as err:
                cached = Curve(key, {False: [], True: []}, _one_line(err))
            self.cache.put(("curve", key), cached)
        with self._cv:
            self._curve_done = key
            self.curve = cached
            self._cv.notify_all()
        if self.on_curve is not None:
            self.on_curve(cached)


def _one_line(err: BimodalError) -> str:
    return " ".join(str(err).split())


def _first_line(err: Exception) -> str:
    return (str(err).strip().splitlines() or [type(err).__name__])[0]
