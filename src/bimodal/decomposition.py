"""Decomposition of link-formulation flows into hub-rooted truck paths.

The link formulation (SPEC section 3) yields edge flows ``x`` and per-node truck arrivals
``y`` with ``inflow - outflow = y_v`` at every ``v != hub``. Every such flow is a sum of
hub-rooted paths plus cycles; :func:`decompose_flows` recovers the paths, cancels the
cycles (they carry flow that serves nobody) and reports how much it cancelled.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import chain

import numpy as np

from .errors import InputError
from .network import RoadNetwork
from .paths import PathSet

__all__ = ["PathFlows", "decompose_flows"]


@dataclass(frozen=True, eq=False)
class PathFlows:
    """Hub-rooted paths with their flows.

    Parameters
    ----------
    paths
        The recovered paths (simple, from the hub, ending at nodes with ``y > 0``).
    flow_veh_h
        Flow on every path, shape (n_paths,), > 0.
    cycle_flow_cancelled_veh_h
        Sum over the cancelled cycles of the flow each carried (0 for acyclic input).
    residual_max
        ``max |A f + cycle_edge_flow_veh_h - x|`` over edges, with ``x`` after snapping:
        floating round-off only. Without cycles this is ``max |A f - x|``.
    cycle_edge_flow_veh_h
        Per-edge flow of the cancelled cycles, shape (n_edges,).
    """

    paths: PathSet
    flow_veh_h: np.ndarray
    cycle_flow_cancelled_veh_h: float
    residual_max: float
    cycle_edge_flow_veh_h: np.ndarray | None = None

    def __post_init__(self) -> None:
        f = np.ascontiguousarray(self.flow_veh_h, dtype=np.float64)
        f.setflags(write=False)
        object.__setattr__(self, "flow_veh_h", f)
        if f.shape != (self.paths.n_paths,):
            raise InputError(f"PathFlows: flow_veh_h has shape {f.shape}, expected ({self.paths.n_paths},)")
        if self.cycle_edge_flow_veh_h is not None:
            c = np.ascontiguousarray(self.cycle_edge_flow_veh_h, dtype=np.float64)
            c.setflags(write=False)
            object.__setattr__(self, "cycle_edge_flow_veh_h", c)

    def edge_flow_veh_h(self) -> np.ndarray:
        """``A f``: the edge flows the paths carry."""
        return _edge_flow(self.paths, self.flow_veh_h)

    def end_flow(self) -> np.ndarray:
        """``B f``: flow ending at every node (trucks/h)."""
        # summed path by path, as B @ f does, without building B
        return np.bincount(self.paths.end_node, weights=self.flow_veh_h, minlength=self.paths.n_nodes)


def _no_paths(network: RoadNetwork, hub: int) -> PathSet:
    """The empty path set on ``network``."""
    return PathSet(hub, network.n_nodes, network.n_edges, np.zeros(1, np.int64), np.zeros(0, np.int64),
                   np.zeros(0, np.int64))


def _edge_flow(paths: PathSet, f: np.ndarray) -> np.ndarray:
    """``A f`` summed path by path (the order of ``paths.edge_incidence() @ f``, so the same
    to the last bit), without building A."""
    return np.bincount(paths.edges, weights=np.repeat(f, paths.lengths()), minlength=paths.n_edges)


def decompose_flows(network: RoadNetwork, hub: int, x_veh_h: np.ndarray, y_trucks_h: np.ndarray, *,
                    tol: float = 1e-9, conservation_tol: float = 1e-6) -> PathFlows:
    """Decompose edge flows into hub-rooted paths, cancelling cycles.

    Parameters
    ----------
    network
        The road network.
    hub
        Node index of the hub.
    x_veh_h
        Truck flow per edge, shape (n_edges,), >= 0.
    y_trucks_h
        Trucks ending per node, shape (n_nodes,), >= 0 (the hub's entry is ignored).
    tol
        Values below ``tol * max(max x, max y)`` are snapped to 0 first.
    conservation_tol
        Inconsistency accepted as solver round-off, relative to the same scale: the most
        negative ``x`` or ``y``, the largest flow out of a zone node (dropped) and the
        largest ``|inflow - outflow - y_v|``. Anything dropped shows in ``residual_max``.

    Returns
    -------
    PathFlows
        Paths start at the hub, are simple, pass through no zone and end at nodes with
        ``y > 0``; ``A f`` plus the cancelled cycles reproduces ``x`` to round-off.

    Raises
    ------
    InputError
        On wrong shapes, non-finite values, or (beyond ``conservation_tol``) negative
        values, flow leaving a zone node, or violated conservation.

    Notes
    -----
    Depth-first path peeling with a current-arc pointer per node: the walk from the hub
    follows positive residual edges, ends at the first node with remaining arrivals,
    subtracts the bottleneck and retreats only to the first saturated edge, so the total
    work is O(E + N + sum of path lengths). A walk that meets a node already on it has
    found a cycle, which is cancelled on the spot; circulations unreachable from the hub
    are cancelled afterwards. Only the edges with flow are walked (the support is
    extracted first), so a sparse optimum on a large network costs little more than its
    support.
    """
    n, m = network.n_nodes, network.n_edges
    hub = int(hub)
    if not 0 <= hub < n:
        raise InputError(f"decompose_flows: hub index {hub} is not in [0, {n})")
    x = np.array(x_veh_h, dtype=np.float64)
    y = np.array(y_trucks_h, dtype=np.float64)
    if x.shape != (m,):
        raise InputError(f"decompose_flows: x_veh_h has shape {x.shape}, expected ({m},)")
    if y.shape != (n,):
        raise InputError(f"decompose_flows: y_trucks_h has shape {y.shape}, expected ({n},)")
    for name, a in (("x_veh_h", x), ("y_trucks_h", y)):
        if not np.all(np.isfinite(a)):
            raise InputError(f"decompose_flows: {name} has non-finite values")
    scale = max(float(np.abs(x).max(initial=0.0)), float(np.abs(y).max(initial=0.0)))
    if scale == 0.0:
        return PathFlows(_no_paths(network, hub), np.zeros(0), 0.0, 0.0, np.zeros(m))
    snap = tol * scale
    slack = conservation_tol * scale  # inconsistency accepted as solver round-off
    if x.min() < -slack:
        e = int(np.argmin(x))
        raise InputError(f"decompose_flows: edge {network.edge_label(e)} has flow {x[e]!r} veh/h, expected >= 0")
    if np.delete(y, hub).min(initial=0.0) < -slack:
        v = int(np.argmin(np.where(np.arange(n) == hub, 0.0, y)))
        raise InputError(f"decompose_flows: node {int(network.node_ids[v])} has y = {y[v]!r} trucks/h, expected >= 0")
    x_in = np.where(x < snap, 0.0, x)  # what the paths must reproduce
    x = x_in.copy()
    y[y < snap] = 0.0
    y[hub] = 0.0

    tail, head = network.tail, network.head
    zone_out = (x > 0) & ~network.through[tail] & (tail != hub)
    if np.any(zone_out):
        e = int(np.flatnonzero(zone_out)[np.argmax(x[zone_out])])
        if x[e] > slack:
            raise InputError(f"decompose_flows: edge {network.edge_label(e)} carries {x[e]:g} veh/h out of zone "
                             f"node {int(network.node_ids[tail[e]])}, which trucks must not pass through")
        x[zone_out] = 0.0  # round-off; shows in residual_max
    balance = network.incidence @ x  # inflow - outflow
    imbalance = np.abs(balance - y)
    imbalance[hub] = 0.0
    worst = int(np.argmax(imbalance))
    if imbalance[worst] > slack:
        raise InputError(
            f"decompose_flows: flow conservation fails at node {int(network.node_ids[worst])}: "
            f"inflow - outflow = {balance[worst]:g} but y = {y[worst]:g} trucks/h "
            f"(tolerance {slack:g})")
    # Arrivals consistent with x itself, so that the paths reproduce x (not the rounded y).
    sink = np.where(y > 0, np.maximum(balance, 0.0), 0.0)
    sink[hub] = 0.0

    # The walks follow edges with flow only, so they run on those (at an optimum a fifth
    # of Chicago regional's edges), in local ids 0..len(s_ids)-1 that index s_ids.
    s_ids = np.flatnonzero(x > 0)
    tail_s, head_s = tail[s_ids], head[s_ids]
    oe = np.lexsort((head_s, tail_s))  # outgoing edges by tail, then head: as network.out_csr
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(tail_s, minlength=n), out=indptr[1:])
    r = x[s_ids].tolist()       # residual edge flow; Python lists: the walk is scalar work
    s = sink.tolist()
    ptr = indptr[:-1].tolist()  # current-arc pointer per node
    end_ptr = indptr[1:].tolist()
    oe = oe.tolist()
    hd = head_s.tolist()
    thr = network.through.tolist()
    eps = snap
    on_walk = [-1] * n          # position of a node on the current walk, or -1
    paths: list[list[int]] = []
    flows: list[float] = []
    cycle_edge = np.zeros(s_ids.size)
    cancelled = 0.0

    def next_edge(u: int) -> int:
        p, q = ptr[u], end_ptr[u]
        while p < q and r[oe[p]] <= eps:
            p += 1
        ptr[u] = p
        return oe[p] if p < q else -1

    def cancel(walk_edges: list[int], start: int) -> float:
        cyc = walk_edges[start:]
        c = min(r[e] for e in cyc)
        for e in cyc:
            r[e] -= c
            cycle_edge[e] += c
        return c

    # ---- phase 1: peel hub-rooted paths
    walk_nodes = [hub]
    walk_edges: list[int] = []
    on_walk[hub] = 0
    while True:
        u = walk_nodes[-1]
        if u != hub and s[u] > eps:
            b = min(min(r[e] for e in walk_edges), s[u])
            paths.append(list(walk_edges))
            flows.append(b)
            s[u] -= b
            cut = len(walk_edges)
            for i, e in enumerate(walk_edges):
                r[e] -= b
                if r[e] <= eps and i < cut:
                    cut = i
            if s[u] <= eps:
                s[u] = 0.0
            # retreat to the tail of the first saturated edge (or stay at u if none)
            for v in walk_nodes[cut + 1:]:
                on_walk[v] = -1
            del walk_nodes[cut + 1:]
            del walk_edges[cut:]
            continue
        e = next_edge(u) if (u == hub or thr[u]) else -1
        if e < 0:
            if u == hub:
                break
            # dead end with nothing to deliver: round-off; drop the last edge's residual
            last = walk_edges.pop()
            r[last] = 0.0
            on_walk[walk_nodes.pop()] = -1
            continue
        v = hd[e]
        if on_walk[v] >= 0:
            walk_edges.append(e)
            cancelled += cancel(walk_edges, on_walk[v])
            walk_edges.pop()
            # retreat to the cycle's first saturated edge
            start = on_walk[v]
            cut = len(walk_edges)
            for i in range(start, len(walk_edges)):
                if r[walk_edges[i]] <= eps:
                    cut = i
                    break
            for w in walk_nodes[cut + 1:]:
                on_walk[w] = -1
            del walk_nodes[cut + 1:]
            del walk_edges[cut:]
            continue
        walk_edges.append(e)
        walk_nodes.append(v)
        on_walk[v] = len(walk_nodes) - 1

    # ---- phase 2: circulations the hub's walks never reached
    on_walk[hub] = -1
    for start_node in range(n):
        while True:
            if next_edge(start_node) < 0:
                break
            walk_nodes, walk_edges = [start_node], []
            on_walk[start_node] = 0
            u = start_node
            while True:
                e = next_edge(u)
                if e < 0:  # round-off leftovers that end nowhere
                    if walk_edges:
                        r[walk_edges[-1]] = 0.0
                    break
                v = hd[e]
                walk_edges.append(e)
                if on_walk[v] >= 0:
                    cancelled += cancel(walk_edges, on_walk[v])
                    break
                walk_nodes.append(v)
                on_walk[v] = len(walk_nodes) - 1
                u = v
            for w in walk_nodes:
                on_walk[w] = -1

    if paths:
        lens = np.array([len(p) for p in paths], dtype=np.int64)
        ip = np.zeros(lens.size + 1, dtype=np.int64)
        np.cumsum(lens, out=ip[1:])
        edges = s_ids[np.fromiter(chain.from_iterable(paths), dtype=np.int64, count=int(ip[-1]))]
        ps = PathSet(hub, n, m, ip, edges, head[edges[ip[1:] - 1]])
    else:
        ps = _no_paths(network, hub)
    f = np.array(flows, dtype=np.float64)
    cycles = np.zeros(m)
    cycles[s_ids] = cycle_edge
    resid = float(np.abs(_edge_flow(ps, f) + cycles - x_in).max(initial=0.0)) if m else 0.0
    return PathFlows(ps, f, float(cancelled), resid, cycles)
