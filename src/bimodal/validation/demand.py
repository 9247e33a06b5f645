"""Background traffic and the plan's trucks (SPEC section 10).

Background (the nominal flows f0, all cars):

* candidate routes of at least two edges: the free-flow shortest route between every
  ordered node pair (scipy.sparse.csgraph), and every two-edge turn a -> b -> c with
  c != a; zone centroids (nodes that are not ``through``) are never passed through;
  single-edge candidates are never offered (they would let the sampler avoid every
  junction);
* ``routeSampler.py --optimize full`` matches the one-hour edge counts round(f0_e) with
  them (:func:`sample_background`); the result is a rate per route (veh/h) and the
  sampled count per edge with its GEH;
* per seed, every route is a Poisson stream at its rate (numpy, seeded; see
  :func:`draw_departures`).

Trucks: each path p of the plan's decomposition with flow f_p (trucks/h) is a Poisson
stream of trucks along p; each truck stops once on every edge of p for ``stop_duration_s``,
in the rightmost lane (SUMO lane 0), its stop's end at a position drawn uniformly in
``[stop_length_m + truck length, len_e]`` (:func:`draw_truck_stops`).
"""

from __future__ import annotations

import subprocess
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from ..errors import InputError, SumoError
from ..network import RoadNetwork
from .network import SumoNet, sumo_env

#: bump when the candidates or the sampling change (cached backgrounds become stale)
BACKGROUND_VERSION = 1

__all__ = ["candidate_routes", "geh", "Background", "sample_background", "draw_departures", "draw_truck_stops"]


def geh(model_count: np.ndarray, observed_count: np.ndarray) -> np.ndarray:
    """GEH statistic per location: sqrt(2 (M - C)^2 / (M + C)), 0 where both are 0."""
    m = np.asarray(model_count, dtype=float)
    c = np.asarray(observed_count, dtype=float)
    s = m + c
    with np.errstate(invalid="ignore", divide="ignore"):
        g = np.sqrt(2.0 * (m - c) ** 2 / s)
    return np.where(s > 0, g, 0.0)


def candidate_routes(network: RoadNetwork, speed_m_s: Sequence[float]) -> list[tuple[int, ...]]:
    """Candidate background routes (edge index tuples), each of at least two edges.

    Free-flow shortest routes between all ordered node pairs plus every two-edge turn,
    without U-turns and without passing through a zone centroid; sorted, no duplicates.
    """
    n, tail, head = network.n_nodes, network.tail, network.head
    through = np.asarray(network.through, dtype=bool)
    t_s = 1000.0 * network.length_km / np.asarray(speed_m_s, dtype=float)
    routes: set[tuple[int, ...]] = set()
    # two-edge turns
    out_of: list[list[int]] = [[] for _ in range(n)]
    for e in range(network.n_edges):
        out_of[int(tail[e])].append(e)
    for e1 in range(network.n_edges):
        b = int(head[e1])
        if not through[b]:
            continue
        for e2 in out_of[b]:
            if int(head[e2]) != int(tail[e1]):
                routes.add((e1, e2))
    # shortest routes: edges out of a centroid only from the route's origin, so a
    # centroid is never passed through (Dijkstra per origin on a graph that drops the
    # out-edges of the other centroids)
    best: dict[tuple[int, int], int] = {}
    for e in range(network.n_edges):
        k = (int(tail[e]), int(head[e]))
        if k not in best or t_s[e] < t_s[best[k]]:
            best[k] = e
    keys = np.array(list(best), dtype=np.int64).reshape(-1, 2)
    cost = np.array([t_s[best[tuple(k)]] for k in keys.tolist()])
    edge_of = {tuple(k): best[tuple(k)] for k in keys.tolist()}
    passable = through[keys[:, 0]] if keys.size else np.zeros(0, bool)
    for s in range(n):
        keep = passable | (keys[:, 0] == s)
        g = sp.csr_matrix((cost[keep], (keys[keep, 0], keys[keep, 1])), shape=(n, n))
        _, pred = dijkstra(g, directed=True, indices=s, return_predecessors=True)
        for t in range(n):
            if t == s or pred[t] < 0:
                continue
            path = []
            v = t
            while v != s:
                u = int(pred[v])
                path.append(edge_of[(u, v)])
                v = u
            if len(path) >= 2:
                routes.add(tuple(reversed(path)))
    return sorted(routes)


@dataclass(frozen=True)
class Background:
    """The background demand matched to f0: routes with rates, and the match per edge.

    Attributes
    ----------
    routes
        Edge-index tuples (each >= 2 edges) with a positive rate.
    rate_veh_h
        Vehicles per hour on each route (routeSampler's count for the one-hour interval).
    target_veh_h
        The counts asked for per edge: round(f0).
    sampled_veh_h
        The counts the routes give per edge.
    n_candidates
        Candidate routes offered to routeSampler.
    """

    routes: tuple[tuple[int, ...], ...]
    rate_veh_h: np.ndarray
    target_veh_h: np.ndarray
    sampled_veh_h: np.ndarray
    n_candidates: int

    @property
    def geh(self) -> np.ndarray:
        return geh(self.sampled_veh_h, self.target_veh_h)

    def describe(self) -> dict:
        g = self.geh
        return {
            "method": "routeSampler.py --optimize full over candidate routes of >= 2 edges (free-flow shortest "
                      "routes between node pairs + every two-edge turn, no U-turns, no centroid passed through); "
                      "counts round(f0) for one hour; per seed one Poisson stream per route",
            "n_candidates": self.n_candidates,
            "n_routes": len(self.routes),
            "total_veh_h": float(self.rate_veh_h.sum()),
            "sampled_geh_max": float(g.max()) if g.size else 0.0,
            "sampled_geh_share_below_5": float((g < 5).mean()) if g.size else 1.0,
        }


