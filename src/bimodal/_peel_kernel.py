"""The decomposition's walks compiled with Numba (private to :mod:`bimodal.decomposition`).

The same walks as ``decomposition._peel_paths`` and ``decomposition._cancel_circulations``,
statement for statement on numpy arrays: the same paths in the same order with the same
flows, to the last bit (every subtraction, minimum and sum is the one the list code does,
in its order). On the 1M-link grid (57M path entries) the decomposition by the list code
took 35.9 s (15.1 s CPU), compiled 2.65 s (1.06 s CPU) in the same run (docs/scaling.md).

Importing this module imports Numba (the ``network`` extra) but compiles nothing: each
function is compiled on its first call, and the machine code is cached on disk
(``cache=True``) for the next process. :mod:`bimodal.decomposition` imports this module
only on its first decomposition, and only when Numba is installed.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["edge_flow", "global_edges", "walk"]


@numba.njit(cache=True)
def _next_edge(u: int, ptr: np.ndarray, end_ptr: np.ndarray, oe: np.ndarray, r: np.ndarray, eps: float) -> int:
    """Advance ``u``'s current-arc pointer past saturated edges; the edge it points to, or -1."""
    p = ptr[u]
    q = end_ptr[u]
    while p < q and r[oe[p]] <= eps:
        p += 1
    ptr[u] = p
    return oe[p] if p < q else -1


@numba.njit(cache=True)
def _cancel(walk_edges: np.ndarray, start: int, stop: int, r: np.ndarray, cycle_edge: np.ndarray) -> float:
    """Cancel the cycle ``walk_edges[start:stop]`` by its bottleneck; returns it."""
    c = r[walk_edges[start]]
    for i in range(start + 1, stop):
        v = r[walk_edges[i]]
        if v < c:
            c = v
    for i in range(start, stop):
        e = walk_edges[i]
        r[e] -= c
        cycle_edge[e] += c
    return c


@numba.njit(cache=True)
def _grow(a: np.ndarray, need: int) -> np.ndarray:
    """``a`` with room for at least ``need`` entries (doubled), its contents kept."""
    if need <= a.size:
        return a
    cap = a.size
    while cap < need:
        cap *= 2
    out = np.empty(cap, a.dtype)
    out[: a.size] = a
    return out


