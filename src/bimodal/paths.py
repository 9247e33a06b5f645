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
_CHUNK_ROWS = 1 << 17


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
        super().__init__(
            f"the path formulation needs more than {self.limit:,} {what} from hub {hub_label} "
            f"with at most {max_edges} edges (counted {self.count_at_least:,} before stopping); "
            "use --formulation link (exact, no path limit) or --k-shortest N"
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
        for name in ("indptr", "edges", "end_node"):
            a = np.ascontiguousarray(getattr(self, name), dtype=np.int64)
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
    def validate(self, network: RoadNetwork) -> None:
        """Check against ``network``: paths start at the hub, are connected, simple, end at
        ``end_node``, never return to the hub and pass through no zone.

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

        fail(first & (tail != self.hub), "does not start at the hub")
        fail(~first & (tail != np.roll(head, 1)), "is not connected")
        fail(head == self.hub, "returns to the hub")
        fail(~first & ~network.through[tail], "passes through a zone node")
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


def _expand(network: RoadNetwork, hub: int, max_edges: int, dest: np.ndarray | None,
            chunk_rows: int = _CHUNK_ROWS) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """Yield ``(L, nodes, edges)`` batches of all simple hub paths with L edges.

    ``nodes`` is (rows, L + 1) and ``edges`` (rows, L), int32 (int64 when the network is
    too large). Expansion goes level by level over chunks kept on a stack, so memory stays
    bounded by ``chunk_rows`` per level whatever the total count. When ``dest`` is given,
    partial paths that cannot reach a destination within the remaining edges are pruned.
    """
    idt = np.int32 if max(network.n_nodes, network.n_edges) < 2**31 - 1 else np.int64
    indptr, out_edges = network.out_csr
    deg = np.diff(indptr).astype(np.int64)
    ehead = network.head.astype(idt)
    expandable = network.through.copy()
    hops = _hops_to_destination(network, hub, dest) if dest is not None else None
    stack: list[tuple[int, np.ndarray, np.ndarray]] = [
        (0, np.array([[hub]], dtype=idt), np.zeros((1, 0), dtype=idt))]
    while stack:
        level, nodes, edges = stack.pop()
        last = nodes[:, level]
        if level > 0:  # the hub starts paths even when it is a zone
            ok = expandable[last]
            if not ok.all():
                nodes, edges, last = nodes[ok], edges[ok], last[ok]
        if last.size == 0:
            continue
        d = deg[last]
        total = int(d.sum())
        if total == 0:
            continue
        parent = np.repeat(np.arange(last.size), d)
        offs = np.arange(total) - np.repeat(np.cumsum(d) - d, d)
        e = out_edges[indptr[last][parent] + offs].astype(idt)
        v = ehead[e]
        keep = v != hub
        for j in range(level):  # simple: the new node is none of the earlier ones
            keep &= nodes[parent, j + 1] != v
        if hops is not None:
            keep &= hops[v] <= max_edges - level - 1
        parent, e, v = parent[keep], e[keep], v[keep]
        if v.size == 0:
            continue
        new_nodes = np.empty((v.size, level + 2), dtype=idt)
        new_nodes[:, :level + 1] = nodes[parent]
        new_nodes[:, level + 1] = v
        new_edges = np.empty((v.size, level + 1), dtype=idt)
        new_edges[:, :level] = edges[parent]
        new_edges[:, level] = e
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
            sel = dest[nodes[:, -1]]
            edges = edges[sel]
        if edges.shape[0] == 0:
            continue
        count += edges.shape[0]
        if count > max_paths:
            raise PathLimitError(count, max_paths, int(network.node_ids[hub]), max_edges)
        by_len.setdefault(level, []).append(edges)
    lens, flat = [], []
    for level in sorted(by_len):
        for block in by_len[level]:
            lens.append(np.full(block.shape[0], level, dtype=np.int64))
            flat.append(block.ravel())
    if not flat:
        return PathSet(hub, network.n_nodes, network.n_edges, np.zeros(1, np.int64),
                       np.zeros(0, np.int64), np.zeros(0, np.int64))
    lengths = np.concatenate(lens)
    edges = np.concatenate(flat).astype(np.int64)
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
