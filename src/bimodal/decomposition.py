"""Decomposition of link-formulation flows into hub-rooted truck paths.

The link formulation (SPEC section 3) yields edge flows ``x`` and per-node truck arrivals
``y`` with ``inflow - outflow = y_v`` at every ``v != hub``. Every such flow is a sum of
hub-rooted paths plus cycles; :func:`decompose_flows` recovers the paths, cancels the
cycles (they carry flow that serves nobody) and reports how much it cancelled.
"""

from __future__ import annotations

import functools
import math
import sys
from dataclasses import dataclass
from itertools import chain
from types import ModuleType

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
        if not isinstance(self.paths, PathSet):
            raise InputError(f"PathFlows: paths is {type(self.paths).__name__}, expected a PathSet")
        # private copies: the caller's arrays (or views of them) cannot change the flows later
        f = np.array(self.flow_veh_h, dtype=np.float64, order="C", copy=True)
        f.setflags(write=False)
        object.__setattr__(self, "flow_veh_h", f)
        if f.shape != (self.paths.n_paths,):
            raise InputError(f"PathFlows: flow_veh_h has shape {f.shape}, expected ({self.paths.n_paths},)")
        if not np.all(np.isfinite(f)) or np.any(f < 0):
            raise InputError("PathFlows: flow_veh_h must be finite and >= 0")
        for name in ("cycle_flow_cancelled_veh_h", "residual_max"):
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise InputError(f"PathFlows: {name} is {v!r}, expected a number")
            object.__setattr__(self, name, float(v))
        if self.cycle_edge_flow_veh_h is not None:
            c = np.array(self.cycle_edge_flow_veh_h, dtype=np.float64, order="C", copy=True)
            c.setflags(write=False)
            if c.shape != (self.paths.n_edges,):
                raise InputError(f"PathFlows: cycle_edge_flow_veh_h has shape {c.shape}, "
                                 f"expected ({self.paths.n_edges},)")
            object.__setattr__(self, "cycle_edge_flow_veh_h", c)

    @classmethod
    def _owned(cls, paths: PathSet, flow_veh_h: np.ndarray, cycle_flow_cancelled_veh_h: float,
               residual_max: float, cycle_edge_flow_veh_h: np.ndarray | None,
               edge_flow: np.ndarray | None = None) -> "PathFlows":
        """Path flows from float64 arrays this package has just built and owns, of the right
        shapes: frozen in place, neither copied nor re-validated (every plan's hot path;
        everything from outside goes through the checking constructor). ``edge_flow``: their
        ``A f`` if the caller has computed it (kept for :meth:`edge_flow_veh_h`)."""
        obj = object.__new__(cls)
        if edge_flow is not None:
            edge_flow.setflags(write=False)
            object.__setattr__(obj, "_edge_flow", edge_flow)
        flow_veh_h.setflags(write=False)
        if cycle_edge_flow_veh_h is not None:
            cycle_edge_flow_veh_h.setflags(write=False)
        for name, v in (("paths", paths), ("flow_veh_h", flow_veh_h),
                        ("cycle_flow_cancelled_veh_h", float(cycle_flow_cancelled_veh_h)),
                        ("residual_max", float(residual_max)), ("cycle_edge_flow_veh_h", cycle_edge_flow_veh_h)):
            object.__setattr__(obj, name, v)
        return obj

    def exact(self) -> "PathFlows":
        """The same paths and flows, stated to reproduce the edge flows exactly (no residual,
        no cancelled cycle flow per edge): for flows re-derived from these paths."""
        return PathFlows._owned(self.paths, self.flow_veh_h, self.cycle_flow_cancelled_veh_h, 0.0, None)

    def edge_flow_veh_h(self) -> np.ndarray:
        """``A f``: the edge flows the paths carry (a new array)."""
        kept = self.__dict__.get("_edge_flow")  # (computed with the decomposition's residual)
        return kept.copy() if kept is not None else _edge_flow(self.paths, self.flow_veh_h)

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
    kernel = _kernel() if _KERNEL_MODULE in sys.modules else None  # loaded by a decomposition
    if kernel is not None and paths.n_paths:  # the same sums without 60M repeated weights at 1M links
        return kernel.edge_flow(paths.indptr, paths.edges, f, paths.n_edges)
    lengths = paths.indptr[1:] - paths.indptr[:-1]  # (paths.lengths() without np.diff's checks)
    return np.bincount(paths.edges, weights=np.repeat(f, lengths), minlength=paths.n_edges)


