"""The road network model: a validated, frozen directed graph of numpy arrays.

Nodes are 0-based indices ``0..n_nodes-1``; ``node_ids`` keeps the original (TNTP) node
numbers for reports. Edges are parallel arrays ``tail``, ``head`` (node indices).
Everything downstream (paths, problem assembly, results) trusts these arrays.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from ._arrays import unique
from ._sparse import index_dtype
from .errors import InputError

__all__ = ["RoadNetwork", "great_circle_km", "planar_distance_km", "FrozenDict", "freeze", "thaw"]

EARTH_RADIUS_KM = 6371.0088  # IUGG mean Earth radius
FOOT_KM = 0.0003048
#: Upper bounds that no road network reaches, checked so that a unit mistaken by orders of
#: magnitude (or a hostile file) is refused where it is read, not as an overflow in the QP:
#: an edge longer than twice around the Earth, a rate (veh/h, parcels/h) above 10^12.
MAX_LENGTH_KM = 1e5
MAX_RATE_H = 1e12


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


# ---------------------------------------------------------------------- frozen values
class FrozenDict(dict):
    """A ``dict`` that refuses every change: the mapping of a deeply frozen value.

    It is a ``dict`` (``isinstance`` checks, ``json.dumps``, ``dict(...)`` and equality
    with plain dicts work as before) whose mutating methods raise ``TypeError``; copying,
    pickling and ``copy.deepcopy`` keep it frozen. Build one with :func:`freeze`.
    """

    __slots__ = ()

    def _read_only(self, *args, **kwargs):
        raise TypeError(f"{type(self).__name__} is read-only; thaw() gives a plain copy to change")

    __setitem__ = __delitem__ = __ior__ = _read_only
    clear = pop = popitem = setdefault = update = _read_only

    def __reduce__(self):
        return (type(self), (dict(self),))

    def __copy__(self) -> "FrozenDict":
        return self

    def __deepcopy__(self, memo) -> "FrozenDict":
        return self


_SCALAR_TYPES = frozenset({int, float, str, bool, type(None), bytes, complex})


def freeze(value):
    """A deeply read-only copy of ``value``: mappings become :class:`FrozenDict`, lists and
    tuples tuples, sets frozensets, numpy arrays read-only copies; scalars stay as they are."""
    t = type(value)
    if t in _SCALAR_TYPES:
        return value
    if t is list or t is tuple:
        if all(type(v) in _SCALAR_TYPES for v in value):  # the common case: a list of numbers
            return value if t is tuple else tuple(value)
        return tuple(freeze(v) for v in value)
    if isinstance(value, FrozenDict):
        return value if all(_is_frozen(v) for v in value.values()) else FrozenDict(
            {k: freeze(v) for k, v in value.items()})
    if isinstance(value, Mapping):
        return FrozenDict({k: freeze(v) for k, v in value.items()})
    if isinstance(value, (list, tuple)):
        return tuple(freeze(v) for v in value)
    if isinstance(value, (set, frozenset)):
        return frozenset(freeze(v) for v in value)
    if isinstance(value, np.ndarray):
        return _readonly(np.array(value, copy=True))
    return value


def _is_frozen(value) -> bool:
    if type(value) in _SCALAR_TYPES:
        return True
    if isinstance(value, FrozenDict):
        return all(_is_frozen(v) for v in value.values())
    if isinstance(value, tuple):
        return all(_is_frozen(v) for v in value)
    if isinstance(value, (dict, list, set, np.ndarray)):
        return False
    return True


def thaw(value):
    """A plain, mutable deep copy of a frozen value: dicts and lists (for JSON or editing)."""
    if isinstance(value, Mapping):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [thaw(v) for v in value]
    if isinstance(value, frozenset):
        return {thaw(v) for v in value}
    if isinstance(value, np.ndarray):
        return value.copy()
    return value


def great_circle_km(lon_a, lat_a, lon_b, lat_b) -> np.ndarray:
    """Haversine great-circle distance in km between lon/lat points given in degrees."""
    lon_a, lat_a, lon_b, lat_b = (np.radians(np.asarray(v, dtype=float)) for v in (lon_a, lat_a, lon_b, lat_b))
    h = np.sin((lat_b - lat_a) / 2) ** 2 + np.cos(lat_a) * np.cos(lat_b) * np.sin((lon_b - lon_a) / 2) ** 2
    return 2 * EARTH_RADIUS_KM * np.arcsin(np.sqrt(np.clip(h, 0.0, 1.0)))


def planar_distance_km(x_a, y_a, x_b, y_b, unit_km: float) -> np.ndarray:
    """Euclidean distance in km between planar coordinates measured in units of ``unit_km`` km."""
    dx = np.asarray(x_b, dtype=float) - np.asarray(x_a, dtype=float)
    dy = np.asarray(y_b, dtype=float) - np.asarray(y_a, dtype=float)
    return np.hypot(dx, dy) * unit_km


@dataclass(frozen=True, eq=False)
class RoadNetwork:
    """A directed road network with per-edge length, class and nominal flow.

    Parameters
    ----------
    name
        Human-readable name (for reports).
    node_ids
        Original node numbers, shape (n_nodes,), int64, unique.
    tail, head
        Edge end points as node indices, shape (n_edges,), int64.
    length_km
        Physical edge length, km, > 0.
    edge_class
        Road-class index per edge into ``class_names``, int64.
    class_names
        Names of the road classes (for instance ``("two-lane", "three-lane")``).
    nominal_flow_veh_h
        Non-delivering vehicle flow per edge, veh/h, >= 0.
    through
        Per node: may trucks pass through it? (False for TNTP zone centroids below
        ``<FIRST THRU NODE>``; such nodes may still be destinations.)
    capacity_veh_h
        Per-edge capacity (informational; used by scenario rules), or NaN.
    xy
        Node coordinates for plotting, shape (n_nodes, 2), or None.
    """

    name: str
    node_ids: np.ndarray
    tail: np.ndarray
    head: np.ndarray
    length_km: np.ndarray
    edge_class: np.ndarray
    class_names: tuple[str, ...]
    nominal_flow_veh_h: np.ndarray
    through: np.ndarray
    capacity_veh_h: np.ndarray | None = None
    xy: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        where = f"network {self.name!r}"
        if not isinstance(self.name, str):
            raise InputError(f"{where}: the name must be a string")

        def arr(name, dtype):
            # a copy: the caller's array stays writable, and writing to it (or to a view of
            # it) later cannot change the validated network
            raw = getattr(self, name)
            try:
                src = np.asarray(raw)
                if src.dtype.kind in "OSUV" or dtype is bool and src.dtype.kind not in "bi" \
                        or dtype is np.int64 and src.dtype.kind == "b":
                    raise TypeError(src.dtype)
                if dtype is np.int64 and src.dtype.kind == "f" and not (
                        np.all(np.isfinite(src)) and np.all(src == np.round(src)) and np.all(np.abs(src) < 2**62)):
                    raise TypeError("not whole numbers")
                a = np.array(src, dtype=dtype, order="C", copy=True)
            except (TypeError, ValueError, OverflowError) as err:
                what = {np.int64: "integers", np.float64: "numbers", bool: "booleans"}[dtype]
                raise InputError(f"{where}: {name} is not an array of {what} ({err})") from err
            a.setflags(write=False)
            object.__setattr__(self, name, a)
            return a

        node_ids = arr("node_ids", np.int64)
        tail, head = arr("tail", np.int64), arr("head", np.int64)
        length = arr("length_km", np.float64)
        cls = arr("edge_class", np.int64)
        f0 = arr("nominal_flow_veh_h", np.float64)
        through = arr("through", bool)
        n, m = node_ids.size, tail.size
        if tail.ndim != 1:
            raise InputError(f"{where}: tail has shape {tail.shape}, expected one dimension")
        if node_ids.ndim != 1 or unique(node_ids).size != n:
            raise InputError(f"{where}: node ids must be unique")
        for nm, a, size in (("head", head, m), ("length_km", length, m), ("edge_class", cls, m),
                            ("nominal_flow_veh_h", f0, m), ("through", through, n)):
            if a.shape != (size,):
                raise InputError(f"{where}: {nm} has shape {a.shape}, expected ({size},)")
        if m and (tail.min() < 0 or head.min() < 0 or tail.max() >= n or head.max() >= n):
            raise InputError(f"{where}: edge end points must be node indices in [0, {n})")
        if np.any(tail == head):
            e = int(np.flatnonzero(tail == head)[0])
            raise InputError(f"{where}: edge {self.edge_label(e)} is a self-loop")
        if not np.all(np.isfinite(length)) or np.any(length <= 0):
            e = int(np.flatnonzero(~(np.isfinite(length) & (length > 0)))[0])
            raise InputError(f"{where}: edge {self.edge_label(e)} has length {float(length[e])!r} km, expected > 0")
        if np.any(length > MAX_LENGTH_KM):
            e = int(np.argmax(length))
            raise InputError(f"{where}: edge {self.edge_label(e)} has length {float(length[e]):g} km, expected at most "
                             f"{MAX_LENGTH_KM:g} km (a length unit mistaken?)")
        if not np.all(np.isfinite(f0)) or np.any(f0 < 0):
            e = int(np.flatnonzero(~(np.isfinite(f0) & (f0 >= 0)))[0])
            raise InputError(f"{where}: edge {self.edge_label(e)} has nominal flow {float(f0[e])!r} veh/h, expected >= 0")
        if np.any(f0 > MAX_RATE_H):
            e = int(np.argmax(f0))
            raise InputError(f"{where}: edge {self.edge_label(e)} has nominal flow {float(f0[e]):g} veh/h, expected at "
                             f"most {MAX_RATE_H:g}")
        names = self.class_names
        if isinstance(names, str) or not all(isinstance(c, str) and c for c in names) \
                or len(set(names)) != len(names):
            raise InputError(f"{where}: class_names is {names!r}, expected distinct non-empty class names")
        object.__setattr__(self, "class_names", tuple(names))
        if m and (cls.min() < 0 or cls.max() >= len(self.class_names)):
            raise InputError(f"{where}: edge class index outside 0..{len(self.class_names) - 1}")
        if self.capacity_veh_h is not None:
            cap = arr("capacity_veh_h", np.float64)
            if cap.shape != (m,):
                raise InputError(f"{where}: capacity_veh_h has shape {cap.shape}, expected ({m},)")
        if self.xy is not None:
            xy = arr("xy", np.float64)
            if xy.shape != (n, 2):
                raise InputError(f"{where}: xy has shape {xy.shape}, expected ({n}, 2)")

    # ------------------------------------------------------------------ sizes and lookups
    @property
    def n_nodes(self) -> int:
        return int(self.node_ids.size)

    @property
    def n_edges(self) -> int:
        return int(self.tail.size)

    @cached_property
    def node_index(self) -> dict[int, int]:
        """Original node number -> node index."""
        return {int(v): i for i, v in enumerate(self.node_ids)}

    def index_of(self, node_id: int) -> int:
        """Node index of an original node number (InputError if there is none)."""
        try:
            return self.node_index[int(node_id)]
        except KeyError as err:
            raise InputError(f"network {self.name!r}: no node {node_id}") from err

    def edge_label(self, e: int) -> str:
        return f"{int(self.node_ids[self.tail[e]])}->{int(self.node_ids[self.head[e]])}"

    # ------------------------------------------------------------------ sparse structure
    @cached_property
    def incidence(self) -> sp.csr_matrix:
        """Node-edge incidence, shape (n_nodes, n_edges): +1 at the head, -1 at the tail.

        ``incidence @ x`` is inflow minus outflow at every node.
        """
        m = self.n_edges
        rows = np.concatenate([self.head, self.tail])
        cols = np.concatenate([np.arange(m), np.arange(m)])
        vals = np.concatenate([np.ones(m), -np.ones(m)])
        return sp.csr_matrix((vals, (rows, cols)), shape=(self.n_nodes, m))

    @cached_property
    def out_csr(self) -> tuple[np.ndarray, np.ndarray]:
        """Outgoing adjacency in CSR form: ``(indptr, edge_ids)``; edges of node v are
        ``edge_ids[indptr[v]:indptr[v+1]]`` sorted by head."""
        order = np.lexsort((self.head, self.tail))
        indptr = np.zeros(self.n_nodes + 1, dtype=np.int64)
        np.add.at(indptr, self.tail + 1, 1)
        return np.cumsum(indptr), order.astype(np.int64)

    def truck_usable(self, hub: int) -> np.ndarray:
        """Edges a hub-rooted truck path may use: never into the hub (paths are simple) and
        never out of a non-through node (a zone) other than the hub. Boolean, (n_edges,)."""
        return (self.head != hub) & (self.through[self.tail] | (self.tail == hub))

    def truck_reach(self, hub: int, sources: np.ndarray | None = None, *, reverse: bool = False) -> np.ndarray:
        """Nodes reachable from ``sources`` along the :meth:`truck_usable` edges of ``hub``.

        Parameters
        ----------
        hub
            The hub whose usable edges are searched.
        sources
            Node indices to start from (default: the hub itself).
        reverse
            Follow the edges backwards: the nodes from which some source is reachable.

        Returns
        -------
        numpy.ndarray
            Boolean mask, shape (n_nodes,), sources included; a fresh array.
        """
        n = self.n_nodes
        if sources is None:  # from the hub: depends on the network alone, kept
            key = ("truck-reach", int(hub), bool(reverse))
            if key not in self._cache:
                self._cache[key] = _readonly(self.truck_reach(hub, [hub], reverse=reverse))
            return self._cache[key].copy()
        indptr, heads = self._truck_graph(int(hub), bool(reverse))
        src = unique(np.asarray(sources, dtype=index_dtype(n + 1)))
        # one virtual node n, linked to every source, makes a multi-source search one BFS;
        # its row is the last one, so the cached rows are reused as they are (no sorting)
        ptr = np.append(indptr, indptr[-1] + src.size)
        graph = sp.csr_matrix((np.ones(ptr[-1]), np.concatenate([heads, src]), ptr), shape=(n + 1, n + 1))
        order = sp.csgraph.breadth_first_order(graph, n, directed=True, return_predecessors=False)
        mask = np.zeros(n + 1, dtype=bool)
        mask[order] = True
        return mask[:n]

    def _truck_graph(self, hub: int, reverse: bool) -> tuple[np.ndarray, np.ndarray]:
        """CSR rows (``indptr`` of n + 1 entries, column indices) of the usable edges of
        ``hub``, parallel edges merged, reversed on request; cached (the network is frozen)."""
        key = ("truck-graph", hub, reverse)
        graph = self._cache.get(key)
        if graph is None:
            n = self.n_nodes
            usable = self.truck_usable(hub)
            t, h = (self.head, self.tail) if reverse else (self.tail, self.head)
            pairs = unique(t[usable] * n + h[usable])  # sorted: canonical CSR rows
            indptr = np.zeros(n + 1, dtype=np.int64)
            np.cumsum(np.bincount(pairs // n, minlength=n), out=indptr[1:])
            idx = index_dtype(n + 1, pairs.size + n)  # as scipy would store them: no conversion per search
            graph = (_readonly(indptr.astype(idx)), _readonly((pairs % n).astype(idx)))
            self._cache[key] = graph
        return graph

    def adjacency(self, weights: np.ndarray | None = None) -> sp.csr_matrix:
        """Node-by-node sparse adjacency with edge ``weights`` (default 1)."""
        w = np.ones(self.n_edges) if weights is None else np.asarray(weights, dtype=float)
        return sp.csr_matrix((w, (self.tail, self.head)), shape=(self.n_nodes, self.n_nodes))
