"""Hub-rooted road path sets for the path formulation.

Two constructions (SPEC section 3):

* :func:`enumerate_paths` -- every simple path from the hub with at most ``K`` edges
  (the paper's path set; 1,133 paths on Sioux Falls from node 10 with ``K = 8``);
* :func:`k_shortest_paths` -- the ``k`` shortest simple paths from the hub to each
  destination by given edge weights (the paper authors' method for large networks).

Both respect TNTP zones: a node with ``network.through[v] == False`` may end a path but is
never passed through (the hub starts paths even when it is a zone). Paths never return to
the hub. A :class:`PathSet` stores the paths in CSR form (``indptr``, ``edges``).
"""

from __future__ import annotations

import heapq
from bisect import bisect_right
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from .errors import InputError
from .network import RoadNetwork

__all__ = [
    "PathSet",
    "PathLimitError",
    "PathCount",
    "enumerate_paths",
    "count_paths",
    "k_shortest_paths",
]

# Rows of partial paths expanded at once; bounds the enumeration's working memory
# (chunk * max_edges * 8 bytes per array) without costing speed on small networks.
_CHUNK_ROWS = 1 << 15


class PathLimitError(InputError):
    """The path formulation would need more paths than allowed.

    Attributes
    ----------
    count_at_least
        Number of paths counted before stopping (a lower bound on the true count).
    limit
        The limit that was exceeded.
    """

    def __init__(self, count_at_least: int, limit: int, hub_label: int | str, max_edges: int,
                 what: str = "paths") -> None:
        self.count_at_least = int(count_at_least)
        self.limit = int(limit)
        # the Python parameters, never CLI flags (the CLI translates max_path_edges and
        # k_shortest into its flags)
        super().__init__(
            f"the path formulation needs more than {self.limit:,} {what} from hub {hub_label} "
            f"with at most {max_edges} edges (counted {self.count_at_least:,} before stopping); "
            "lower max_path_edges, take the k_shortest paths per destination, or solve the link form "
            "(formulation='link': exact, no path limit)",
            parameter="max_path_edges", limit=self.limit, count_at_least=self.count_at_least,
        )


class PathCount(int):
    """An ``int`` path count that also says whether counting stopped early.

    ``exact`` is False when the count exceeded the requested limit; the value is then
    the number counted before stopping (a lower bound, greater than ``limit``).
    """

    exact: bool
    limit: int | None

    def __new__(cls, value: int, exact: bool = True, limit: int | None = None) -> "PathCount":
        obj = super().__new__(cls, int(value))
        obj.exact = bool(exact)
        obj.limit = limit
        return obj

    def __repr__(self) -> str:
        return f"PathCount({int(self)}, exact={self.exact})"


