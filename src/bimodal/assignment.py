"""Nominal flows from demand: user-equilibrium traffic assignment of a trip table.

A network without best-known flows (most TNTP networks, every OpenStreetMap or GMNS
network) can still be planned on if its origin-destination demand is known: the nominal
flows are then the *user-equilibrium* link flows of that demand under the network's own
link performance functions (TNTP's BPR: ``t = t0 (1 + b (v / c) ** power)``).

The assignment is done by AequilibraE (the maintained Python assignment library; its
biconjugate Frank-Wolfe, ``bfw``) on in-memory objects only -- no AequilibraE project
database is made. The result is cached under the user cache folder by a SHA-256 of every
input (links, performance functions, trips, algorithm, target gap, AequilibraE version),
written atomically (:mod:`bimodal.fileio`), so a scenario loads in milliseconds the second
time and gives bit-identical flows (the assignment runs on one thread: deterministic).

Readers for the two trip-table formats are here too: TNTP ``_trips.tntp``
(:func:`read_trips_tntp`) and an OD CSV with columns ``origin,destination,trips``
(:func:`read_trips_csv`); :func:`read_trips` picks by file name.
"""

from __future__ import annotations

import csv
import hashlib
import io
import logging
import os
import re
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._arrays import unique
from .errors import InputError
from .fileio import atomic_write_bytes

__all__ = [
    "TripTable",
    "Assignment",
    "read_trips",
    "read_trips_tntp",
    "read_trips_csv",
    "user_equilibrium",
    "DEFAULT_RELATIVE_GAP",
    "CACHE_SCHEMA",
]

#: The default target relative gap: Sioux Falls' best-known flows are then reproduced
#: within 0.6 % on every link (tests/test_assignment.py).
DEFAULT_RELATIVE_GAP = 1e-4
DEFAULT_MAX_ITERATIONS = 10_000
CACHE_SCHEMA = "bimodal.assignment/1"
#: Zero free-flow times (centroid connectors) are raised to this many hours (AequilibraE
#: refuses zero costs); it changes no path's cost by more than 1e-9 h per link.
MIN_FREE_FLOW_TIME = 1e-9


@dataclass(frozen=True, eq=False)
class TripTable:
    """Origin-destination demand: one entry per pair with trips > 0.

    Attributes
    ----------
    origin, destination
        Node numbers (the network's own numbering), int64.
    trips
        Trips per entry, vehicles per the table's period (as the capacities).
    source
        The file read (for messages and provenance).
    by_zone
        ``origin``/``destination`` are zone ids (a GMNS ``demand.csv``), not node numbers;
        :func:`bimodal.gmns.trips_to_nodes` maps them to the zones' nodes.
    """

    origin: np.ndarray
    destination: np.ndarray
    trips: np.ndarray
    source: str = ""
    by_zone: bool = False

    def __post_init__(self) -> None:
        o = np.array(self.origin, dtype=np.int64)
        d = np.array(self.destination, dtype=np.int64)
        t = np.array(self.trips, dtype=np.float64)
        if not (o.shape == d.shape == t.shape and o.ndim == 1):
            raise InputError(f"{self.source or 'trip table'}: origin, destination and trips must be 1-d arrays "
                             f"of one length (got {o.shape}, {d.shape}, {t.shape})")
        if not np.all(np.isfinite(t)) or np.any(t < 0):
            raise InputError(f"{self.source or 'trip table'}: trips must be finite and >= 0")
        for nm, a in (("origin", o), ("destination", d), ("trips", t)):
            a.setflags(write=False)
            object.__setattr__(self, nm, a)

    @property
    def total(self) -> float:
        """Total trips."""
        return float(self.trips.sum())

    @property
    def zones(self) -> np.ndarray:
        """Node numbers that are an origin or a destination, sorted."""
        return unique(np.concatenate([self.origin, self.destination]))