def decompose_flows(network: RoadNetwork, hub: int, x_veh_h: np.ndarray, y_trucks_h: np.ndarray, *,
                    tol: float = 1e-9, conservation_tol: float = 1e-6, conservation_atol: float = 0.0) -> PathFlows:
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
    conservation_atol
        The same in trucks/h, where it is more (the verification tolerance of the plan's
        problem: a plan that carries almost nothing by truck, its flows of 1e-7 trucks/h, has
        the solver's round-off of the problem's own scale, 1e-11, which a tolerance relative
        to its flows alone refused).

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
    n = network.n_nodes
    hub = int(hub)
    x_in, x, y, snap, slack = _checked_flows(network, hub, x_veh_h, y_trucks_h, tol, conservation_tol,
                                             conservation_atol)
    if x_in is None:
        return PathFlows(_no_paths(network, hub), np.zeros(0), 0.0, 0.0, np.zeros(network.n_edges))
    sink = _sinks(network, hub, x, y, slack)
    s_ids = np.flatnonzero(x > 0)  # the edges with flow: the walks' support
    kernel = _compiled(s_ids.size)
    if kernel is None:  # the same walks in the interpreter
        sup = _Support(network, x, s_ids, sink, snap)
        paths, flows, cancelled = _peel_paths(sup, hub)
        cancelled = _cancel_circulations(sup, n, cancelled)
        ip, local = _csr(paths)
        return _path_flows(network, hub, sup.s_ids, ip, local, np.array(flows, dtype=np.float64), cancelled,
                           sup.cycle_edge, x_in)
    oe, indptr, head_s = _support_arrays(network, s_ids)
    ip, local, f, cancelled, cycle_edge = kernel.walk(
        x[s_ids], sink, indptr[:-1].copy(), indptr[1:].copy(), oe, head_s, network.through, snap, hub,
        4 * s_ids.size)
    return _path_flows(network, hub, s_ids, ip.copy(), local, f.copy(), cancelled, cycle_edge, x_in, kernel)


#: Edges with flow from which the compiled walks pay for loading them in a new process (about
#: 0.4 ms: :mod:`bimodal._peel` is compiled at install); below, the list walks take less. In
#: new processes on bench_scale.py's seeded grids (gamma 0.5, drones, the network solver; a
#: scratch script, 2026-12-15 21:41 UTC, load about 2, three processes each), the first
#: decomposition took: 33 such edges 0.59-0.92 ms compiled, 0.32-0.34 ms by the list
#: walks; 177 edges 0.70-0.83 against 0.61-0.87 ms; 366 edges 0.89-1.15 against 1.35-2.18 ms;
#: 826 edges 0.88-1.20 against 3.04-4.78 ms (Sioux Falls' plan, 19 edges: 0.60-0.95 against
#: 0.24-0.34 ms). Once loaded they serve every size (they are faster from the smallest:
#: Sioux Falls 0.12 against 0.17 ms, Chicago regional, 4,322 edges, 1.9 against 17 ms, the 40k
#: grid, 9,227 edges, 4.3 against 111 ms). (With Numba, whose import and cache cost 0.9 s in a
#: new process, the threshold was 20,000.)
_COMPILED_MIN_EDGES = 200
_KERNEL_MODULE = "bimodal._peel"


def _compiled(n_support: int) -> ModuleType | None:
    """The compiled walks for a support of ``n_support`` edges, if they pay there (see
    :data:`_COMPILED_MIN_EDGES`) and were built; else None (the list walks)."""
    if n_support < _COMPILED_MIN_EDGES and _KERNEL_MODULE not in sys.modules:
        return None
    return _kernel()


@functools.cache
def _kernel() -> ModuleType | None:
    """The compiled walks (:mod:`bimodal._peel`, Cython, built at install by ``setup.py``), or
    None where they were not built (an install without a C compiler: the extension is
    optional), and the list walks run: the same paths, more slowly.

    Imported on the first decomposition that pays for it (:data:`_COMPILED_MIN_EDGES`), not
    with this module.
    """
    try:
        from . import _peel
    except ImportError:  # (not built at install: no C compiler)
        return None
    return _peel