@dataclass(frozen=True, eq=False)
class PathSet:
    """Hub-rooted paths in CSR form.

    Parameters
    ----------
    hub
        Node index every path starts at.
    n_nodes, n_edges
        Size of the network the edge ids refer to.
    indptr
        Shape (n_paths + 1,), int64; the edges of path ``p`` are
        ``edges[indptr[p]:indptr[p + 1]]`` in travel order. Every path has >= 1 edge.
    edges
        Edge ids, int64.
    end_node
        Shape (n_paths,), int64: the node each path ends (delivers) at.
    """

    hub: int
    n_nodes: int
    n_edges: int
    indptr: np.ndarray
    edges: np.ndarray
    end_node: np.ndarray
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("hub", "n_nodes", "n_edges"):
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
                raise InputError(f"PathSet: {name} is {v!r}, expected an integer")
            object.__setattr__(self, name, int(v))
        if self.n_nodes < 0 or self.n_edges < 0:
            raise InputError(f"PathSet: n_nodes {self.n_nodes} and n_edges {self.n_edges} must be >= 0")
        for name in ("indptr", "edges", "end_node"):
            # a private copy: the caller's array (or a view of it) cannot change the set later
            raw = np.asarray(getattr(self, name))
            if not (raw.dtype.kind in "iu" or raw.dtype.kind == "f" and np.all(np.abs(raw) < 2**62)
                    and np.all(raw == np.round(raw))):
                raise InputError(f"PathSet: {name} has dtype {raw.dtype} (or values that are not whole "
                                 "numbers), expected integers")
            if raw.ndim != 1:
                raise InputError(f"PathSet: {name} has shape {raw.shape}, expected one dimension")
            a = np.array(raw, dtype=np.int64, order="C", copy=True)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        ip, ed, end = self.indptr, self.edges, self.end_node
        n_paths = ip.size - 1
        if ip.ndim != 1 or ip.size < 1 or ip[0] != 0 or ip[-1] != ed.size:
            raise InputError(f"PathSet: indptr must start at 0 and end at len(edges) = {ed.size}")
        if np.any(np.diff(ip) < 1):
            p = int(np.flatnonzero(np.diff(ip) < 1)[0])
            raise InputError(f"PathSet: path {p} has no edges; every path needs at least one")
        if end.shape != (n_paths,):
            raise InputError(f"PathSet: end_node has shape {end.shape}, expected ({n_paths},)")
        if ed.size and (ed.min() < 0 or ed.max() >= self.n_edges):
            raise InputError(f"PathSet: edge ids must lie in [0, {self.n_edges})")
        if end.size and (end.min() < 0 or end.max() >= self.n_nodes):
            raise InputError(f"PathSet: end nodes must lie in [0, {self.n_nodes})")
        if not 0 <= int(self.hub) < self.n_nodes:
            raise InputError(f"PathSet: hub {self.hub} is not a node index in [0, {self.n_nodes})")

    @classmethod
    def _owned(cls, hub: int, n_nodes: int, n_edges: int, indptr: np.ndarray, edges: np.ndarray,
               end_node: np.ndarray) -> "PathSet":
        """A path set from arrays this package has just built and owns (int64, 1-D, valid):
        frozen in place, neither copied nor re-validated (the decomposition's hot path;
        everything from outside goes through the checking constructor)."""
        obj = object.__new__(cls)
        for name, v in (("hub", int(hub)), ("n_nodes", int(n_nodes)), ("n_edges", int(n_edges)),
                        ("_cache", {})):
            object.__setattr__(obj, name, v)
        for name, a in (("indptr", indptr), ("edges", edges), ("end_node", end_node)):
            a.setflags(write=False)
            object.__setattr__(obj, name, a)
        return obj

    # ------------------------------------------------------------------ basics
    @property
    def n_paths(self) -> int:
        return int(self.indptr.size - 1)

    def __len__(self) -> int:
        return self.n_paths

    def lengths(self) -> np.ndarray:
        """Number of edges of every path, shape (n_paths,)."""
        return np.diff(self.indptr)

    def edges_of(self, p: int) -> np.ndarray:
        """Edge ids of path ``p`` in travel order."""
        return self.edges[self.indptr[p]:self.indptr[p + 1]]

    def nodes_of(self, p: int, network: RoadNetwork) -> np.ndarray:
        """Node sequence of path ``p`` (hub first, end node last)."""
        e = self.edges_of(p)
        return np.concatenate([network.tail[e[:1]], network.head[e]])

    def path_index(self) -> np.ndarray:
        """Path id of every entry of ``edges``, shape (len(edges),)."""
        return np.repeat(np.arange(self.n_paths, dtype=np.int64), self.lengths())

    def costs(self, weights: np.ndarray) -> np.ndarray:
        """Sum of edge ``weights`` along every path, shape (n_paths,)."""
        w = np.asarray(weights, dtype=float)
        if self.n_paths == 0:
            return np.zeros(0)
        return np.add.reduceat(w[self.edges], self.indptr[:-1])

    # ------------------------------------------------------------------ incidences
    def edge_incidence(self) -> sp.csc_matrix:
        """A: (n_edges, n_paths), ``A[e, p] = 1`` if edge ``e`` is on path ``p``.

        Paths are simple, so no edge repeats within a column; ``A @ f`` is the edge flow.
        """
        if "A" not in self._cache:
            a = sp.csc_matrix((np.ones(self.edges.size), self.edges.copy(), self.indptr.copy()),
                              shape=(self.n_edges, self.n_paths))
            a.sort_indices()
            self._cache["A"] = a
        return self._cache["A"]

    def end_incidence(self) -> sp.csc_matrix:
        """B: (n_nodes, n_paths), ``B[v, p] = 1`` if path ``p`` ends at node ``v``."""
        if "B" not in self._cache:
            n = self.n_paths
            self._cache["B"] = sp.csc_matrix(
                (np.ones(n), self.end_node.copy(), np.arange(n + 1, dtype=np.int64)),
                shape=(self.n_nodes, n))
        return self._cache["B"]

    # ------------------------------------------------------------------ checks and subsets
    def start_node(self, network: RoadNetwork) -> np.ndarray:
        """The node every path starts at (the hub; with several hubs, each path's own)."""
        return network.tail[self.edges[self.indptr[:-1]]]

    def validate(self, network: RoadNetwork, hubs: np.ndarray | None = None) -> None:
        """Check against ``network``: paths start at the hub (or at one of ``hubs``), are
        connected, simple, end at ``end_node``, never return to their hub and pass through
        no zone (other hubs may be passed through).

        Raises
        ------
        InputError
            Naming the first offending path.
        """
        if (self.n_nodes, self.n_edges) != (network.n_nodes, network.n_edges):
            raise InputError(f"PathSet: built for {self.n_nodes} nodes / {self.n_edges} edges, "
                             f"network {network.name!r} has {network.n_nodes} / {network.n_edges}")
        if self.n_paths == 0:
            return
        e, ip = self.edges, self.indptr
        tail, head = network.tail[e], network.head[e]
        pid = self.path_index()
        first = np.zeros(e.size, dtype=bool)
        first[ip[:-1]] = True

        def fail(mask: np.ndarray, what: str) -> None:
            if np.any(mask):
                p = int(pid[np.flatnonzero(mask)[0]])
                raise InputError(f"PathSet: path {p} {what}")

        hub_set = np.array([self.hub]) if hubs is None else np.asarray(hubs)
        is_hub = np.zeros(network.n_nodes, dtype=bool)
        is_hub[hub_set] = True
        start = np.repeat(tail[first], self.lengths())
        fail(first & ~is_hub[tail], "does not start at the hub" if hubs is None else "does not start at a hub")
        fail(~first & (tail != np.roll(head, 1)), "is not connected")
        fail(head == start, "returns to the hub")
        fail(~first & ~network.through[tail] & ~is_hub[tail], "passes through a zone node")
        bad_end = head[ip[1:] - 1] != self.end_node
        if np.any(bad_end):
            raise InputError(f"PathSet: path {int(np.flatnonzero(bad_end)[0])} does not end at its end_node")
        # simple: no head node repeats within a path (tail of the first edge is the hub,
        # already excluded as a head)
        key = pid * network.n_nodes + head
        fail(_dup_mask(key), "visits a node twice")

    def subset(self, keep: np.ndarray) -> "PathSet":
        """The paths selected by a boolean mask or index array, in that order."""
        idx = np.arange(self.n_paths)[np.asarray(keep)]
        lens = self.lengths()[idx]
        indptr = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
        edges = self.edges[_ranges(self.indptr[idx], lens)]
        return PathSet(self.hub, self.n_nodes, self.n_edges, indptr, edges, self.end_node[idx])

    @classmethod
    def from_edge_lists(cls, network: RoadNetwork, hub: int, paths: list) -> "PathSet":
        """Build from a list of edge-id sequences (each in travel order)."""
        lens = np.array([len(p) for p in paths], dtype=np.int64)
        indptr = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
        edges = (np.concatenate([np.asarray(p, dtype=np.int64) for p in paths])
                 if paths else np.zeros(0, np.int64))
        end = network.head[edges[indptr[1:] - 1]] if paths else np.zeros(0, np.int64)
        return cls(int(hub), network.n_nodes, network.n_edges, indptr, edges, end)