@dataclass(frozen=True, eq=False)
class Assignment:
    """A user-equilibrium assignment.

    Attributes
    ----------
    flow
        Link flows, vehicles per the trip table's period, aligned with the links given.
    cost
        Congested link travel times at those flows (the free-flow time's unit).
    relative_gap
        The relative gap reached.
    target_gap
        The relative gap asked for.
    iterations
        Iterations run.
    seconds
        Wall time of the AequilibraE run (for a cached result: the original run's).
    method
        ``"aequilibrae <version> bfw"``.
    cached
        True if read from the cache (``seconds`` is then the original run's).
    key
        The cache key (SHA-256 of the inputs).
    """

    flow: np.ndarray
    cost: np.ndarray
    relative_gap: float
    target_gap: float
    iterations: int
    seconds: float
    method: str
    cached: bool = False
    key: str = ""

    @property
    def converged(self) -> bool:
        return bool(self.relative_gap <= self.target_gap)

    def describe(self) -> str:
        """One line: how the flows were made and how close to equilibrium they are (the same
        whether computed or read from the cache: it goes into the scenario's assumptions)."""
        return (f"user equilibrium by {self.method}: relative gap {self.relative_gap:.2e} "
                f"({'target' if self.converged else 'NOT reaching the target'} {self.target_gap:g}) "
                f"after {self.iterations} iterations")


# ---------------------------------------------------------------------- readers
_ORIGIN_RE = re.compile(r"^origin\s+(\S+)\s*$", re.IGNORECASE)
_ENTRY_RE = re.compile(r"^\s*([^:;\s]+)\s*:\s*([^:;\s]+)\s*$")
_META_RE = re.compile(r"^\s*<([^<>]+)>(.*)$")


def read_trips(path: str | os.PathLike[str]) -> TripTable:
    """A trip table: ``.csv`` by :func:`read_trips_csv`, anything else as TNTP."""
    p = Path(path)
    return read_trips_csv(p) if p.suffix.lower() == ".csv" else read_trips_tntp(p)


def _lines(p: Path) -> list[str]:
    try:
        data = p.read_bytes()
    except OSError as err:
        raise InputError(f"{p}: cannot read trip table ({err.strerror or err})") from err
    try:
        return data.decode("utf-8-sig").splitlines()
    except UnicodeDecodeError:
        return data.decode("latin-1").splitlines()


def read_trips_tntp(path: str | os.PathLike[str]) -> TripTable:
    """Read a TNTP trip table (``_trips.tntp``).

    Metadata ``<NAME> value`` lines up to ``<END OF METADATA>`` (``<NUMBER OF ZONES>``
    required); then ``Origin k`` lines, each followed by ``destination : trips;`` entries
    (several per line, tabs or spaces, the last ``;`` optional); ``~`` starts a comment.
    Zero entries and origin = destination are dropped.

    Raises
    ------
    InputError
        ``"<file>:<line>: ..."`` for a missing ``<NUMBER OF ZONES>``, an entry before the
        first ``Origin`` line or not of the form ``zone : number``, a negative number, a
        zone outside ``1..<NUMBER OF ZONES>``, or a pair listed twice.
    """
    p = Path(path)
    where = str(p)
    lines = _lines(p)
    meta: dict[str, str] = {}
    body = None
    for i, raw in enumerate(lines):
        s = raw.strip()
        if not s or s.startswith("~"):
            continue
        m = _META_RE.match(s)
        if m is None:
            raise InputError(f"{where}:{i + 1}: {s[:40]!r} is not a metadata line "
                             "(expected '<NAME> value' lines up to <END OF METADATA>)")
        key = m.group(1).strip().upper()
        if key == "END OF METADATA":
            body = i + 1
            break
        meta[key] = m.group(2).strip()
    if body is None:
        raise InputError(f"{where}:{len(lines)}: missing <END OF METADATA> (expected it after the metadata lines)")
    try:
        n_zones = int(meta["NUMBER OF ZONES"].replace(";", " ").split()[0])
    except KeyError as err:
        raise InputError(f"{where}:{body}: missing <NUMBER OF ZONES> metadata") from err
    except (ValueError, IndexError) as err:
        raise InputError(f"{where}: <NUMBER OF ZONES> {meta['NUMBER OF ZONES']!r} is not an integer") from err
    fast = _trips_fast(lines[body:], n_zones)
    if fast is not None:
        o, d, t = fast
        return _table(where, o, d, t, [0] * o.size) if not _has_duplicates(o, d) else \
            _trips_slow(where, lines, body, n_zones)
    return _trips_slow(where, lines, body, n_zones)


def _has_duplicates(o: np.ndarray, d: np.ndarray) -> bool:
    if not o.size:
        return False
    key = np.sort(o * (int(max(o.max(), d.max())) + 1) + d)
    return bool(np.any(key[1:] == key[:-1]))