def _checked_flows(network: RoadNetwork, hub: int, x_veh_h: np.ndarray, y_trucks_h: np.ndarray, tol: float,
                   conservation_tol: float, conservation_atol: float = 0.0,
                   ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, float, float]:
    """Check shapes, finiteness and signs of ``x`` and ``y``, and snap tiny values to 0.

    Returns ``(x_in, x, y, snap, slack)``: ``x_in`` is the snapped ``x`` the paths must
    reproduce, ``x`` a copy of it that the later steps may clean, ``y`` the snapped
    arrivals with the hub's entry 0, ``snap`` the snapping threshold and ``slack`` the
    inconsistency accepted as solver round-off. ``x_in`` is None when every value is 0.
    """
    n, m = network.n_nodes, network.n_edges
    if not 0 <= hub < n:
        raise InputError(f"decompose_flows: hub index {hub} is not in [0, {n})")
    x = np.asarray(x_veh_h, dtype=np.float64)  # (only read: what is returned is new arrays)
    y = np.asarray(y_trucks_h, dtype=np.float64)
    if x.shape != (m,):
        raise InputError(f"decompose_flows: x_veh_h has shape {x.shape}, expected ({m},)")
    if y.shape != (n,):
        raise InputError(f"decompose_flows: y_trucks_h has shape {y.shape}, expected ({n},)")
    scale = 0.0
    for name, a in (("x_veh_h", x), ("y_trucks_h", y)):
        largest = float(np.abs(a).max(initial=0.0))  # (NaN or inf where a value is)
        if not math.isfinite(largest):
            raise InputError(f"decompose_flows: {name} has non-finite values")
        scale = max(scale, largest)
    if scale == 0.0:
        return None, x, y, 0.0, 0.0
    snap = tol * scale
    slack = max(conservation_tol * scale, conservation_atol)  # inconsistency accepted as solver round-off
    if x.min() < -slack:
        e = int(np.argmin(x))
        raise InputError(f"decompose_flows: edge {network.edge_label(e)} has flow {x[e]!r} veh/h, expected >= 0")
    if y.min() < -slack and np.delete(y, hub).min(initial=0.0) < -slack:  # (the hub's entry is ignored)
        v = int(np.argmin(np.where(np.arange(n) == hub, 0.0, y)))
        raise InputError(f"decompose_flows: node {int(network.node_ids[v])} has y = {y[v]!r} trucks/h, expected >= 0")
    x_in = np.where(x < snap, 0.0, x)  # what the paths must reproduce
    x = x_in.copy()
    y = np.where(y < snap, 0.0, y)
    y[hub] = 0.0
    return x_in, x, y, snap, slack


def _sinks(network: RoadNetwork, hub: int, x: np.ndarray, y: np.ndarray, slack: float) -> np.ndarray:
    """Drop round-off flow out of zone nodes (in place in ``x``), check flow conservation,
    and return the arrivals the paths deliver: per node with ``y > 0``, its net inflow
    under ``x`` itself, so that the paths reproduce ``x`` (not the rounded ``y``)."""
    tail = network.tail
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
    sink = np.where(y > 0, np.maximum(balance, 0.0), 0.0)
    sink[hub] = 0.0
    return sink


def _support_arrays(network: RoadNetwork, s_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Of the edges with flow ``s_ids``: their local ids by tail then head (``oe``, as
    ``network.out_csr``), every node's range in ``oe`` (``indptr``) and the local heads."""
    n = network.n_nodes
    tail_s, head_s = network.tail[s_ids], network.head[s_ids]
    oe = np.lexsort((head_s, tail_s))
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(tail_s, minlength=n), out=indptr[1:])
    return oe, indptr, head_s


class _Support:
    """The edges with flow and the residuals the walks consume.

    The walks follow edges with flow only, so they run on those (at an optimum a fifth of
    Chicago regional's edges), in local ids ``0..len(s_ids)-1`` that index ``s_ids``. The
    residuals are Python lists: the walk is scalar work.

    Attributes
    ----------
    s_ids
        Network edge id of every local edge.
    r
        Residual flow per local edge.
    s
        Remaining arrivals per node.
    ptr, end_ptr, oe
        Current-arc pointer and end of every node's outgoing local edges in ``oe``
        (sorted by tail, then head, as ``network.out_csr``).
    hd, thr
        Head of every local edge; whether trucks may pass through each node.
    eps
        Residuals at or below it count as 0.
    on_walk
        Position of a node on the current walk, or -1.
    cycle_edge
        Flow cancelled on cycles, per local edge.
    """

    def __init__(self, network: RoadNetwork, x: np.ndarray, s_ids: np.ndarray, sink: np.ndarray,
                 snap: float) -> None:
        n = network.n_nodes
        oe, indptr, head_s = _support_arrays(network, s_ids)
        self.s_ids = s_ids
        self.r: list[float] = x[s_ids].tolist()
        self.s: list[float] = sink.tolist()
        self.ptr: list[int] = indptr[:-1].tolist()
        self.end_ptr: list[int] = indptr[1:].tolist()
        self.oe: list[int] = oe.tolist()
        self.hd: list[int] = head_s.tolist()
        self.thr: list[bool] = network.through.tolist()
        self.eps = snap
        self.on_walk = [-1] * n
        self.cycle_edge = np.zeros(s_ids.size)

    def steps(self):
        """``(next_edge, cancel)``, closures over the residuals (the walks' inner loop).

        ``next_edge(u)`` advances ``u``'s current-arc pointer past saturated edges and
        returns the edge it points to (-1 when none is left). ``cancel(walk_edges, start)``
        cancels the cycle ``walk_edges[start:]`` by its bottleneck and returns it.
        """
        r, ptr, end_ptr, oe, eps, cycle_edge = self.r, self.ptr, self.end_ptr, self.oe, self.eps, self.cycle_edge

        def next_edge(u: int) -> int:
            p, q = ptr[u], end_ptr[u]
            while p < q and r[oe[p]] <= eps:
                p += 1
            ptr[u] = p
            return oe[p] if p < q else -1

        def cancel(walk_edges: list[int], start: int) -> float:
            cyc = walk_edges[start:]
            c = min(map(r.__getitem__, cyc))
            for e in cyc:
                r[e] -= c
                cycle_edge[e] += c
            return c

        return next_edge, cancel