def _dup_mask(key: np.ndarray) -> np.ndarray:
    order = np.argsort(key, kind="stable")
    dup = np.zeros(key.size, dtype=bool)
    dup[order[1:]] = key[order[1:]] == key[order[:-1]]
    return dup


def _ranges(starts: np.ndarray, lens: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(s, s + l)`` for all (s, l), without a Python loop."""
    lens = np.asarray(lens, dtype=np.int64)
    total = int(lens.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    offs = np.repeat(np.cumsum(lens) - lens, lens)
    return np.repeat(np.asarray(starts, dtype=np.int64), lens) + (np.arange(total) - offs)


# ====================================================================== enumeration
def _check_hub(network: RoadNetwork, hub: int) -> int:
    hub = int(hub)
    if not 0 <= hub < network.n_nodes:
        raise InputError(f"network {network.name!r}: hub index {hub} is not in [0, {network.n_nodes})")
    return hub


def _dest_mask(network: RoadNetwork, hub: int, destinations) -> np.ndarray:
    n = network.n_nodes
    if destinations is None:
        mask = np.ones(n, dtype=bool)
    else:
        d = np.asarray(destinations)
        if d.dtype == bool:
            if d.shape != (n,):
                raise InputError(f"destinations mask has shape {d.shape}, expected ({n},)")
            mask = d.copy()
        else:
            d = d.astype(np.int64).ravel()
            if d.size and (d.min() < 0 or d.max() >= n):
                raise InputError(f"destinations must be node indices in [0, {n})")
            mask = np.zeros(n, dtype=bool)
            mask[d] = True
    mask[hub] = False  # simple paths never end where they start
    return mask


def _hops_to_destination(network: RoadNetwork, hub: int, dest: np.ndarray) -> np.ndarray:
    """Fewest edges from every node to any destination, moving only through passable nodes
    (a lower bound used to prune partial paths that cannot reach a destination in time)."""
    n = network.n_nodes
    hops = np.full(n, np.iinfo(np.int64).max // 4, dtype=np.int64)
    hops[dest] = 0
    passable = network.through.copy()
    passable[hub] = True
    tail, head = network.tail, network.head
    usable = passable[tail]
    t, h = tail[usable], head[usable]
    frontier = dest.copy()
    level = 0
    while frontier.any():
        level += 1
        reach = np.zeros(n, dtype=bool)
        reach[t[frontier[h]]] = True
        new = reach & (hops > level)
        hops[new] = level
        frontier = new
    return hops


def _successor_table(network: RoadNetwork, hub: int, idt: type) -> np.ndarray:
    """The edges a hub path may take next from every node, shape (n_nodes, max degree),
    padded with -1, in ``network.out_csr`` order.

    Only :meth:`~bimodal.network.RoadNetwork.truck_usable` edges: none into the hub
    (paths are simple) and none out of a zone but the hub, so a path's next edges are one
    row lookup, with no per-level checks.
    """
    n = network.n_nodes
    _, out_edges = network.out_csr
    oe = out_edges[network.truck_usable(hub)[out_edges]]
    tail = network.tail[oe]
    deg = np.bincount(tail, minlength=n)
    table = np.full((n, max(int(deg.max(initial=0)), 1)), -1, dtype=idt)
    table[tail, np.arange(oe.size) - (np.cumsum(deg) - deg)[tail]] = oe
    return table


def _expand(network: RoadNetwork, hub: int, max_edges: int, dest: np.ndarray | None,
            chunk_rows: int = _CHUNK_ROWS) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """Yield ``(L, nodes, edges)`` batches of all simple hub paths with L edges.

    ``nodes`` is (rows, L + 1) and ``edges`` (rows, L), int32 (int64 when the network is
    too large). Expansion goes level by level over chunks kept on a stack, so memory stays
    bounded by ``chunk_rows`` per level whatever the total count. When ``dest`` is given,
    partial paths that cannot reach a destination within the remaining edges are pruned.
    """
    idt = np.int32 if max(network.n_nodes, network.n_edges) < 2**31 - 1 else np.int64
    table = _successor_table(network, hub, idt)
    ehead = network.head.astype(idt)
    hops = _hops_to_destination(network, hub, dest) if dest is not None else None
    stack: list[tuple[int, np.ndarray, np.ndarray]] = [
        (0, np.array([[hub]], dtype=idt), np.zeros((1, 0), dtype=idt))]
    width = table.shape[1]
    # (take rather than fancy indexing throughout: the arrays are small on city networks
    # and take costs about half as much per call)
    while stack:
        level, nodes, edges = stack.pop()
        cand = table.take(nodes[:, level], axis=0).ravel()
        slot = np.flatnonzero(cand >= 0)  # by partial path, then in out_csr order
        parent = slot // width
        e = cand.take(slot)
        v = ehead.take(e)
        keep = hops.take(v) <= max_edges - level - 1 if hops is not None else np.ones(v.size, dtype=bool)
        for j in range(1, level + 1):  # simple: the new node is none of the earlier ones
            keep &= nodes[:, j].take(parent) != v
        kept = np.flatnonzero(keep)
        if kept.size == 0:
            continue
        parent, e, v = parent.take(kept), e.take(kept), v.take(kept)
        new_nodes = np.concatenate((nodes.take(parent, axis=0), v[:, None]), axis=1)
        new_edges = np.concatenate((edges.take(parent, axis=0), e[:, None]), axis=1)
        yield level + 1, new_nodes, new_edges
        if level + 1 < max_edges:
            # push in reverse so chunks pop in order (deterministic, length-sorted output)
            for s in range(((v.size - 1) // chunk_rows) * chunk_rows, -1, -chunk_rows):
                stack.append((level + 1, new_nodes[s:s + chunk_rows], new_edges[s:s + chunk_rows]))


def _check_k(max_edges: int) -> int:
    if int(max_edges) != max_edges or max_edges < 1:
        raise InputError(f"max_edges must be a positive integer, got {max_edges!r}")
    return int(max_edges)


def enumerate_paths(network: RoadNetwork, hub: int, max_edges: int, *, max_paths: int = 2_000_000,
                    destinations: np.ndarray | None = None) -> PathSet:
    """All simple paths from ``hub`` with 1..``max_edges`` edges.

    Paths pass through no zone node (``network.through == False``) but may end at one,
    and never return to the hub.

    Parameters
    ----------
    network
        The road network.
    hub
        Node index of the hub.
    max_edges
        K, the largest number of edges per path.
    max_paths
        Refuse (raise :class:`PathLimitError`) when more paths than this are needed.
    destinations
        Keep only paths ending at these nodes (bool mask of shape (n_nodes,) or index
        array); intermediate nodes are unrestricted except for zones. Default: all nodes.

    Returns
    -------
    PathSet
        Sorted by number of edges; within a length, lexicographically by edge order of
        ``network.out_csr`` (deterministic).
    """
    hub = _check_hub(network, hub)
    max_edges = _check_k(max_edges)
    dest = _dest_mask(network, hub, destinations)
    by_len: dict[int, list[np.ndarray]] = {}
    count = 0
    for level, nodes, edges in _expand(network, hub, max_edges, None if destinations is None else dest):
        if destinations is not None:
            edges = edges.compress(dest.take(nodes[:, -1]), axis=0)
        if edges.shape[0] == 0:
            continue
        count += edges.shape[0]
        if count > max_paths:
            raise PathLimitError(count, max_paths, int(network.node_ids[hub]), max_edges)
        by_len.setdefault(level, []).append(edges)
    blocks = [(level, block) for level in sorted(by_len) for block in by_len[level]]
    if not blocks:
        return PathSet(hub, network.n_nodes, network.n_edges, np.zeros(1, np.int64),
                       np.zeros(0, np.int64), np.zeros(0, np.int64))
    lengths = np.repeat([level for level, _ in blocks], [block.shape[0] for _, block in blocks])
    edges = np.concatenate([block.ravel() for _, block in blocks]).astype(np.int64)
    indptr = np.zeros(lengths.size + 1, dtype=np.int64)
    np.cumsum(lengths, out=indptr[1:])
    end = network.head[edges[indptr[1:] - 1]]
    return PathSet(hub, network.n_nodes, network.n_edges, indptr, edges, end)


def count_paths(network: RoadNetwork, hub: int, max_edges: int, *, limit: int | None = None,
                destinations: np.ndarray | None = None) -> PathCount:
    """Number of paths :func:`enumerate_paths` would return, without storing them.

    Stops once the count exceeds ``limit``; the result then has ``exact == False`` and is
    the number counted so far (> ``limit``, a lower bound).
    """
    hub = _check_hub(network, hub)
    max_edges = _check_k(max_edges)
    dest = _dest_mask(network, hub, destinations)
    count = 0
    for _, nodes, _ in _expand(network, hub, max_edges, None if destinations is None else dest):
        count += int(np.count_nonzero(dest[nodes[:, -1]])) if destinations is not None else nodes.shape[0]
        if limit is not None and count > limit:
            return PathCount(count, exact=False, limit=limit)
    return PathCount(count, exact=True, limit=limit)


# ====================================================================== k shortest paths
class _ShortestPathTree:
    """Shortest-path tree from the hub over the edges trucks may use, with the Euler-tour
    intervals that answer "does the tree path to w pass through node s?" in O(1)."""

    def __init__(self, network: RoadNetwork, hub: int, w: np.ndarray) -> None:
        n = network.n_nodes
        tail, head = network.tail, network.head
        allowed = network.truck_usable(hub)
        ids = np.flatnonzero(allowed)
        # reduced graph: the cheapest edge of every (tail, head) pair (csr would sum parallels)
        ids = ids[np.lexsort((w[ids], head[ids], tail[ids]))]
        t, h = tail[ids], head[ids]
        first = np.ones(ids.size, dtype=bool)
        first[1:] = (t[1:] != t[:-1]) | (h[1:] != h[:-1])
        red = ids[first]
        self.red = red
        self.red_key = tail[red] * n + head[red]  # sorted
        rptr = np.zeros(n + 1, dtype=np.int64)
        np.add.at(rptr, tail[red] + 1, 1)
        rptr = np.cumsum(rptr)
        graph = sp.csr_matrix((w[red].astype(float), head[red].astype(np.int32), rptr), shape=(n, n))
        dist, pred = dijkstra(graph, directed=True, indices=hub, return_predecessors=True)
        self.dist = dist
        reach = np.isfinite(dist)
        reach[hub] = False
        v = np.flatnonzero(reach)
        pred_edge = np.full(n, -1, dtype=np.int64)
        pred_edge[v] = red[np.searchsorted(self.red_key, pred[v].astype(np.int64) * n + v)]
        self.pred_edge = pred_edge
        self.pred = np.where(reach, pred, -1).astype(np.int64)
        # Euler tour (pre-order) of the tree
        order = v[np.argsort(self.pred[v], kind="stable")]
        cptr = np.zeros(n + 1, dtype=np.int64)
        np.add.at(cptr, self.pred[v] + 1, 1)
        cptr = np.cumsum(cptr)
        children = order.tolist()
        cp = cptr.tolist()
        tin = [0] * n
        tout = [0] * n
        stack = [(hub, cp[hub])]
        clock = 1  # the hub has tin 0
        while stack:
            u, j = stack[-1]
            if j < cp[u + 1]:
                stack[-1] = (u, j + 1)
                c = children[j]
                tin[c] = clock
                clock += 1
                stack.append((c, cp[c]))
            else:
                tout[u] = clock
                stack.pop()
        self.tin = np.array(tin, dtype=np.int64)
        self.tout = np.array(tout, dtype=np.int64)
        in_tree = reach.copy()
        in_tree[hub] = True
        self.by_tin = np.full(clock, -1, dtype=np.int64)
        self.by_tin[self.tin[in_tree]] = np.flatnonzero(in_tree)
        self._pe = pred_edge.tolist()
        self._pr = self.pred.tolist()
        # incoming reduced edges by head, for the restricted searches
        ho = np.argsort(head[red], kind="stable")
        self.rin = red[ho]
        iptr = np.zeros(n + 1, dtype=np.int64)
        np.add.at(iptr, head[red] + 1, 1)
        self.rin_ptr = np.cumsum(iptr)

    def tree_edges(self, v: int, hub: int) -> list[int]:
        out = []
        pe, pr = self._pe, self._pr
        while v != hub:
            out.append(pe[v])
            v = pr[v]
        out.reverse()
        return out

    def blocked(self, w: int, s_nodes: np.ndarray) -> bool:
        """Does the tree path hub -> w pass through any node of ``s_nodes``?"""
        tw = self.tin[w]
        return bool(((self.tin[s_nodes] <= tw) & (tw < self.tout[s_nodes])).any())


class _Restricted:
    """Shortest path from the hub to one node avoiding a node set S.

    A* search *backwards* from the target with the tree distance from the hub as the
    heuristic: it is consistent, and exact at every node whose tree path avoids S (a node
    that is no tree descendant of S), so the first such node popped closes the optimum
    (its tree path, then the backward chain to the target). Only the few nodes around the
    detour are touched, whatever the size of the subtree below S.
    """

    def __init__(self, spt: _ShortestPathTree, network: RoadNetwork, w: np.ndarray, hub: int) -> None:
        self.spt, self.hub = spt, hub
        self.head = network.head.tolist()
        rin = spt.rin
        self.in_lists = (spt.rin_ptr.tolist(), rin.tolist(), network.tail[rin].tolist(), w[rin].tolist())
        self.dist = spt.dist.tolist()
        self.tin = spt.tin.tolist()

    def query(self, target: int, s_nodes: np.ndarray) -> tuple[float, list[int] | None]:
        """Restricted distance to ``target`` and the edges of a shortest path (None if none)."""
        spt = self.spt
        st, en = spt.tin[s_nodes], spt.tout[s_nodes]
        o = np.argsort(st)
        st, en = st[o], en[o]
        outer = np.ones(st.size, dtype=bool)
        outer[1:] = st[1:] >= np.maximum.accumulate(en)[:-1]  # drop nested intervals
        starts, ends = st[outer].tolist(), en[outer].tolist()
        removed = set(s_nodes.tolist())
        iptr, iedge, itail, iw = self.in_lists
        dist, tin = self.dist, self.tin
        back = {target: 0.0}
        nxt: dict[int, int] = {}
        closed: set[int] = set()
        heap = [(dist[target], 0.0, target)]
        while heap:
            key, bu, u = heapq.heappop(heap)
            if u in closed or bu > back[u]:
                continue
            j = bisect_right(starts, tin[u]) - 1
            if j < 0 or tin[u] >= ends[j]:  # tree path to u avoids S: exact, optimal
                edges = spt.tree_edges(u, self.hub)
                while u != target:
                    e = nxt[u]
                    edges.append(e)
                    u = self.head[e]
                return key, edges
            closed.add(u)
            for q in range(iptr[u], iptr[u + 1]):
                x = itail[q]
                if x in removed or x in closed:
                    continue
                nb = bu + iw[q]
                if nb < back.get(x, float("inf")) and dist[x] != float("inf"):
                    back[x] = nb
                    nxt[x] = iedge[q]
                    heapq.heappush(heap, (nb + dist[x], nb, x))
        return float("inf"), None


def k_shortest_paths(network: RoadNetwork, hub: int, k: int, weights: np.ndarray, *,
                     destinations: np.ndarray | None = None) -> PathSet:
    """The ``k`` shortest simple paths from the hub to every destination.

    Paths pass through no zone (they may end at one) and never return to the hub;
    parallel edges give distinct paths.

    Parameters
    ----------
    network
        The road network.
    hub
        Node index of the hub.
    k
        Paths per destination (fewer when fewer simple paths exist).
    weights
        Edge weights >= 0, shape (n_edges,) (for instance free-flow latency, h).
    destinations
        Bool mask or index array; default every node other than the hub that trucks can
        reach.

    Returns
    -------
    PathSet
        Grouped by destination (ascending), each group in order of increasing cost.

    Notes
    -----
    A deviation-tree variant of Yen's algorithm in the manner of Martins, Pascoal and
    Santos: one shortest-path tree from the hub gives, for every deviation "reach node
    v_i of an accepted path through in-edge e, then follow its suffix", the lower bound
    ``dist(tail e) + w_e + suffix cost``. Candidates are examined lazily in order of
    bound; a bound is exact when the tree path to ``tail e`` avoids the suffix (checked in
    O(|suffix|) with Euler-tour intervals); otherwise the exact restricted distance comes
    from a backward A* search from ``tail e`` guided by the tree distances, which stops at
    the first node whose tree path avoids the suffix. One tree serves all destinations,
    so the cost per destination is about k * (path length) numpy work.
    """
    hub = _check_hub(network, hub)
    k, w = _check_k_and_weights(network, k, weights)
    spt = _ShortestPathTree(network, hub, w)
    dests = _reachable_destinations(network, hub, spt, destinations)
    deviations = _Deviations(network, hub, spt, w)
    out_paths: list[list[int]] = []
    for t in dests.tolist():
        out_paths.extend(_k_paths_to(deviations, t, k))
    return PathSet.from_edge_lists(network, hub, out_paths) if out_paths else PathSet(
        hub, network.n_nodes, network.n_edges, np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64))


def _check_k_and_weights(network: RoadNetwork, k: int, weights: np.ndarray) -> tuple[int, np.ndarray]:
    """``k`` as an int >= 1 and the weights as a float array of finite values >= 0."""
    if int(k) != k or k < 1:
        raise InputError(f"k must be a positive integer, got {k!r}")
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (network.n_edges,):
        raise InputError(f"weights have shape {w.shape}, expected ({network.n_edges},)")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        e = int(np.flatnonzero(~(np.isfinite(w) & (w >= 0)))[0])
        raise InputError(f"weight of edge {network.edge_label(e)} is {w[e]!r}, expected finite and >= 0")
    return int(k), w


def _reachable_destinations(network: RoadNetwork, hub: int, spt: _ShortestPathTree, destinations) -> np.ndarray:
    """Ascending node indices of the destinations (default: every node but the hub) that
    the tree reaches."""
    reachable = np.isfinite(spt.dist)
    reachable[hub] = False
    if destinations is None:
        return np.flatnonzero(reachable)
    return np.flatnonzero(_dest_mask(network, hub, destinations) & reachable)


class _Deviations:
    """What every destination's search shares: the tree, the restricted search, and the
    in-edges trucks may use, with the lower bound ``dist(tail e) + w_e`` on reaching each
    edge's head through it."""

    def __init__(self, network: RoadNetwork, hub: int, spt: _ShortestPathTree, w: np.ndarray) -> None:
        n = network.n_nodes
        tail, head = network.tail, network.head
        allowed = network.truck_usable(hub) & np.isfinite(spt.dist[tail])
        aid = np.flatnonzero(allowed)
        aid = aid[np.argsort(head[aid], kind="stable")]
        in_ptr = np.zeros(n + 1, dtype=np.int64)
        np.add.at(in_ptr, head[aid] + 1, 1)
        self.hub, self.spt, self.w, self.tail, self.head = hub, spt, w, tail, head
        self.aid = aid                                   # allowed edges by head
        self.in_ptr = np.cumsum(in_ptr)                  # their ranges per head
        self.dist_tail_plus_w = spt.dist[tail[aid]] + w[aid]  # lower bound on reaching head via the edge
        self.in_tail = tail[aid]
        self.pos = np.full(n, -1, dtype=np.int64)        # scratch: position of a node on the current path
        self.restricted = _Restricted(spt, network, w, hub)


def _k_paths_to(dev: _Deviations, t: int, k: int) -> list[list[int]]:
    """The ``k`` shortest simple paths to ``t`` (fewer if there are fewer), cheapest first."""
    first = dev.spt.tree_edges(t, dev.hub)
    if k == 1:
        return [first]
    found = [first]
    seen = {tuple(first)}
    search = _DeviationSearch(dev)
    search.add_group(first, len(first))
    while len(found) < k:
        cand = search.next_candidate()
        if cand is None:
            break
        path, n_prefix = cand
        key = tuple(path)
        if key in seen:
            continue
        seen.add(key)
        found.append(path)
        if len(found) < k:
            search.add_group(path, n_prefix)
    return found


class _DeviationSearch:
    """The deviations from the accepted paths to one destination, examined lazily by bound.

    Every accepted path contributes one *group*: its deviations "reach node v_i of the path
    through another in-edge e, then follow the path's suffix", sorted by their lower bound.
    The heap holds, per group, its next deviation by bound, and deviations whose bound
    turned out inexact with their exact cost and prefix.
    """

    def __init__(self, dev: _Deviations) -> None:
        self.dev = dev
        # accepted path records: (nodes array, edges array, suffix costs array)
        self.records: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.groups: list[tuple[int, list, list, list]] = []
        self.heap: list = []
        self.seq = 0

    def _push(self, key: float, gid: int, ptr: int, prefix: list[int] | None) -> None:
        heapq.heappush(self.heap, (key, self.seq, gid, ptr, prefix))
        self.seq += 1

    def add_group(self, edges: list[int], upto: int) -> None:
        """Record an accepted path and queue its deviations at nodes ``v_1 .. v_upto`` (the
        nodes of its own deviation prefix; later nodes were deviated from already)."""
        d = self.dev
        hub, head, w, in_ptr, pos = d.hub, d.head, d.w, d.in_ptr, d.pos
        qe = np.asarray(edges, dtype=np.int64)
        qn = np.concatenate([[hub], head[qe]])
        cost = np.concatenate([[0.0], np.cumsum(w[qe])])
        suffix = cost[-1] - cost  # suffix[i] = cost from v_i to the end
        rid = len(self.records)
        self.records.append((qn, qe, suffix))
        if upto < 1:
            return
        vs = qn[1:upto + 1]
        cnt = in_ptr[vs + 1] - in_ptr[vs]
        sel = _ranges(in_ptr[vs], cnt)
        ii = np.repeat(np.arange(1, upto + 1), cnt)
        ce = d.aid[sel]
        pos[qn] = np.arange(qn.size)
        ok = (pos[d.in_tail[sel]] < ii) & (ce != qe[ii - 1])
        pos[qn] = -1
        if not ok.any():
            return
        ii, ce = ii[ok], ce[ok]
        vals = d.dist_tail_plus_w[sel[ok]] + suffix[ii]
        o = np.argsort(vals, kind="stable")
        gid = len(self.groups)
        self.groups.append((rid, vals[o].tolist(), ii[o].tolist(), ce[o].tolist()))
        self._push(float(vals[o[0]]), gid, 0, None)

    def next_candidate(self) -> tuple[list[int], int] | None:
        """The cheapest deviation path not examined yet and the length of its prefix (None
        when none is left). A deviation whose bound is inexact (the tree path to ``tail e``
        meets the suffix) is queued again with its exact cost from the restricted search."""
        d = self.dev
        spt, hub, tail, w = d.spt, d.hub, d.tail, d.w
        heap, groups, records = self.heap, self.groups, self.records
        while heap:
            _, _, gid, ptr, pre = heapq.heappop(heap)
            rid, vals, iis, ces = groups[gid]
            qn, qe, suffix = records[rid]
            i, e = iis[ptr], ces[ptr]
            if pre is None:
                if ptr + 1 < len(vals):
                    self._push(vals[ptr + 1], gid, ptr + 1, None)
                wn = int(tail[e])
                s_nodes = qn[i:]
                if spt.blocked(wn, s_nodes):
                    dist, prefix = d.restricted.query(wn, s_nodes)
                    if prefix is not None:
                        self._push(dist + float(w[e]) + float(suffix[i]), gid, ptr, prefix)
                    continue
                prefix = spt.tree_edges(wn, hub)
            else:
                prefix = pre
            return prefix + [e] + qe[i:].tolist(), len(prefix)
        return None