def _trips_fast(lines: list[str], n_zones: int):
    """The whole body split into words and checked with numpy ("Origin k", then "d : v"
    triples); None if anything is irregular (the line-by-line reader then finds and names it)."""
    text = "\n".join(ln for ln in lines if not ln.lstrip().startswith("~"))
    words = np.array(text.replace(";", " ").replace(":", " : ").split())
    if not words.size:
        return None
    is_origin = (words == "Origin") | (words == "origin") | (words == "ORIGIN")  # other spellings: slow path
    starts = np.flatnonzero(is_origin)
    if not starts.size or starts[0] != 0:
        return None
    ends = np.append(starts[1:], words.size)
    n_entries = (ends - starts - 2) / 3  # "Origin k" then "d : v" triples
    if np.any(n_entries != np.floor(n_entries)) or np.any(n_entries < 0):
        return None
    n_entries = n_entries.astype(np.int64)
    body = np.ones(words.size, dtype=bool)
    body[starts] = body[starts + 1] = False
    triples = words[body].reshape(-1, 3) if body.any() else np.zeros((0, 3), dtype=words.dtype)
    if triples.shape[0] != n_entries.sum() or np.any(triples[:, 1] != ":"):
        return None
    try:
        origins = words[starts + 1].astype(np.int64)
        d = triples[:, 0].astype(np.int64)
        t = triples[:, 2].astype(np.float64)
    except ValueError:
        return None
    o = np.repeat(origins, n_entries)
    if not (np.all(np.isfinite(t)) and np.all(t >= 0) and np.all((origins >= 1) & (origins <= n_zones))
            and np.all((d >= 1) & (d <= n_zones))):
        return None
    return o, d, t


def _trips_slow(where: str, lines: list[str], body: int, n_zones: int) -> TripTable:
    orig: list[int] = []
    dest: list[int] = []
    vals: list[float] = []
    at: list[int] = []
    origin: int | None = None
    for i in range(body, len(lines)):
        s = lines[i].strip()
        if not s or s.startswith("~"):
            continue
        m = _ORIGIN_RE.match(s)
        if m is not None:
            try:
                origin = int(m.group(1))
            except ValueError as err:
                raise InputError(f"{where}:{i + 1}: origin {m.group(1)!r} is not an integer "
                                 "(expected 'Origin <zone>')") from err
            if not 1 <= origin <= n_zones:
                raise InputError(f"{where}:{i + 1}: origin {origin} outside zones 1..{n_zones}")
            continue
        if origin is None:
            raise InputError(f"{where}:{i + 1}: {s[:40]!r} before the first 'Origin' line "
                             "(expected 'Origin <zone>' then 'destination : trips;' entries)")
        for part in s.split(";"):
            if not part.strip():
                continue
            e = _ENTRY_RE.match(part)
            try:
                d, v = (int(e.group(1)), float(e.group(2))) if e is not None else (None, None)
            except ValueError:
                d = v = None
            if d is None or not np.isfinite(v) or v < 0:
                raise InputError(f"{where}:{i + 1}: entry {part.strip()[:40]!r} of origin {origin} "
                                 "(expected 'destination : trips' with trips a number >= 0)")
            if not 1 <= d <= n_zones:
                raise InputError(f"{where}:{i + 1}: destination {d} outside zones 1..{n_zones}")
            orig.append(origin)
            dest.append(d)
            vals.append(v)
            at.append(i + 1)
    return _table(where, np.asarray(orig, np.int64), np.asarray(dest, np.int64), np.asarray(vals, float), at)


def read_trips_csv(path: str | os.PathLike[str]) -> TripTable:
    """Read an OD CSV: columns ``origin,destination,trips`` (node numbers), or a GMNS
    ``demand.csv``: ``o_zone_id,d_zone_id,volume`` (zone ids: ``by_zone``); other columns
    are ignored.

    Raises
    ------
    InputError
        Missing columns, a value that is not a number (line named), negative trips, a
        pair listed twice.
    """
    p = Path(path)
    text = "\n".join(_lines(p))
    reader = csv.DictReader(io.StringIO(text))
    have = {f.strip() for f in reader.fieldnames or ()}
    gmns = {"o_zone_id", "d_zone_id", "volume"} <= have and not {"origin", "destination", "trips"} <= have
    if not ({"origin", "destination", "trips"} <= have or gmns):
        raise InputError(f"{p}: expected a CSV with columns origin,destination,trips (node numbers) or "
                         f"o_zone_id,d_zone_id,volume (GMNS zones) (got {reader.fieldnames})")
    ko, kd, kt = ("o_zone_id", "d_zone_id", "volume") if gmns else ("origin", "destination", "trips")
    orig, dest, vals, at = [], [], [], []
    for i, row in enumerate(reader):
        row = {k.strip(): v for k, v in row.items() if k is not None}
        try:
            o, d, v = int(row[ko]), int(row[kd]), float(row[kt])
        except (TypeError, ValueError) as err:
            raise InputError(f"{p}:{i + 2}: {ko} {row.get(ko)!r} {kd} {row.get(kd)!r} {kt} {row.get(kt)!r} "
                             f"(expected two {'zone ids' if gmns else 'node numbers'} and a number)") from err
        if not np.isfinite(v) or v < 0:
            raise InputError(f"{p}:{i + 2}: trips {v!r} (expected a number >= 0)")
        orig.append(o)
        dest.append(d)
        vals.append(v)
        at.append(i + 2)
    t = _table(str(p), np.asarray(orig, np.int64), np.asarray(dest, np.int64), np.asarray(vals, float), at)
    return TripTable(t.origin, t.destination, t.trips, source=t.source, by_zone=gmns)


