# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""The compiled kernels of the bush warm start (Algorithm B passes on one bush), private to
:mod:`bimodal.strategies._warm_flows`, which documents the algorithm and the arrays.

Compiled ahead (Cython, when the package is installed: ``setup.py``), not on first use: a
new process loads them in a millisecond, where a JIT (Numba) took 0.3-0.4 s to start, more
than the warm start saves on a network of Chicago regional's size. Every kernel releases the
GIL. Node and edge ids are int64, flows and costs float64, every array C-contiguous; the
caller (``_warm_flows``) builds them so.
"""

from libc.stdint cimport int64_t
from libc.math cimport INFINITY, fabs

import numpy as np

ctypedef int64_t idx_t


cdef void _labels_c(const idx_t[::1] order, const idx_t[::1] in_ptr, const idx_t[::1] in_edge,
                    const idx_t[::1] tail, const double[::1] cost, const double[::1] f,
                    double[::1] lo, double[::1] hi, idx_t[::1] pmin, idx_t[::1] pmax,
                    double feps) noexcept nogil:
    cdef idx_t root = order[0], k, j, q, e, i, em, eh
    cdef double lj, hj, v
    lo[root] = 0.0
    hi[root] = 0.0
    pmin[root] = -1
    pmax[root] = -1
    for k in range(1, order.shape[0]):
        j = order[k]
        lj = INFINITY
        hj = -INFINITY
        em = -1
        eh = -1
        for q in range(in_ptr[j], in_ptr[j + 1]):
            e = in_edge[q]
            i = tail[e]
            v = lo[i] + cost[e]
            if v < lj:
                lj = v
                em = e
            if f[e] > feps:
                v = hi[i] + cost[e]
                if v > hj:
                    hj = v
                    eh = e
        lo[j] = lj
        pmin[j] = em
        if eh < 0:
            hi[j] = lj
            pmax[j] = em
        else:
            hi[j] = hj
            pmax[j] = eh


cdef double _shift_c(const idx_t[::1] order, const idx_t[::1] pos, const idx_t[::1] tail,
                     const double[::1] a, const double[::1] c, double[::1] cost, double[::1] f,
                     const idx_t[::1] pmin, const idx_t[::1] pmax, double tol, double feps) noexcept nogil:
    """One Newton flow shift per node, from the last in ``order`` to the first: from the dearest
    used route's segment to the cheapest's, from where they part (``f`` and ``cost`` in place).
    Returns the largest cost difference met (the pass's gap). A flow left below ``feps``
    (round-off) is set to 0."""
    cdef idx_t k, j, u, v, e, i
    cdef double gap = 0.0, c_hi, d_hi, f_hi, c_lo, d_lo, diff, den, dx
    for k in range(order.shape[0] - 1, 0, -1):
        j = order[k]
        if pmax[j] == pmin[j] or pmax[j] < 0:
            continue
        # walk both routes back to where they part (the walker further on in the order moves)
        u = tail[pmax[j]]
        v = tail[pmin[j]]
        c_hi = cost[pmax[j]]
        d_hi = a[pmax[j]]
        f_hi = f[pmax[j]]
        c_lo = cost[pmin[j]]
        d_lo = a[pmin[j]]
        while u != v:
            if pos[u] > pos[v]:
                e = pmax[u]
                c_hi += cost[e]
                d_hi += a[e]
                if f[e] < f_hi:
                    f_hi = f[e]
                u = tail[e]
            else:
                e = pmin[v]
                c_lo += cost[e]
                d_lo += a[e]
                v = tail[e]
        diff = c_hi - c_lo
        if diff > gap:
            gap = diff
        if diff <= tol or f_hi <= feps:
            continue
        den = d_hi + d_lo
        dx = f_hi if (den <= 0.0 or diff / den > f_hi) else diff / den
        i = j
        while i != u:
            e = pmax[i]
            f[e] = f[e] - dx if f[e] - dx > feps else 0.0
            cost[e] = a[e] * f[e] + c[e]
            i = tail[e]
        i = j
        while i != u:
            e = pmin[i]
            f[e] += dx
            cost[e] = a[e] * f[e] + c[e]
            i = tail[e]
    return gap


def labels(const idx_t[::1] order, const idx_t[::1] in_ptr, const idx_t[::1] in_edge, const idx_t[::1] tail,
           const double[::1] cost, const double[::1] f, double[::1] lo, double[::1] hi, idx_t[::1] pmin,
           idx_t[::1] pmax, double feps):
    """Cheapest (``lo``, over every bush edge) and dearest (``hi``, over edges with a flow above
    ``feps``) route costs to every node in topological ``order`` (``order[0]`` the hub), and their
    last edges (``pmin``, ``pmax``; -1 at the hub); all four set in place."""
    with nogil:
        _labels_c(order, in_ptr, in_edge, tail, cost, f, lo, hi, pmin, pmax, feps)


def load_cheapest(const idx_t[::1] order, const idx_t[::1] tail, const idx_t[::1] pmin,
                  const double[::1] demand, double[::1] f):
    """All demand on the cheapest routes (``pmin``'s tree): ``f`` set in place."""
    cdef double[::1] acc = np.array(demand, dtype=np.float64)
    cdef idx_t k, j, e
    with nogil:
        f[:] = 0.0
        for k in range(order.shape[0] - 1, 0, -1):
            j = order[k]
            e = pmin[j]
            if e < 0 or acc[j] == 0.0:
                continue
            f[e] += acc[j]
            acc[tail[e]] += acc[j]


def equilibrate(const idx_t[::1] order, const idx_t[::1] pos, const idx_t[::1] in_ptr, const idx_t[::1] in_edge,
                const idx_t[::1] tail, const double[::1] a, const double[::1] c, double[::1] f, double[::1] lo,
                double[::1] hi, idx_t[::1] pmin, idx_t[::1] pmax, idx_t passes, double tol, double stop,
                double feps):
    """Algorithm B passes on ``f`` (in place), at most ``passes``, until the largest cost
    difference between a node's dearest used route and its cheapest is at most ``stop``; the
    labels of the result. Returns the passes done."""
    cdef double[::1] cost = np.empty(f.shape[0], dtype=np.float64)
    cdef idx_t q, k = 0
    cdef double gap
    with nogil:
        for q in range(f.shape[0]):
            cost[q] = a[q] * f[q] + c[q]
        while k < passes:
            _labels_c(order, in_ptr, in_edge, tail, cost, f, lo, hi, pmin, pmax, feps)
            gap = _shift_c(order, pos, tail, a, c, cost, f, pmin, pmax, tol, feps)
            k += 1
            if gap <= stop:
                break
        _labels_c(order, in_ptr, in_edge, tail, cost, f, lo, hi, pmin, pmax, feps)
    return k


def meet_budget(const idx_t[::1] order, const idx_t[::1] tail, const idx_t[::1] pmin, const idx_t[::1] pmax,
                double[::1] f, const idx_t[::1] arrival, const idx_t[::1] drone, const double[::1] cap,
                const idx_t[::1] rank, double change, double feps):
    """Arrivals changed by ``change`` trucks/h in all (the budget's residual), one destination
    after another in ``rank`` (nearest its threshold first), each as far as its cap, its route's
    flows and its drone flow allow: along its cheapest route where trucks are added, its
    dearest used one where they are taken off (``f`` in place); not where the bush has no
    such route (``pmin`` or ``pmax`` -1 on the way). Returns what is left of ``change``."""
    cdef idx_t root = order[0], q, k, i, e
    cdef double dx
    cdef const idx_t[::1] pred
    for q in range(rank.shape[0]):
        if fabs(change) <= feps:
            break
        k = rank[q]
        if change > 0.0:
            dx = min(change, cap[k] - f[arrival[k]], f[drone[k]])
            pred = pmin
            i = tail[arrival[k]]
            while i != root and dx > 0.0:  # (a road node the bush does not reach has no route)
                e = pred[i]
                if e < 0:
                    dx = 0.0
                    break
                i = tail[e]
        else:
            dx = -min(-change, f[arrival[k]])
            pred = pmax
            i = tail[arrival[k]]
            while i != root and dx < 0.0:  # the route's flows bound what can be taken off
                e = pred[i]
                if e < 0:
                    dx = 0.0
                    break
                dx = max(dx, -f[e])
                i = tail[e]
        if dx == 0.0:
            continue
        f[arrival[k]] += dx
        f[drone[k]] -= dx
        i = tail[arrival[k]]
        while i != root:
            e = pred[i]
            f[e] += dx
            i = tail[e]
        change -= dx
    return change
