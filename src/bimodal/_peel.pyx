# cython: language_level=3, boundscheck=False, wraparound=False, initializedcheck=False
"""The path decomposition's walks, compiled (Cython), private to :mod:`bimodal.decomposition`,
which documents the algorithm (``decompose_flows``) and runs the same walks on lists where this
module was not built.

The same walks as ``decomposition._peel_paths`` and ``decomposition._cancel_circulations``,
statement for statement on typed memoryviews: the same paths in the same order with the same
flows, to the last bit (every subtraction, minimum and sum is the one the list code does, in
its order; nothing here is reassociated or fused). On the 1M-link grid (57M path entries) the
list walks took 22.5 s, these 0.69 s in the same run (docs/scaling.md).

Compiled ahead (Cython, when the package is installed: ``setup.py``, an optional extension),
not on first use: a new process loads this module in about a millisecond (0.4 ms of it the
import), where a JIT (Numba, which compiled these walks before) took 0.9 s to import and load
its disk cache, 12.5 s with an empty cache; so they pay from about 200 edges with flow
(``decomposition._COMPILED_MIN_EDGES``), not 20,000. The walks release the GIL (they take it
back only to raise MemoryError). Node and edge ids are int64 (the path buffer's local edge ids
int32), flows float64, every array C-contiguous; the caller builds them so. The path buffers
are malloc'd, grown by realloc and handed to numpy at the end (see :func:`walk`).
"""

from cython.view cimport array as cvarray
from libc.stdint cimport int32_t, int64_t, uint8_t
from libc.stdlib cimport free, malloc, realloc

import numpy as np

__all__ = ["edge_flow", "global_edges", "walk"]

ctypedef int64_t idx_t


cdef inline idx_t _next_edge(idx_t u, idx_t[::1] ptr, const idx_t[::1] end_ptr, const idx_t[::1] oe,
                             const double[::1] r, double eps) noexcept nogil:
    """Advance ``u``'s current-arc pointer past saturated edges; the edge it points to, or -1."""
    cdef idx_t p = ptr[u]
    cdef idx_t q = end_ptr[u]
    while p < q and r[oe[p]] <= eps:
        p += 1
    ptr[u] = p
    return oe[p] if p < q else -1


cdef double _cancel(const idx_t[::1] walk_edges, idx_t start, idx_t stop, double[::1] r,
                    double[::1] cycle_edge) noexcept nogil:
    """Cancel the cycle ``walk_edges[start:stop]`` by its bottleneck; returns it."""
    cdef double c = r[walk_edges[start]], v
    cdef idx_t i, e
    for i in range(start + 1, stop):
        v = r[walk_edges[i]]
        if v < c:
            c = v
    for i in range(start, stop):
        e = walk_edges[i]
        r[e] -= c
        cycle_edge[e] += c
    return c


cdef void* _grow(void* a, Py_ssize_t* cap, Py_ssize_t need, size_t itemsize) noexcept nogil:
    """``a`` (malloc'd, room for ``cap[0]`` entries of ``itemsize`` bytes) with room for at least
    ``need`` entries (``cap[0]`` doubled), its contents kept (realloc: no copy where the pages
    can be moved); NULL when out of memory, ``a`` then unchanged."""
    if need <= cap[0]:
        return a
    cdef Py_ssize_t c = cap[0]
    while c < need:
        c *= 2
    cdef void* out = realloc(a, c * itemsize)
    if out != NULL:
        cap[0] = c
    return out


cdef object _owning(void* data, Py_ssize_t n, Py_ssize_t itemsize, str fmt, object dtype):
    """The first ``n`` entries of the malloc'd buffer ``data`` as a numpy array that owns it
    (no copy; freed with the array)."""
    cdef cvarray a = cvarray(shape=(max(n, 1),), itemsize=itemsize, format=fmt, mode="c", allocate_buffer=False)
    a.data = <char*>data
    out = np.asarray(a)[:n].view(dtype)
    a.callback_free_data = free  # (last: where anything before failed, the caller still owns data)
    return out