def _table(where: str, o: np.ndarray, d: np.ndarray, t: np.ndarray, at: list[int]) -> TripTable:
    if o.size:
        base = int(max(o.max(), d.max())) + 1
        key = o * base + d
        order = np.argsort(key, kind="stable")
        dup = np.flatnonzero(key[order][1:] == key[order][:-1])
        if dup.size:
            j = int(order[dup[0] + 1])
            raise InputError(f"{where}:{at[j]}: origin {o[j]} destination {d[j]} listed twice "
                             "(expected each pair once)")
    keep = (t > 0) & (o != d)
    if not keep.any():
        raise InputError(f"{where}: no trips (every entry is 0 or from a zone to itself)")
    return TripTable(origin=o[keep], destination=d[keep], trips=t[keep], source=where)


# ---------------------------------------------------------------------- assignment
def _aequilibrae_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("aequilibrae")
    except PackageNotFoundError as err:
        raise InputError("nominal flows by user equilibrium need AequilibraE: pip install aequilibrae") from err


def _cache_dir(cache_dir: str | os.PathLike[str] | None) -> Path:
    if cache_dir is not None:
        root = Path(cache_dir)
    elif os.environ.get("BIMODAL_CACHE"):
        root = Path(os.environ["BIMODAL_CACHE"])
    else:
        import platformdirs

        root = Path(platformdirs.user_cache_dir("bimodal"))
    return root.expanduser() / "assignments"