@numba.njit(cache=True)
def walk(r: np.ndarray, s: np.ndarray, ptr: np.ndarray, end_ptr: np.ndarray, oe: np.ndarray, hd: np.ndarray,
         thr: np.ndarray, eps: float, hub: int,
         entries_guess: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, np.ndarray]:
    """Both phases of the decomposition on the support's arrays (changed in place).

    Parameters
    ----------
    r : float64 (n_support,)
        Residual per local edge.
    s : float64 (n_nodes,)
        Remaining arrivals per node.
    ptr, end_ptr : int64 (n_nodes,)
        Current-arc pointer and end of every node's outgoing local edges in ``oe``.
    oe : int64 (n_support,)
        Local edges by tail, then head.
    hd : int64 (n_support,)
        Head of every local edge.
    thr : bool (n_nodes,)
        Whether trucks may pass through each node.
    eps : float
        Residuals at or below it count as 0.
    hub : int
        The hub's node index.
    entries_guess : int
        First size of the path-entry buffer (doubled when full).

    Returns
    -------
    (indptr int64, local edges int32, flows float64, cancelled float, cycle_edge float64)
        The paths in CSR form over local edge ids, their flows, the cycle flow cancelled
        (phase 1's, then phase 2's, summed in that order) and its flow per local edge. The
        first three are views of the grown buffers (no copy of 60M entries at 1M links).
    """
    n = s.size
    cycle_edge = np.zeros(r.size)
    on_walk = np.full(n, -1, np.int64)
    walk_nodes = np.empty(n + 1, np.int64)
    walk_edges = np.empty(n + 1, np.int64)
    buf = np.empty(max(entries_guess, 16), np.int32)
    ip = np.empty(1024, np.int64)
    flows = np.empty(1024, np.float64)
    ip[0] = 0
    n_paths = 0
    used = 0
    cancelled = 0.0

    # phase 1: peel hub-rooted paths, cancelling the cycles met on the way
    walk_nodes[0] = hub
    nw = 1  # nodes on the walk
    ne = 0  # edges on the walk
    on_walk[hub] = 0
    while True:
        u = walk_nodes[nw - 1]
        if u != hub and s[u] > eps:
            b = r[walk_edges[0]]
            for i in range(1, ne):
                v = r[walk_edges[i]]
                if v < b:
                    b = v
            if s[u] < b:
                b = s[u]
            buf = _grow(buf, used + ne)
            ip = _grow(ip, n_paths + 2)
            flows = _grow(flows, n_paths + 1)
            for i in range(ne):
                buf[used + i] = walk_edges[i]
            used += ne
            flows[n_paths] = b
            n_paths += 1
            ip[n_paths] = used
            s[u] -= b
            cut = ne
            for i in range(ne):
                e = walk_edges[i]
                r[e] -= b
                if r[e] <= eps and i < cut:
                    cut = i
            if s[u] <= eps:
                s[u] = 0.0
            for j in range(cut + 1, nw):  # retreat to the first saturated edge (or stay at u)
                on_walk[walk_nodes[j]] = -1
            nw = cut + 1
            ne = cut
            continue
        e = -1
        if u == hub or thr[u]:
            e = _next_edge(u, ptr, end_ptr, oe, r, eps)
        if e < 0:
            if u == hub:
                break
            # dead end with nothing to deliver: round-off; drop the last edge's residual
            ne -= 1
            r[walk_edges[ne]] = 0.0
            nw -= 1
            on_walk[walk_nodes[nw]] = -1
            continue
        v = hd[e]
        if on_walk[v] >= 0:
            start = on_walk[v]
            walk_edges[ne] = e
            cancelled += _cancel(walk_edges, start, ne + 1, r, cycle_edge)
            cut = ne  # retreat to the cycle's first saturated edge
            for i in range(start, ne):
                if r[walk_edges[i]] <= eps:
                    cut = i
                    break
            for j in range(cut + 1, nw):
                on_walk[walk_nodes[j]] = -1
            nw = cut + 1
            ne = cut
            continue
        walk_edges[ne] = e
        ne += 1
        walk_nodes[nw] = v
        nw += 1
        on_walk[v] = nw - 1
    on_walk[hub] = -1

    # phase 2: the circulations the hub's walks never reached
    for start_node in range(n):
        while True:
            if _next_edge(start_node, ptr, end_ptr, oe, r, eps) < 0:
                break
            walk_nodes[0] = start_node
            nw = 1
            ne = 0
            on_walk[start_node] = 0
            u = start_node
            while True:
                e = _next_edge(u, ptr, end_ptr, oe, r, eps)
                if e < 0:  # round-off leftovers that end nowhere
                    if ne > 0:
                        r[walk_edges[ne - 1]] = 0.0
                    break
                v = hd[e]
                walk_edges[ne] = e
                ne += 1
                if on_walk[v] >= 0:
                    cancelled += _cancel(walk_edges, on_walk[v], ne, r, cycle_edge)
                    break
                walk_nodes[nw] = v
                nw += 1
                on_walk[v] = nw - 1
                u = v
            for j in range(nw):
                on_walk[walk_nodes[j]] = -1
    return ip[: n_paths + 1], buf[:used], flows[:n_paths], cancelled, cycle_edge


@numba.njit(cache=True)
def global_edges(s_ids: np.ndarray, local: np.ndarray) -> np.ndarray:
    """``s_ids[local]`` as int64 (numpy's take with int32 indices is about 6x slower than this)."""
    out = np.empty(local.size, np.int64)
    for i in range(local.size):
        out[i] = s_ids[local[i]]
    return out


@numba.njit(cache=True)
def edge_flow(indptr: np.ndarray, edges: np.ndarray, f: np.ndarray, n_edges: int) -> np.ndarray:
    """``A f`` summed path by path, entry by entry: what ``np.bincount(edges,
    weights=np.repeat(f, lengths))`` sums, in its order, without the repeated weights."""
    out = np.zeros(n_edges)
    for p in range(indptr.size - 1):
        fp = f[p]
        for k in range(indptr[p], indptr[p + 1]):
            out[edges[k]] += fp
    return out