def walk(double[::1] r, double[::1] s, idx_t[::1] ptr, const idx_t[::1] end_ptr, const idx_t[::1] oe,
         const idx_t[::1] hd, thr, double eps, idx_t hub, idx_t entries_guess):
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
    cdef const uint8_t[::1] through = np.ascontiguousarray(thr, dtype=np.bool_).view(np.uint8)
    cdef idx_t n = s.shape[0]
    if through.shape[0] != n:
        raise ValueError(f"walk: thr has {through.shape[0]} entries, s {n}")
    cycle_edge_a = np.zeros(r.shape[0])
    on_walk_a = np.full(n, -1, np.int64)
    walk_nodes_a = np.empty(n + 1, np.int64)
    walk_edges_a = np.empty(n + 1, np.int64)
    cdef double[::1] cycle_edge = cycle_edge_a
    cdef idx_t[::1] on_walk = on_walk_a
    cdef idx_t[::1] walk_nodes = walk_nodes_a
    cdef idx_t[::1] walk_edges = walk_edges_a
    # The path buffers grow by realloc and are handed to numpy at the end (_owning), not numpy
    # arrays grown by copies: numpy asks for huge pages (madvise) from 4 MB, and on this
    # project's machine their first touch cost 5.5 s of system time on the 1M grid (57M path
    # entries), the base pages of malloc 0.3 s (docs/scaling.md).
    cdef Py_ssize_t buf_cap = max(entries_guess, 16), ip_cap = 1024, flows_cap = 1024
    cdef int32_t* buf = <int32_t*>malloc(buf_cap * sizeof(int32_t))
    cdef idx_t* ip = <idx_t*>malloc(ip_cap * sizeof(idx_t))
    cdef double* flows = <double*>malloc(flows_cap * sizeof(double))
    cdef void* grown
    cdef idx_t n_paths = 0, used = 0, nw, ne, u, v, e, i, j, cut, start, start_node
    cdef double cancelled = 0.0, b, w
    if buf == NULL or ip == NULL or flows == NULL:
        free(buf)
        free(ip)
        free(flows)
        raise MemoryError("walk: no memory for the path buffers")
    ip[0] = 0
    try:
        with nogil:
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
                        w = r[walk_edges[i]]
                        if w < b:
                            b = w
                    if s[u] < b:
                        b = s[u]
                    grown = _grow(buf, &buf_cap, used + ne, sizeof(int32_t))
                    if grown == NULL:
                        with gil:
                            raise MemoryError("walk: no memory for the path entries")
                    buf = <int32_t*>grown
                    grown = _grow(ip, &ip_cap, n_paths + 2, sizeof(idx_t))
                    if grown == NULL:
                        with gil:
                            raise MemoryError("walk: no memory for the paths")
                    ip = <idx_t*>grown
                    grown = _grow(flows, &flows_cap, n_paths + 1, sizeof(double))
                    if grown == NULL:
                        with gil:
                            raise MemoryError("walk: no memory for the paths")
                    flows = <double*>grown
                    for i in range(ne):
                        buf[used + i] = <int32_t>walk_edges[i]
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
                if u == hub or through[u]:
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
        ip_a = _owning(ip, n_paths + 1, sizeof(idx_t), "q", np.int64)
        ip = NULL  # (owned by the array now)
        buf_a = _owning(buf, used, sizeof(int32_t), "i", np.int32)
        buf = NULL
        flows_a = _owning(flows, n_paths, sizeof(double), "d", np.float64)
        flows = NULL
        return ip_a, buf_a, flows_a, cancelled, cycle_edge_a
    finally:
        free(ip)
        free(buf)
        free(flows)


def global_edges(const idx_t[::1] s_ids, const int32_t[::1] local):
    """``s_ids[local]`` as int64 (numpy's take with int32 indices is about 6x slower than this;
    malloc'd, as :func:`walk`'s buffers, for the same reason)."""
    cdef Py_ssize_t i, n = local.shape[0]
    cdef idx_t* out = <idx_t*>malloc(max(n, 1) * sizeof(idx_t))
    if out == NULL:
        raise MemoryError("global_edges: no memory for the path entries")
    with nogil:
        for i in range(n):
            out[i] = s_ids[local[i]]
    try:
        return _owning(out, n, sizeof(idx_t), "q", np.int64)
    except BaseException:
        free(out)
        raise


def edge_flow(const idx_t[::1] indptr, const idx_t[::1] edges, const double[::1] f, idx_t n_edges):
    """``A f`` summed path by path, entry by entry: what ``np.bincount(edges,
    weights=np.repeat(f, lengths))`` sums, in its order, without the repeated weights."""
    out_a = np.zeros(n_edges)
    cdef double[::1] out = out_a
    cdef Py_ssize_t p, k
    cdef double fp
    with nogil:
        for p in range(indptr.shape[0] - 1):
            fp = f[p]
            for k in range(indptr[p], indptr[p + 1]):
                out[edges[k]] += fp
    return out_a