def _key(parts: dict[str, np.ndarray], settings: list) -> str:
    h = hashlib.sha256(CACHE_SCHEMA.encode())
    h.update(repr(settings).encode())
    for name in sorted(parts):
        a = np.ascontiguousarray(parts[name])
        h.update(f"{name}:{a.dtype}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def user_equilibrium(
    tail: np.ndarray,
    head: np.ndarray,
    free_flow_time: np.ndarray,
    capacity: np.ndarray,
    b: np.ndarray,
    power: np.ndarray,
    trips: TripTable,
    *,
    block_through_zones: bool = False,
    zones: np.ndarray | None = None,
    relative_gap: float = DEFAULT_RELATIVE_GAP,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    cache: bool = True,
    cache_dir: str | os.PathLike[str] | None = None,
) -> Assignment:
    """User-equilibrium link flows of ``trips`` under BPR link performance functions.

    Parameters
    ----------
    tail, head
        Link end points as node numbers (the trip table's numbering); parallel links are
        kept as distinct links.
    free_flow_time, capacity, b, power
        Per link: ``t = free_flow_time * (1 + b * (flow / capacity) ** power)``, capacity
        per the trip table's period.
    trips
        The demand.
    block_through_zones
        Traffic may not pass through a zone: TNTP's ``<FIRST THRU NODE>`` > 1.
    zones
        Node numbers of every zone (default: the trip table's origins and destinations);
        give them all, so that a zone without trips is not passed through either.
    relative_gap
        Target relative gap (AequilibraE's: total cost over shortest-path cost, minus 1).
    max_iterations
        At most this many iterations; if the gap is not reached a warning says so and the
        result says how far it got.
    cache, cache_dir
        Read/write the cache (default folder: ``BIMODAL_CACHE``, else the user cache).

    Raises
    ------
    InputError
        Inconsistent arrays, a link with capacity <= 0 or free-flow time < 0, a trip-table
        zone that is no link end, no AequilibraE.
    """
    tail = np.asarray(tail, dtype=np.int64)
    head = np.asarray(head, dtype=np.int64)
    m = tail.size
    arrays = {nm: np.asarray(a, dtype=np.float64) for nm, a in
              (("free_flow_time", free_flow_time), ("capacity", capacity), ("b", b), ("power", power))}
    for nm, a in [("head", head), *arrays.items()]:
        if a.shape != (m,):
            raise InputError(f"user_equilibrium: {nm} has shape {a.shape}, expected ({m},)")
    if np.any(~np.isfinite(arrays["capacity"])) or np.any(arrays["capacity"] <= 0):
        j = int(np.flatnonzero(~(arrays["capacity"] > 0))[0])
        raise InputError(f"user_equilibrium: link {tail[j]}->{head[j]} has capacity {float(arrays['capacity'][j])!r}, "
                         "expected > 0 for its performance function")
    if np.any(~np.isfinite(arrays["free_flow_time"])) or np.any(arrays["free_flow_time"] < 0):
        j = int(np.flatnonzero(~(arrays["free_flow_time"] >= 0))[0])
        raise InputError(f"user_equilibrium: link {tail[j]}->{head[j]} has free-flow time "
                         f"{float(arrays['free_flow_time'][j])!r}, expected >= 0")
    # A link with b = 0 has a constant time whatever its power (Winnipeg's connectors have
    # power 0): AequilibraE wants power >= 1, which then changes nothing.
    arrays["power"] = np.where(arrays["b"] == 0, np.maximum(arrays["power"], 1.0), arrays["power"])
    bad = np.flatnonzero(~(arrays["power"] >= 1) | ~(arrays["b"] >= 0))
    if bad.size:
        j = int(bad[0])
        raise InputError(f"user_equilibrium: link {tail[j]}->{head[j]} has b {float(arrays['b'][j])!r} and power "
                         f"{float(arrays['power'][j])!r}; expected b >= 0 and power >= 1 (AequilibraE's BPR)")
    nodes = unique(np.concatenate([tail, head]))
    zones = trips.zones if zones is None else np.union1d(trips.zones, np.asarray(zones, dtype=np.int64))
    missing = zones[~np.isin(zones, nodes)]
    if missing.size:
        z = int(missing[0])
        rows = np.flatnonzero((trips.origin == z) | (trips.destination == z))
        pair = (f" (origin {int(trips.origin[rows[0]])} destination {int(trips.destination[rows[0]])}: "
                f"{float(trips.trips[rows[0]]):g} trips)") if rows.size else ""  # (else a zone given by `zones`)
        raise InputError(f"{trips.source or 'trip table'}: zone {z}{pair} is not a node of the network"
                         + (f" (and {missing.size - 1} more)" if missing.size > 1 else ""))
    if not (relative_gap > 0):
        raise InputError(f"relative_gap is {relative_gap!r}, expected a number > 0", parameter="relative_gap")
    version = _aequilibrae_version()
    settings = [version, "bfw", float(relative_gap), int(max_iterations), bool(block_through_zones)]
    key = _key({"tail": tail, "head": head, **arrays, "origin": trips.origin, "destination": trips.destination,
                "trips": trips.trips, "zones": zones}, settings)
    path = _cache_dir(cache_dir) / f"{key}.npz"
    if cache and path.is_file():
        try:
            with np.load(path) as z:
                flow, cost = z["flow"], z["cost"]
                if flow.shape == (m,) and cost.shape == (m,):
                    return Assignment(flow=flow, cost=cost, relative_gap=float(z["gap"]),
                                      target_gap=float(relative_gap), iterations=int(z["iterations"]),
                                      seconds=float(z["seconds"]), method=f"aequilibrae {version} bfw",
                                      cached=True, key=key)
        except (OSError, ValueError, KeyError):
            pass  # a damaged cache entry: computed again and replaced
    res = _run_aequilibrae(tail, head, arrays, trips, zones, block_through_zones, relative_gap, max_iterations)
    flow, cost, gap, iters, secs = res
    out = Assignment(flow=flow, cost=cost, relative_gap=gap, target_gap=float(relative_gap), iterations=iters,
                     seconds=secs, method=f"aequilibrae {version} bfw", cached=False, key=key)
    if not out.converged:
        warnings.warn(f"{trips.source or 'trip table'}: {out.describe()}; raise max_iterations", UserWarning,
                      stacklevel=2)
    if cache:
        buf = io.BytesIO()
        np.savez(buf, flow=flow, cost=cost, gap=gap, iterations=iters, seconds=secs)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(path, buf.getvalue(), parameter="cache_dir")
        except (OSError, InputError) as err:  # a read-only cache folder costs time, not correctness
            warnings.warn(f"{path.parent}: assignment not cached ({err})", UserWarning, stacklevel=2)
    return out


