"""Hub siting (SPEC section 8): the set of k hubs, among candidate nodes, with the least J.

:func:`site_hubs` is ``bimodal site``. Every set of hubs it looks at is one evaluation: the
scenario with its hubs there (:meth:`~bimodal.scenario.Scenario.with_hubs`: every hub takes
the limits and prices of the scenario's first hub, payload shares and zones stay, a node
that becomes a hub loses its demand) solved as one link-form QP at the given gamma
(:func:`bimodal.plan`); its J (``metrics.objective_h``) is reported in minutes. A set whose
QP is infeasible counts as J = inf and is reported as infeasible, with the reason.

The search:

* **exhaustive** when the number of k-subsets of the candidates, C(n, k), is at most
  ``exhaustive_limit``: every k-subset is evaluated and the least J wins (the optimum);
* else **greedy+swaps**: greedy adds one hub at a time, each time the candidate giving the
  least J together with the hubs already chosen (sets of 1, 2, ..., k hubs); then swaps,
  best improvement first: all k (n - k) sets that differ from the current one by one hub
  are evaluated and the best replaces it if its J is lower by more than a relative
  :data:`SWAP_RTOL`, until no single swap improves. It is a heuristic: the result is at
  least as good as greedy alone (both are reported), not proven optimal.

Ties in J are broken by the sets' node indices (the lexicographically smallest wins), so a
search is deterministic. An evaluation is a pure function of (scenario, latency model,
gamma, drones, set): the same J whether it runs in this process, in a local worker process
(``workers``), on a Dask cluster (``scheduler``) or is read back from the cache (JSON keeps
floats exactly).

Candidates are through nodes only: a zone centroid (a TNTP node below ``<FIRST THRU
NODE>``) is never passed through by trucks, so it is never a hub (``"all-through"`` is
every through node; a zone in an explicit list is refused).

Cache (``cache_dir``): one JSON record per evaluated set,
``<cache_dir>/siting/<set-up hash[:16]>/<key>.json``, written atomically
(:mod:`bimodal.fileio`) as soon as the set is solved (by the local worker that solved it, or
by this process for Dask results and ``workers=1``). The set-up hash covers the scenario
(:func:`~bimodal.results.scenario_fingerprint`, plus what the operations add: coordinates,
the first hub's limits and prices, payload shares, zones), the latency model's weights,
gamma, drones, the formulation and solver; the key is a hash of the set-up hash and the
set. A run killed at any moment therefore resumes without solving a finished set again.
Infeasible sets are cached (infeasibility is a property of the set); sets whose solve
failed (:class:`~bimodal.errors.SolverError`) are not, and are tried again next time. A
record that is damaged or belongs to another set-up is refused with an
:class:`~bimodal.errors.InputError` naming the file, never used.

Local worker processes (spawned) end with this process: an exception or an interrupt
terminates them, and each dies with its parent even when that is killed with SIGKILL
(Linux ``prctl(PR_SET_PDEATHSIG)``, and a thread polling the parent's pid). A worker process
costs about half a second to start (imports); for a few hundred small QPs one process
(``workers=1``) can be as fast (see ``benchmarks/bench_site.py``).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import multiprocessing as mp
import os
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

import numpy as np

from ._dask import connect as connect_dask
from ._processes import die_with_parent, stop_pool
from .errors import BimodalError, InfeasibleError, InputError, SolverError
from .fileio import atomic_write_text, check_writable_dir
from .latency import LatencyKind, LatencyModel
from .metrics import MIN_PER_H, Metrics
from .results import Plan, scenario_fingerprint
from .scenario import Scenario

__all__ = ["site_hubs", "SitingResult", "Evaluation", "parse_candidates", "setup_hash", "METHODS",
           "SWAP_RTOL", "RECORD_SCHEMA"]

#: The two searches, as :attr:`SitingResult.method` names them.
METHODS = ("exhaustive", "greedy+swaps")

#: A swap is taken only if it lowers J by more than this share of J (solver round-off is
#: about 1e-9 relative; smaller "improvements" are noise).
SWAP_RTOL = 1e-9

#: Version of the cache records (and of what the set-up hash covers).
RECORD_SCHEMA = "bimodal.siting-record/1"

#: Every evaluation: the link form (exact), this backend.
FORMULATION = "link"
SOLVER = "clarabel"


# ------------------------------------------------------------------------------ results
@dataclass(frozen=True)
class Evaluation:
    """One evaluated set of hubs.

    Attributes
    ----------
    hubs
        The hubs' original node numbers, in node-index order.
    status
        ``"optimal"``, ``"infeasible"`` (the QP has no feasible point; J = inf) or
        ``"failed"`` (the solver failed; J = inf, not cached).
    objective_min
        J in minutes (``inf`` unless optimal).
    reason
        Why it is infeasible or failed (the planner's message), else None.
    metrics
        The plan's metrics (SPEC section 4, hours) if optimal, else None.
    phase
        Where the search first evaluated it: ``"exhaustive"``, ``"greedy"`` or ``"swaps"``.
    cached
        Read from the cache rather than solved in this run.
    seconds
        Wall time of its evaluation (build + solve) when it was solved.
    """

    hubs: tuple[int, ...]
    status: str
    objective_min: float
    reason: str | None
    metrics: Metrics | None
    phase: str
    cached: bool
    seconds: float

    @property
    def feasible(self) -> bool:
        return self.status == "optimal"

    def to_dict(self) -> dict[str, Any]:
        m = self.metrics
        return {
            "hubs": list(self.hubs),
            "n_hubs": len(self.hubs),
            "phase": self.phase,
            "status": self.status,
            "objective_min": self.objective_min if self.feasible else None,
            "societal_latency_min": None if m is None else m.societal_latency_min,
            "parcel_latency_min": None if m is None else m.parcel_latency_min,
            "operational_cost_usd_h": None if m is None else m.operational_cost_usd_h,
            "drone_share": None if m is None else m.drone_share,
            "reason": self.reason,
            "cached": self.cached,
            "seconds": self.seconds,
        }


@dataclass(frozen=True)
class SitingResult:
    """What :func:`site_hubs` found.

    Attributes
    ----------
    method
        ``"exhaustive"`` (the optimum over all k-subsets) or ``"greedy+swaps"`` (heuristic).
    k, gamma, drones
        The search: k hubs, at this gamma, with or without drones.
    candidates
        The candidates' original node numbers.
    n_subsets, exhaustive_limit
        C(len(candidates), k), and the limit it was compared with.
    best, best_objective_min, best_metrics
        The best set found (node numbers), its J in minutes and its plan's metrics.
    greedy, greedy_objective_min, n_swaps
        greedy+swaps only: the set greedy alone chose and its J (minutes; inf if
        infeasible), and how many improving swaps followed. None, None, 0 for exhaustive.
    evaluations
        Every set evaluated (each once), in the order first evaluated; greedy's smaller
        sets included. :meth:`ranking` gives the k-sets by J.
    n_qps
        Evaluations solved in this run, one QP each (the rest: ``n_cached``).
    n_cached
        Evaluations read back from the cache.
    wall_s
        Wall time of the call, seconds.
    workers, scheduler
        How the evaluations ran: local processes (1: this process), or the Dask scheduler.
    """

    method: str
    k: int
    gamma: float
    drones: bool
    candidates: tuple[int, ...]
    n_subsets: int
    exhaustive_limit: int
    best: tuple[int, ...]
    best_objective_min: float
    best_metrics: Metrics
    greedy: tuple[int, ...] | None
    greedy_objective_min: float | None
    n_swaps: int
    evaluations: tuple[Evaluation, ...]
    n_qps: int
    n_cached: int
    wall_s: float
    workers: int | None
    scheduler: str | None
    scenario: Scenario = field(repr=False, compare=False)
    latency_model: LatencyModel = field(repr=False, compare=False)

    @property
    def n_infeasible(self) -> int:
        return sum(e.status == "infeasible" for e in self.evaluations)

    @property
    def n_failed(self) -> int:
        return sum(e.status == "failed" for e in self.evaluations)

    def ranking(self) -> list[Evaluation]:
        """The evaluated k-sets, least J first (ties: node-index order), infeasible last."""
        idx = self.scenario.network.node_index
        ks = [e for e in self.evaluations if len(e.hubs) == self.k]
        return sorted(ks, key=lambda e: (e.objective_min, tuple(idx[v] for v in e.hubs)))

    def best_plan(self) -> Plan:
        """The plan of the best set, solved again (one more QP; the same J, evaluations are
        deterministic)."""
        from .planner import plan

        idx = [self.scenario.network.index_of(v) for v in self.best]
        return plan(self.scenario.with_hubs(idx), self.latency_model, gamma=self.gamma, drones=self.drones,
                    formulation=FORMULATION, solver=SOLVER)

    def ranking_rows(self) -> list[dict[str, Any]]:
        """The ranking as table rows (the ``--out`` CSV): rank, hubs, J and the metrics."""
        rows = []
        for i, e in enumerate(self.ranking(), 1):
            d = e.to_dict()
            rows.append({"rank": i, "hubs": " ".join(map(str, e.hubs)), "status": e.status,
                         "objective_min": d["objective_min"], "societal_latency_min": d["societal_latency_min"],
                         "parcel_latency_min": d["parcel_latency_min"],
                         "operational_cost_usd_h": d["operational_cost_usd_h"], "drone_share": d["drone_share"],
                         "phase": e.phase, "cached": e.cached, "reason": e.reason or ""})
        return rows

    def to_dict(self) -> dict[str, Any]:
        """The JSON document of ``bimodal site --json`` (J in minutes, ``null`` when infeasible)."""
        ranked = {e.hubs: i for i, e in enumerate(self.ranking(), 1)}
        m = self.best_metrics
        return {
            "scenario": self.scenario.name,
            "method": self.method,
            "k": self.k,
            "gamma": self.gamma,
            "drones": self.drones,
            "formulation": FORMULATION,
            "solver": SOLVER,
            "candidates": list(self.candidates),
            "n_candidates": len(self.candidates),
            "n_subsets": self.n_subsets,
            "exhaustive_limit": self.exhaustive_limit,
            "best": {"hubs": list(self.best), "objective_min": self.best_objective_min,
                     "societal_latency_min": m.societal_latency_min, "parcel_latency_min": m.parcel_latency_min,
                     "metrics": m.to_dict()},
            "greedy": None if self.greedy is None else {
                "hubs": list(self.greedy),
                "objective_min": self.greedy_objective_min if math.isfinite(self.greedy_objective_min) else None},
            "n_swaps": self.n_swaps,
            "n_evaluated": len(self.evaluations),
            "n_qps": self.n_qps,
            "n_cached": self.n_cached,
            "n_infeasible": self.n_infeasible,
            "n_failed": self.n_failed,
            "wall_s": self.wall_s,
            "workers": self.workers,
            "scheduler": self.scheduler,
            "evaluations": [{**e.to_dict(), "rank": ranked.get(e.hubs)} for e in self.evaluations],
        }


# ------------------------------------------------------------------------------ arguments
def parse_candidates(scenario: Scenario, text: str) -> str | list[int]:
    """``"all-through"``, or a comma-separated list of original node numbers -> node indices.

    Raises
    ------
    InputError
        Not a list of integers, or a number that is no node of the network (parameter
        ``candidates``).
    """
    t = str(text).strip()
    if t == "all-through":
        return t
    parts = [p.strip() for p in t.split(",")]
    try:
        ids = [int(p) for p in parts]
    except ValueError:
        raise InputError(f"candidates: expected 'all-through' or comma-separated node numbers (e.g. 3,10,16), "
                         f"got {text!r}", parameter="candidates", value=text) from None
    net = scenario.network
    for v in ids:
        if v not in net.node_index:
            raise InputError(f"candidates: network {net.name!r} has no node {v} (nodes {int(net.node_ids.min())}.."
                             f"{int(net.node_ids.max())})", parameter="candidates", value=v)
    return [net.node_index[v] for v in ids]


def _candidate_indices(scenario: Scenario, candidates: str | Iterable[int]) -> np.ndarray:
    """Sorted node indices of the candidates (through nodes only, distinct)."""
    net = scenario.network
    if isinstance(candidates, str):
        if candidates != "all-through":
            raise InputError(f"candidates: expected 'all-through' or node indices, got {candidates!r}",
                             parameter="candidates", value=candidates)
        return np.flatnonzero(net.through).astype(np.int64)
    try:
        raw = list(candidates)
    except TypeError:
        raise InputError(f"candidates: expected 'all-through' or node indices, got {candidates!r}",
                         parameter="candidates", value=candidates) from None
    if not raw:
        raise InputError("candidates: no candidate nodes given", parameter="candidates")
    idx = []
    for v in raw:
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or not 0 <= int(v) < net.n_nodes:
            raise InputError(f"candidates: expected node indices in [0, {net.n_nodes}), got {v!r}",
                             parameter="candidates", value=v)
        idx.append(int(v))
    arr = np.array(idx, dtype=np.int64)
    uniq, counts = np.unique(arr, return_counts=True)
    if (counts > 1).any():
        v = int(uniq[counts > 1][0])
        raise InputError(f"candidates: node {int(net.node_ids[v])} is given {int(counts[counts > 1][0])} times",
                         parameter="candidates", value=int(net.node_ids[v]))
    zone = uniq[~net.through[uniq]]
    if zone.size:
        raise InputError(f"candidates: node {int(net.node_ids[zone[0]])} is a zone centroid (trucks never pass "
                         "through it), so it cannot be a hub; candidates are through nodes",
                         parameter="candidates", value=int(net.node_ids[zone[0]]))
    return uniq


def _check_arguments(k: Any, n_candidates: int, gamma: Any, drones: Any, exhaustive_limit: Any,
                     workers: Any) -> None:
    def is_int(v: Any) -> bool:
        return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))

    if not is_int(k) or not 1 <= int(k) <= n_candidates:
        raise InputError(f"k is {k!r}, expected an integer from 1 to the number of candidates ({n_candidates})",
                         parameter="k", value=k)
    if not (isinstance(gamma, (int, float, np.floating, np.integer)) and not isinstance(gamma, bool)
            and 0.0 <= float(gamma) <= 1.0):
        raise InputError(f"gamma is {gamma!r}, expected a number in [0, 1]", parameter="gamma", value=gamma)
    if not isinstance(drones, (bool, np.bool_)):
        raise InputError(f"drones is {drones!r}, expected True or False", parameter="drones", value=drones)
    if not is_int(exhaustive_limit) or int(exhaustive_limit) < 0:
        raise InputError(f"exhaustive_limit is {exhaustive_limit!r}, expected an integer >= 0",
                         parameter="exhaustive_limit", value=exhaustive_limit)
    if workers is not None and (not is_int(workers) or int(workers) < 1):
        raise InputError(f"workers is {workers!r}, expected an integer >= 1", parameter="workers", value=workers)


# ------------------------------------------------------------------------------ set-up and cache
@dataclass(frozen=True, eq=False)
class _Setup:
    """What every evaluation shares (sent once to each worker)."""

    scenario: Scenario
    model: LatencyModel
    gamma: float
    drones: bool


def setup_hash(scenario: Scenario, latency_model: LatencyModel, gamma: float, drones: bool) -> str:
    """SHA-256 of everything an evaluation's J depends on except the set of hubs.

    :func:`~bimodal.results.scenario_fingerprint` (network, demand, prices, budget), and what
    :meth:`~bimodal.scenario.Scenario.with_hubs` takes from the scenario besides: node
    coordinates and their system, the first hub's limits and prices, payload shares, zones;
    the latency model's weights; gamma, drones, formulation and solver.
    """
    h = hashlib.sha256()
    h.update(RECORD_SCHEMA.encode())
    h.update(scenario_fingerprint(scenario).encode())
    ops = scenario.ops
    hb = ops.hubs
    xy = scenario.network.xy
    for a in (np.zeros((0, 2)) if xy is None else xy, ops.payload_share):
        arr = np.ascontiguousarray(a, dtype=float)
        h.update(str(arr.shape).encode() + arr.tobytes())
    first = [float(getattr(hb, f)[0]) for f in ("truck_fleet_trucks_h", "drone_fleet_parcels_h", "drone_range_km",
                                                 "drone_speed_km_h", "truck_cost_usd_h", "drone_cost_usd_h")]
    kind = latency_model.latency  # the planes charged (the paper's plane keeps its old key)
    weights = {n: [c.length_km, list(c.w)] + ([] if kind is LatencyKind.PAPER else [kind.value, c.planes_of(kind)])
               for n, c in sorted(latency_model.classes.items())}
    h.update(json.dumps([scenario.coord_system, scenario.coord_unit_km, repr(first), weights, repr(float(gamma)),
                         bool(drones), FORMULATION, SOLVER]).encode())
    for z in ops.zones:
        h.update(b"zone" + z.wkb)
    return h.hexdigest()


def _checksum(result: dict) -> str:
    return hashlib.sha256(json.dumps(result, sort_keys=True).encode()).hexdigest()


class _Cache:
    """One atomically written JSON record per evaluated set (see the module doc)."""

    def __init__(self, root: str | Path, setup: str):
        self.root = Path(root)
        self.setup = setup
        self.folder = self.root / "siting" / setup[:16]

    def path(self, hubs: Sequence[int]) -> Path:
        key = hashlib.sha256(f"{self.setup}|{','.join(map(str, hubs))}".encode()).hexdigest()[:40]
        return self.folder / f"{key}.json"

    def read(self, hubs: Sequence[int]) -> dict | None:
        """The cached result of this set, None if absent.

        Raises
        ------
        InputError
            The record is damaged or from another set-up (parameter ``cache_dir``).
        """
        p = self.path(hubs)
        if not p.is_file():
            return None
        hint = "delete it (or use another cache_dir) to solve the set again"
        try:
            doc = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise InputError(f"cache_dir: {p}: corrupt siting record ({err}); {hint}", parameter="cache_dir",
                             value=str(p)) from err
        ok = (isinstance(doc, dict) and doc.get("schema") == RECORD_SCHEMA and isinstance(doc.get("result"), dict)
              and doc.get("setup_hash") == self.setup and doc.get("hubs") == list(hubs)
              and doc.get("checksum") == _checksum(doc["result"]) and _valid_result(doc["result"]))
        if not ok:
            raise InputError(f"cache_dir: {p}: not a valid siting record of this set-up and set {list(hubs)}; {hint}",
                             parameter="cache_dir", value=str(p))
        return doc["result"]

    def write(self, hubs: Sequence[int], result: dict) -> None:
        write_record(self.path(hubs), self.setup, hubs, result)


def write_record(path: Path, setup: str, hubs: Sequence[int], result: dict) -> None:
    doc = {"schema": RECORD_SCHEMA, "setup_hash": setup, "hubs": list(hubs), "checksum": _checksum(result),
           "result": result}
    atomic_write_text(path, json.dumps(doc, sort_keys=True), parameter="cache_dir")


def _valid_result(r: dict) -> bool:
    if r.get("status") == "optimal":
        return isinstance(r.get("objective_h"), float) and isinstance(r.get("metrics"), dict)
    return r.get("status") == "infeasible" and isinstance(r.get("reason"), str)


# ------------------------------------------------------------------------------ one evaluation
def _evaluate(setup: _Setup, subset: tuple[int, ...]) -> dict:
    """Solve the scenario with its hubs at ``subset`` (node indices): the result record."""
    from .planner import plan

    t0 = time.perf_counter()
    sc = setup.scenario
    try:
        p = plan(sc.with_hubs(list(subset)), setup.model, gamma=setup.gamma, drones=setup.drones,
                 formulation=FORMULATION, solver=SOLVER)
    except InfeasibleError as err:
        return {"status": "infeasible", "objective_h": None, "metrics": None, "reason": str(err),
                "seconds": time.perf_counter() - t0}
    except SolverError as err:
        return {"status": "failed", "objective_h": None, "metrics": None, "reason": str(err),
                "seconds": time.perf_counter() - t0}
    return {"status": "optimal", "objective_h": float(p.metrics.objective_h), "metrics": p.metrics.to_dict(),
            "reason": None, "strategy": p.strategy, "seconds": time.perf_counter() - t0}


def _ids(scenario: Scenario, subset: Sequence[int]) -> list[int]:
    return [int(scenario.network.node_ids[v]) for v in subset]


def _evaluate_chunk(setup: _Setup, chunk: Sequence[tuple[int, ...]], cache: _Cache | None) -> list[dict]:
    """Evaluate a chunk of sets; store each finished one in ``cache`` at once (if given)."""
    out = []
    for s in chunk:
        r = _evaluate(setup, s)
        if cache is not None and r["status"] != "failed":
            cache.write(_ids(setup.scenario, s), r)
        out.append(r)
    return out


# worker-process state (set once per process by the pool initializer)
_WORKER: dict[str, Any] = {}


def _init_worker(setup: _Setup, cache: _Cache | None, parent_pid: int) -> None:
    """Pool initializer: keep the set-up, ignore Ctrl-C (the parent stops us), die with the parent."""
    die_with_parent(parent_pid)
    _WORKER["setup"], _WORKER["cache"] = setup, cache


def _worker_chunk(chunk: Sequence[tuple[int, ...]]) -> list[dict]:
    return _evaluate_chunk(_WORKER["setup"], chunk, _WORKER["cache"])


def _dask_chunk(setup: _Setup, chunk: Sequence[tuple[int, ...]]) -> list[dict]:
    # Dask workers may not share our disk: they return the records and we store them
    return _evaluate_chunk(setup, chunk, None)


# ------------------------------------------------------------------------------ running sets
def _chunks(todo: list, n_workers: int) -> list[list]:
    """Chunks of at most 16 sets, about four per worker: little IPC per QP, and a kill loses
    at most the chunks being solved (each set is cached as it finishes)."""
    size = max(1, min(16, math.ceil(len(todo) / (4 * n_workers))))
    return [todo[i:i + size] for i in range(0, len(todo), size)]


class _Runner:
    """Runs sets in this process, in a local process pool (kept for the whole search) or on Dask."""

    def __init__(self, setup: _Setup, workers: int, scheduler: Any, cache: _Cache | None):
        self.setup, self.workers, self.scheduler, self.cache = setup, workers, scheduler, cache
        self._pool: ProcessPoolExecutor | None = None
        self._client = None
        self._own_client = False
        self._setup_future = None
        self.start_method: str | None = None

    def run(self, todo: list[tuple[int, ...]]) -> Iterator[tuple[tuple[int, ...], dict]]:
        """Yield (set, record) as each set finishes (order not fixed)."""
        if not todo:
            return
        if self.scheduler is not None:
            yield from self._run_dask(todo)
        elif self.workers <= 1:
            for s in todo:
                yield s, _evaluate_chunk(self.setup, [s], self.cache)[0]
        else:
            yield from self._run_pool(todo)

    # -- local pool
    def start_pool(self) -> None:
        """Start the local worker processes (if any), before any thread of this search starts.

        Forked where the platform has ``fork`` and this process runs a single thread at this
        moment (a forked worker starts in milliseconds and has the package imported; with
        another thread running it could inherit a held lock); spawned otherwise (a fresh
        interpreter: about a second to import the package)."""
        if self._pool is not None or self.scheduler is not None or self.workers <= 1:
            return
        method = "fork" if "fork" in mp.get_all_start_methods() and threading.active_count() == 1 else "spawn"
        self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context(method),
                                         initializer=_init_worker, initargs=(self.setup, self.cache, os.getpid()))
        self.start_method = method
        if method == "fork":  # fork every worker now, while no other thread runs
            for f in [self._pool.submit(int, 0) for _ in range(self.workers)]:
                f.result()

    def _run_pool(self, todo):
        self.start_pool()
        chunks = iter(_chunks(todo, self.workers))
        running = {}

        def submit() -> None:
            c = next(chunks, None)
            if c is not None:
                running[self._pool.submit(_worker_chunk, c)] = c

        for _ in range(2 * self.workers):  # a bounded queue in flight
            submit()
        while running:
            finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for fut in finished:
                chunk = running.pop(fut)
                try:
                    recs = fut.result()
                except BrokenProcessPool as err:
                    raise BimodalError("a siting worker process died (killed, or out of memory); finished sets are "
                                       "cached with cache_dir: rerun to resume") from err
                yield from zip(chunk, recs)
                submit()

    # -- Dask
    def _connect(self):
        self._client, self._own_client = connect_dask(self.scheduler)
        self._setup_future = self._client.scatter(self.setup, broadcast=True, hash=False)

    def _run_dask(self, todo):
        from distributed import as_completed

        if self._client is None:
            self._connect()
        n_workers = max(1, len(self._client.scheduler_info().get("workers", {})))
        futs = {self._client.submit(_dask_chunk, self._setup_future, c, pure=False): c
                for c in _chunks(todo, n_workers)}
        for f in as_completed(list(futs)):
            chunk = futs[f]
            try:
                recs = f.result()
            except BimodalError:
                raise
            except Exception as err:  # a lost worker, a task error: say where, keep the cache
                raise BimodalError(f"scheduler: a Dask task failed ({type(err).__name__}: {err}); finished sets are "
                                   "cached with cache_dir: rerun to resume", parameter="scheduler") from err
            for s, r in zip(chunk, recs):
                if self.cache is not None and r["status"] != "failed":
                    self.cache.write(_ids(self.setup.scenario, s), r)
                yield s, r

    def close(self, *, failed: bool = False) -> None:
        if self._pool is not None:
            if failed:
                stop_pool(self._pool)
            else:
                self._pool.shutdown(wait=True)
            self._pool = None
        if self._client is not None and self._own_client:
            self._client.close()
        self._client = None


class _Bar:
    """A rich progress bar of the sets evaluated (its total grows as the heuristic goes on)."""

    def __init__(self, enabled: bool):
        self.prog = None
        if enabled:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self.prog = Progress(TextColumn("[bold]site"), TextColumn("{task.description}"), BarColumn(),
                                 MofNCompleteColumn(), TimeElapsedColumn(), console=Console(stderr=True),
                                 transient=False)
            self.prog.start()
            self.task = self.prog.add_task("", total=0)

    def add(self, n: int, phase: str) -> None:
        if self.prog is not None:
            t = self.prog.tasks[0]
            self.prog.update(self.task, total=(t.total or 0) + n, description=phase)

    def advance(self, n: int = 1) -> None:
        if self.prog is not None:
            self.prog.advance(self.task, n)

    def stop(self) -> None:
        if self.prog is not None:
            self.prog.stop()


# ------------------------------------------------------------------------------ the search
class _Search:
    """The evaluations of one search: memo (each set solved once), cache, runner, progress."""

    def __init__(self, setup: _Setup, runner: _Runner, cache: _Cache | None, bar: _Bar):
        self.setup, self.runner, self.cache, self.bar = setup, runner, cache, bar
        self.memo: dict[tuple[int, ...], Evaluation] = {}
        self.n_qps = 0
        self.n_cached = 0

    def _record(self, s: tuple[int, ...], r: dict, cached: bool, phase: str) -> Evaluation:
        ok = r["status"] == "optimal"
        e = Evaluation(hubs=tuple(_ids(self.setup.scenario, s)), status=r["status"],
                       objective_min=r["objective_h"] * MIN_PER_H if ok else math.inf, reason=r.get("reason"),
                       metrics=Metrics(**r["metrics"]) if ok else None, phase=phase, cached=cached,
                       seconds=float(r.get("seconds", 0.0)))
        self.memo[s] = e
        return e

    def evaluate(self, subsets: Sequence[tuple[int, ...]], phase: str,
                 label: str | None = None) -> dict[tuple[int, ...], Evaluation]:
        """Every set's evaluation (from the memo, the cache, or solved now in parallel); sets
        new to the search are recorded in the order given (not the order they finish in)."""
        subsets = list(dict.fromkeys(tuple(sorted(s)) for s in subsets))
        self.bar.add(len(subsets), label or phase)
        new: dict[tuple[int, ...], tuple[dict, bool]] = {}
        todo = []
        for s in subsets:
            if s in self.memo:
                self.bar.advance()
                continue
            r = self.cache.read(_ids(self.setup.scenario, s)) if self.cache is not None else None
            if r is not None:
                new[s] = (r, True)
                self.n_cached += 1
                self.bar.advance()
            else:
                todo.append(s)
        for s, r in self.runner.run(todo):
            new[s] = (r, False)
            self.n_qps += 1
            self.bar.advance()
        for s in subsets:
            if s in new:
                self._record(s, *new[s], phase)
        return {s: self.memo[s] for s in subsets}

    @staticmethod
    def best(evals: dict[tuple[int, ...], Evaluation]) -> tuple[int, ...]:
        """The set with the least J; ties (and all-infeasible batches) by node indices."""
        return min(evals, key=lambda s: (evals[s].objective_min, s))

    def exhaustive(self, cand: np.ndarray, k: int) -> tuple[int, ...]:
        return self.best(self.evaluate(list(itertools.combinations(cand.tolist(), k)), "exhaustive"))

    def greedy(self, cand: np.ndarray, k: int) -> tuple[int, ...]:
        chosen: tuple[int, ...] = ()
        for i in range(k):
            batch = [tuple(sorted(chosen + (c,))) for c in cand.tolist() if c not in chosen]
            chosen = self.best(self.evaluate(batch, "greedy", f"greedy {i + 1}/{k}"))
        return chosen

    def swaps(self, cand: np.ndarray, start: tuple[int, ...]) -> tuple[tuple[int, ...], int]:
        cur, n = start, 0
        while True:
            inside = set(cur)
            batch = [tuple(sorted((inside - {a}) | {b})) for a in cur for b in cand.tolist() if b not in inside]
            if not batch:
                return cur, n
            evals = self.evaluate(batch, "swaps", f"swaps, round {n + 1}")
            new = self.best(evals)
            j_cur, j_new = self.memo[cur].objective_min, evals[new].objective_min
            if math.isfinite(j_cur):
                better = j_new < j_cur - SWAP_RTOL * abs(j_cur)
            else:  # from an infeasible set, any feasible one is better
                better = math.isfinite(j_new)
            if not better:
                return cur, n
            cur, n = new, n + 1


def site_hubs(
    scenario: Scenario,
    latency_model: LatencyModel,
    *,
    k: int,
    candidates: str | Iterable[int],
    gamma: float,
    drones: bool = True,
    exhaustive_limit: int = 5000,
    workers: int | None = None,
    scheduler: str | Any | None = None,
    cache_dir: str | Path | None = None,
    progress: bool | None = None,
) -> SitingResult:
    """The best set of ``k`` hubs among ``candidates`` at ``gamma`` (SPEC section 8; see the module doc).

    Parameters
    ----------
    scenario
        The scenario; its own hubs are replaced (every new hub takes its first hub's limits
        and prices). Needs node coordinates (drone distances from the new hubs).
    latency_model
        The latency model.
    k
        Number of hubs, 1 <= k <= number of candidates.
    candidates
        Node indices (through nodes, distinct), or ``"all-through"``: every through node.
        Zone centroids are never candidates.
    gamma
        Weight of parcel latency in J, in [0, 1].
    drones
        With drones (default) or trucks only.
    exhaustive_limit
        Exhaustive search when C(len(candidates), k) <= this, else greedy+swaps (0: always
        the heuristic).
    workers
        Local processes solving the sets (1: this process; default: ``os.cpu_count()``).
        Ignored with ``scheduler``.
    scheduler
        A Dask scheduler address (``tcp://host:port``) or a ``distributed.Client``: the sets
        are solved on its workers (the same J as locally).
    cache_dir
        Folder of the per-set cache (resume); None: no cache.
    progress
        Show a progress bar on stderr (default: when stderr is a terminal).

    Raises
    ------
    InputError
        Bad arguments (the messages name the parameter), a scenario without coordinates,
        an unwritable ``cache_dir`` or a bad record in it.
    InfeasibleError
        No evaluated k-set is feasible (the message gives one set's reason).
    SolverError
        No evaluated k-set could be solved and some failed.
    """
    t0 = time.perf_counter()
    cand = _candidate_indices(scenario, candidates)
    _check_arguments(k, int(cand.size), gamma, drones, exhaustive_limit, workers)
    k, gamma, drones, exhaustive_limit = int(k), float(gamma), bool(drones), int(exhaustive_limit)
    if scenario.network.xy is None:
        raise InputError(f"scenario {scenario.name!r}: siting hubs needs node coordinates (drone distances from "
                         "every candidate)", parameter="scenario")
    n_workers = (os.cpu_count() or 1) if workers is None else int(workers)
    cache = None
    if cache_dir is not None:
        check_writable_dir(cache_dir, parameter="cache_dir")
        cache = _Cache(cache_dir, setup_hash(scenario, latency_model, gamma, drones))
    setup = _Setup(scenario, latency_model, gamma, drones)
    n_subsets = math.comb(int(cand.size), k)
    runner = _Runner(setup, n_workers, scheduler, cache)
    greedy = greedy_j = None
    n_swaps = 0
    failed = True
    bar = _Bar(False)
    try:
        runner.start_pool()
        bar = _Bar(sys.stderr.isatty() if progress is None else bool(progress))
        search = _Search(setup, runner, cache, bar)
        if n_subsets <= exhaustive_limit:
            method = "exhaustive"
            best = search.exhaustive(cand, k)
        else:
            method = "greedy+swaps"
            greedy = search.greedy(cand, k)
            greedy_j = search.memo[greedy].objective_min
            best, n_swaps = search.swaps(cand, greedy)
        failed = False
    finally:
        bar.stop()
        runner.close(failed=failed)
    ev = search.memo[best]
    if not ev.feasible:
        ks = [e for e in search.memo.values() if len(e.hubs) == k]
        bad = [e for e in ks if e.status == "failed"]
        if bad:
            raise SolverError(f"no {k}-hub set could be solved: {len(bad)} of {len(ks)} evaluated sets failed "
                              f"(e.g. hubs {list(bad[0].hubs)}: {bad[0].reason}), the others are infeasible")
        raise InfeasibleError(f"every one of the {len(ks)} evaluated {k}-hub sets is infeasible (e.g. hubs "
                              f"{list(ev.hubs)}: {ev.reason})")
    return SitingResult(
        method=method, k=k, gamma=gamma, drones=drones, candidates=tuple(_ids(scenario, cand.tolist())),
        n_subsets=n_subsets, exhaustive_limit=exhaustive_limit, best=ev.hubs, best_objective_min=ev.objective_min,
        best_metrics=ev.metrics, greedy=None if greedy is None else tuple(_ids(scenario, greedy)),
        greedy_objective_min=greedy_j, n_swaps=n_swaps, evaluations=tuple(search.memo.values()),
        n_qps=search.n_qps, n_cached=search.n_cached, wall_s=time.perf_counter() - t0,
        workers=None if scheduler is not None else n_workers,
        scheduler=None if scheduler is None else str(getattr(scheduler, "scheduler_address", scheduler))[:120],
        scenario=scenario, latency_model=latency_model,
    )