def _route_sampler() -> str:
    from ..calibration.road import _sumo_module

    p = Path(_sumo_module().SUMO_HOME) / "tools" / "routeSampler.py"
    if not p.is_file():
        raise SumoError(f"SUMO's routeSampler.py was not found at {p}")
    return str(p)


def sample_background(network: RoadNetwork, net: SumoNet, seed: int = 42,
                      work_dir: str | Path | None = None) -> Background:
    """Match the one-hour counts round(f0_e) with routeSampler over :func:`candidate_routes`."""
    import sys

    cands = candidate_routes(network, net.speed_m_s)
    target = np.round(np.asarray(network.nominal_flow_veh_h, dtype=float))
    if target.sum() <= 0 or not cands:
        return Background((), np.zeros(0), target, np.zeros_like(target), len(cands))
    ids = net.edge_ids
    with tempfile.TemporaryDirectory(prefix="bimodal-rs-", dir=work_dir) as tmp:
        t = Path(tmp)
        (t / "cand.rou.xml").write_text(
            "<routes>\n" + "\n".join(f'    <route id="c{i}" edges="{" ".join(ids[e] for e in r)}"/>'
                                     for i, r in enumerate(cands)) + "\n</routes>\n", encoding="utf-8")
        (t / "counts.xml").write_text(
            '<data>\n    <interval id="h" begin="0" end="3600">\n'
            + "\n".join(f'        <edge id="{ids[e]}" entered="{int(c)}"/>' for e, c in enumerate(target.tolist()))
            + "\n    </interval>\n</data>\n", encoding="utf-8")
        cmd = [sys.executable, _route_sampler(), "-r", str(t / "cand.rou.xml"), "-d", str(t / "counts.xml"),
               "-o", str(t / "out.rou.xml"), "--optimize", "full", "-s", str(int(seed)), "-I",
               "-b", "0", "-e", "3600"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=sumo_env(), cwd=t)
        except OSError as err:
            raise SumoError(f"cannot run routeSampler.py ({err})") from err
        if proc.returncode != 0 or not (t / "out.rou.xml").is_file():
            raise SumoError(f"routeSampler.py failed: {(proc.stderr or proc.stdout).strip()[-500:]}")
        root = ET.parse(t / "out.rou.xml").getroot()
    edge_index = {s: k for k, s in enumerate(ids)}
    route_edges = {r.get("id"): tuple(edge_index[s] for s in r.get("edges").split())
                   for r in root.iter("route") if r.get("id") is not None}
    counts: dict[tuple[int, ...], int] = {}
    for v in root.iter("vehicle"):
        r = route_edges[v.get("route")]
        counts[r] = counts.get(r, 0) + 1
    routes = tuple(sorted(counts))
    rate = np.array([counts[r] for r in routes], dtype=float)
    sampled = np.zeros(network.n_edges)
    for r, c in zip(routes, rate):
        for e in r:
            sampled[e] += c
    if any(len(r) < 2 for r in routes):  # cannot happen: only offered routes are sampled
        raise SumoError("routeSampler.py returned a single-edge route")
    return Background(routes, rate, target, sampled, len(cands))


def draw_departures(rates_veh_h: np.ndarray, horizon_s: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Poisson departures of every stream over ``[0, horizon_s)``: (depart_s, stream), sorted by time.

    Each stream gets a Poisson(rate x horizon) count of uniform departures, rounded down
    to the centisecond (SUMO reads and writes them exactly).
    """
    rates = np.asarray(rates_veh_h, dtype=float)
    if np.any(rates < 0) or not np.all(np.isfinite(rates)):
        raise InputError("rates: expected finite flows >= 0 veh/h")
    counts = rng.poisson(rates / 3600.0 * horizon_s)
    stream = np.repeat(np.arange(rates.size), counts)
    depart = np.floor(rng.uniform(0.0, horizon_s, stream.size) * 100.0) / 100.0
    order = np.lexsort((stream, depart))
    return depart[order], stream[order]


def draw_truck_stops(lengths_m: np.ndarray, min_end_m: float, rng: np.random.Generator) -> np.ndarray:
    """A stop end position per edge of a truck's path, uniform in ``[min_end_m, len_e]``."""
    L = np.asarray(lengths_m, dtype=float)
    lo = np.minimum(min_end_m, L)
    return lo + rng.uniform(0.0, 1.0, L.size) * (L - lo)