def _run_aequilibrae(tail, head, arrays, trips: TripTable, zones: np.ndarray, block: bool, gap: float,
                     max_iter: int):
    os.environ.setdefault("AEQ_SHOW_PROGRESS", "FALSE")  # no tqdm bars (read when AequilibraE is imported)
    # AequilibraE's OpenMP loops spin while they wait; on a busy machine (more runnable
    # threads than cores) that made Sioux Falls 18x slower (9 s instead of 0.5 s for 60
    # iterations). Passive waiting, unless the user chose otherwise; it is read when the
    # OpenMP runtime starts, i.e. on the first AequilibraE import.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import pandas as pd
    from aequilibrae.matrix import AequilibraeMatrix
    from aequilibrae.paths import Graph, TrafficAssignment, TrafficClass
    from aequilibrae.utils import python_signal

    python_signal.show_status = False
    m = tail.size
    # AequilibraE numbers nodes from 1; the network's numbers may be anything: renumber,
    # zones first (AequilibraE's centroids are 1..k of its own matrix index).
    nodes = unique(np.concatenate([tail, head, zones]))
    others = nodes[~np.isin(nodes, zones)]
    order = np.concatenate([zones, others])
    new_id = {int(v): i + 1 for i, v in enumerate(order)}
    a = np.fromiter((new_id[int(v)] for v in tail), np.int64, m)
    bnode = np.fromiter((new_id[int(v)] for v in head), np.int64, m)
    fft = np.maximum(arrays["free_flow_time"], MIN_FREE_FLOW_TIME)
    df = pd.DataFrame({"link_id": np.arange(1, m + 1, dtype=np.int64), "a_node": a, "b_node": bnode,
                       "direction": np.ones(m, np.int8), "free_flow_time": fft, "capacity": arrays["capacity"],
                       "b": arrays["b"], "power": arrays["power"]})
    k = zones.size
    g = Graph()
    g.network = df
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        g.prepare_graph(np.arange(1, k + 1, dtype=np.int64), remove_dead_ends=False)
    g.set_graph("free_flow_time")
    g.set_skimming([])
    g.set_blocked_centroid_flows(bool(block))
    zi = np.searchsorted(zones, trips.origin)
    zj = np.searchsorted(zones, trips.destination)
    od = np.zeros((k, k))
    np.add.at(od, (zi, zj), trips.trips)
    mat = AequilibraeMatrix()
    mat.create_empty(zones=k, matrix_names=["trips"], memory_only=True)
    mat.index[:] = np.arange(1, k + 1)
    mat.matrices[:, :, 0] = od
    mat.computational_view(["trips"])
    ta = TrafficAssignment()
    ta.set_classes([TrafficClass("car", g, mat)])
    ta.set_vdf("BPR")
    ta.set_vdf_parameters({"alpha": "b", "beta": "power"})
    ta.set_capacity_field("capacity")
    ta.set_time_field("free_flow_time")
    ta.set_algorithm("bfw")
    ta.max_iter = int(max_iter)
    ta.rgap_target = float(gap)
    ta.set_cores(1)  # deterministic sums: the same flows, bit for bit, on every run
    t0 = time.perf_counter()
    log = logging.getLogger("aequilibrae")  # its DEBUG/INFO lines per iteration: only warnings pass
    level = log.level
    log.setLevel(logging.WARNING)
    try:
        with warnings.catch_warnings():  # AequilibraE's own pandas deprecations are not the user's business
            warnings.simplefilter("ignore", FutureWarning)
            warnings.simplefilter("ignore", DeprecationWarning)
            ta.execute()
    finally:
        log.setLevel(level)
    secs = time.perf_counter() - t0
    res = ta.results()
    flow = res["trips_ab"].reindex(np.arange(1, m + 1)).to_numpy(dtype=float)
    cost = res["Congested_Time_AB"].reindex(np.arange(1, m + 1)).to_numpy(dtype=float)
    flow = np.nan_to_num(flow, nan=0.0)  # links AequilibraE dropped (unreachable) carry nothing
    cost = np.where(np.isnan(cost), fft, cost)
    return flow, cost, float(ta.assignment.rgap), int(ta.assignment.iter), secs