def _peel_paths(sup: _Support, hub: int) -> tuple[list[list[int]], list[float], float]:
    """Phase 1: peel hub-rooted paths off the residuals, cancelling the cycles met on the way.

    The walk from the hub follows positive residual edges, ends at the first node with
    remaining arrivals, subtracts the bottleneck and retreats only to the first saturated
    edge. Returns the paths (local edge ids), their flows and the cycle flow cancelled.
    """
    next_edge, cancel = sup.steps()
    r, s, hd, thr, eps, on_walk = sup.r, sup.s, sup.hd, sup.thr, sup.eps, sup.on_walk
    paths: list[list[int]] = []
    flows: list[float] = []
    cancelled = 0.0
    walk_nodes = [hub]
    walk_edges: list[int] = []
    on_walk[hub] = 0
    while True:
        u = walk_nodes[-1]
        if u != hub and s[u] > eps:
            b = min(min(map(r.__getitem__, walk_edges)), s[u])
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
            _retreat(walk_nodes, walk_edges, on_walk, cut)  # to the first saturated edge (or stay at u)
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
            _retreat(walk_nodes, walk_edges, on_walk, cut)
            continue
        walk_edges.append(e)
        walk_nodes.append(v)
        on_walk[v] = len(walk_nodes) - 1
    on_walk[hub] = -1
    return paths, flows, cancelled


def _retreat(walk_nodes: list[int], walk_edges: list[int], on_walk: list[int], cut: int) -> None:
    """Shorten the walk to its first ``cut`` edges (it then ends at the tail of edge ``cut``)."""
    for v in walk_nodes[cut + 1:]:
        on_walk[v] = -1
    del walk_nodes[cut + 1:]
    del walk_edges[cut:]


def _cancel_circulations(sup: _Support, n: int, cancelled: float) -> float:
    """Phase 2: cancel the circulations the hub's walks never reached.

    From every node, walk residual edges until the walk closes a cycle (cancelled) or ends
    nowhere (round-off, dropped). Returns ``cancelled`` plus the flow cancelled here,
    summed in that order.
    """
    next_edge, cancel = sup.steps()
    r, hd, on_walk = sup.r, sup.hd, sup.on_walk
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
    return cancelled


def _csr(paths: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    """The list walks' paths as CSR: ``indptr`` and the local edge ids."""
    lens = np.array([len(p) for p in paths], dtype=np.int64)
    ip = np.zeros(lens.size + 1, dtype=np.int64)
    np.cumsum(lens, out=ip[1:])
    return ip, np.fromiter(chain.from_iterable(paths), dtype=np.int64, count=int(ip[-1]))


def _path_flows(network: RoadNetwork, hub: int, s_ids: np.ndarray, ip: np.ndarray, local: np.ndarray,
                f: np.ndarray, cancelled: float, cycle_edge: np.ndarray, x_in: np.ndarray,
                kernel: ModuleType | None = None) -> PathFlows:
    """Assemble the :class:`PathFlows` from the paths over local edge ids (``ip``,
    ``local``; ``s_ids`` maps them to the network's, through ``kernel`` where given): paths
    in network edge ids, the cycles' edge flows, and the residual ``max |A f + cycles - x_in|``."""
    n, m = network.n_nodes, network.n_edges
    if ip.size > 1:
        edges = s_ids[local] if kernel is None else kernel.global_edges(s_ids, local)
        ps = PathSet._owned(hub, n, m, ip, edges, network.head[edges[ip[1:] - 1]])
    else:
        ps = _no_paths(network, hub)
    cycles = np.zeros(m)
    cycles[s_ids] = cycle_edge
    af = _edge_flow(ps, f)
    resid = float(np.abs(af + cycles - x_in).max(initial=0.0)) if m else 0.0
    return PathFlows._owned(ps, f, cancelled, resid, cycles, af)
