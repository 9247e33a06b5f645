"""Readers for TNTP network files (``_net``, ``_node``, ``_flow``) and node GeoJSON.

TNTP is the plain-text format of the *Transportation Networks for Research* repository.
The readers return raw tables (original node numbers, the file's units) aligned per link
in a frozen :class:`TntpNetwork`; turning them into a :class:`bimodal.network.RoadNetwork`
(0-based indices, km, road classes) is the scenario layer's job.

Variants handled (all occur in the pinned files):

* metadata lines ``<NAME> value`` up to ``<END OF METADATA>``; ``~`` starts a comment line;
* rows with or without a trailing ``;``; tabs and spaces as separators;
* node files with any header spelling (``Node X Y ;``, ``node X Y``) or no header, and
  Anaheim's GeoJSON (``properties.id`` + ``Point`` coordinates);
* flow files with a bare ``From To Volume Cost`` header or with TNTP metadata (``-1``
  counts) followed by ``Tail Head Volume Cost ;`` rows.

Malformed input raises :class:`bimodal.errors.InputError` with one line
``"<file>:<line>: <what is wrong> (expected <what>)"``.
"""

from __future__ import annotations

import json
import re
import warnings
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

import numpy as np

from .errors import InputError

__all__ = [
    "NET_COLUMNS",
    "TntpNetwork",
    "read_net",
    "read_nodes",
    "read_flows",
    "load_tntp",
]

#: The ten columns of a TNTP ``_net`` row, in file order.
NET_COLUMNS: tuple[str, ...] = (
    "init_node", "term_node", "capacity", "length", "free_flow_time",
    "b", "power", "speed", "toll", "link_type",
)
_INT_NET_COLUMNS = ("init_node", "term_node", "link_type")
_FLOW_COLUMNS: tuple[str, ...] = ("tail", "head", "volume", "cost")
_REQUIRED_NET_METADATA = ("NUMBER OF ZONES", "NUMBER OF NODES", "FIRST THRU NODE", "NUMBER OF LINKS")
_META_RE = re.compile(r"^\s*<([^<>]+)>(.*)$")
_END_OF_METADATA = "END OF METADATA"

StrPath = str | PathLike[str]


# ---------------------------------------------------------------------------- data class
@dataclass(frozen=True, eq=False)
class TntpNetwork:
    """Raw tables of one TNTP network, numpy arrays aligned per link (file order).

    Parameters
    ----------
    name
        Network name (for reports).
    metadata
        The ``_net`` file's metadata, ``<NAME>`` without brackets -> value string.
    n_zones, first_thru_node
        ``<NUMBER OF ZONES>`` and ``<FIRST THRU NODE>``: nodes numbered below
        ``first_thru_node`` are zone centroids that traffic must not pass through.
    init_node, term_node
        Link end points as original node numbers, int64, shape (n_links,).
    capacity, length, free_flow_time, b, power, speed, toll
        The ``_net`` columns as floats, in the file's units.
    link_type
        The ``_net`` link type, int64.
    node_ids
        Node numbers from the node file, sorted, or None without a node file.
    node_xy
        Node coordinates aligned with ``node_ids``, shape (n_nodes, 2): x/y or lon/lat
        as in the file, or None.
    flow
        Best-known link volume (veh/h) aligned to the links, NaN for links the flow file
        does not list, or None without a flow file.
    flow_cost
        Link cost from the flow file aligned to the links (NaN if missing), or None.
    sources
        Role (``"net"``, ``"node"``, ``"flow"``) -> path of the file read.
    """

    name: str
    metadata: Mapping[str, str]
    n_zones: int
    first_thru_node: int
    init_node: np.ndarray
    term_node: np.ndarray
    capacity: np.ndarray
    length: np.ndarray
    free_flow_time: np.ndarray
    b: np.ndarray
    power: np.ndarray
    speed: np.ndarray
    toll: np.ndarray
    link_type: np.ndarray
    node_ids: np.ndarray | None = None
    node_xy: np.ndarray | None = None
    flow: np.ndarray | None = None
    flow_cost: np.ndarray | None = None
    sources: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        def freeze(name: str, dtype, optional: bool = False) -> None:
            value = getattr(self, name)
            if value is None and optional:
                return
            a = np.array(value, dtype=dtype)  # a private copy, so freezing cannot alias caller data
            a.setflags(write=False)
            object.__setattr__(self, name, a)

        for nm in ("init_node", "term_node", "link_type"):
            freeze(nm, np.int64)
        for nm in ("capacity", "length", "free_flow_time", "b", "power", "speed", "toll"):
            freeze(nm, np.float64)
        freeze("node_ids", np.int64, optional=True)
        freeze("node_xy", np.float64, optional=True)
        freeze("flow", np.float64, optional=True)
        freeze("flow_cost", np.float64, optional=True)
        object.__setattr__(self, "metadata", MappingProxyType(dict(self.metadata)))
        object.__setattr__(self, "sources", MappingProxyType(dict(self.sources)))
        m = self.init_node.shape
        for nm in NET_COLUMNS[1:] + ("flow", "flow_cost"):
            a = getattr(self, nm)
            if a is not None and a.shape != m:
                raise InputError(f"network {self.name!r}: {nm} has shape {a.shape}, expected {m}")
        if (self.node_ids is None) != (self.node_xy is None):
            raise InputError(f"network {self.name!r}: node_ids and node_xy must both be given or both be None")
        if self.node_xy is not None and self.node_xy.shape != (self.node_ids.size, 2):
            raise InputError(
                f"network {self.name!r}: node_xy has shape {self.node_xy.shape}, expected ({self.node_ids.size}, 2)"
            )

    @property
    def n_links(self) -> int:
        """Number of links (rows of the ``_net`` file)."""
        return int(self.init_node.size)

    @property
    def n_nodes(self) -> int:
        """Number of nodes: from the node file if read, else ``<NUMBER OF NODES>``."""
        if self.node_ids is not None:
            return int(self.node_ids.size)
        if "NUMBER OF NODES" in self.metadata:
            return int(self.metadata["NUMBER OF NODES"].replace(";", " ").split()[0])
        return int(np.unique(np.concatenate([self.init_node, self.term_node])).size)

    @property
    def links_without_flow(self) -> np.ndarray:
        """Indices of links the flow file does not list (empty without a flow file)."""
        if self.flow is None:
            return np.zeros(0, dtype=np.int64)
        return np.flatnonzero(np.isnan(self.flow))


# ---------------------------------------------------------------------------- low level
def _read_lines(path: StrPath) -> tuple[str, list[str]]:
    """Read a text file; return (display name, lines). Unreadable -> InputError."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as err:
        raise InputError(f"{p}: cannot read file: {err.strerror or err} (expected a readable TNTP file)") from err
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = data.decode("latin-1")  # every byte decodes; bad values are caught per field
    return str(p), text.splitlines()


def _is_skippable(stripped: str) -> bool:
    return not stripped or stripped[0] == "~"


def _parse_metadata(where: str, lines: list[str], start: int = 0) -> tuple[dict[str, str], dict[str, int], int]:
    """Parse ``<NAME> value`` lines from ``start`` up to ``<END OF METADATA>``.

    Returns (metadata, 1-based line number per key, index of the first line after the end
    marker).
    """
    meta: dict[str, str] = {}
    where_line: dict[str, int] = {}
    last = start
    for i in range(start, len(lines)):
        s = lines[i].strip()
        if _is_skippable(s):
            continue
        last = i
        match = _META_RE.match(s)
        if match is None:
            raise InputError(
                f"{where}:{i + 1}: {_show(s)} is not a metadata line "
                f"(expected '<NAME> value' lines up to <{_END_OF_METADATA}>)"
            )
        key, value = match.group(1).strip().upper(), match.group(2).strip()
        if key == _END_OF_METADATA:
            return meta, where_line, i + 1
        if key in meta:
            raise InputError(f"{where}:{i + 1}: duplicate metadata <{key}> (expected each name once)")
        meta[key] = value
        where_line[key] = i + 1
    raise InputError(
        f"{where}:{last + 1}: missing <{_END_OF_METADATA}> (expected it after the metadata lines)"
    )


def _meta_int(where: str, meta: Mapping[str, str], lines: Mapping[str, int], key: str) -> int:
    value = meta[key]
    try:
        return int(value.replace(";", " ").split()[0])  # "24", "24 ;" and "24\t\t" all occur
    except (ValueError, IndexError) as err:
        raise InputError(
            f"{where}:{lines[key]}: <{key}> {_show(value)} is not an integer (expected a whole number)"
        ) from err


def _show(text: str, limit: int = 40) -> str:
    """A short quoted excerpt of ``text`` for messages."""
    return repr(text if len(text) <= limit else text[: limit - 3] + "...")


def _split_row(s: str) -> list[str]:
    if s.endswith(";"):
        s = s[:-1]
    return s.split()


def _looks_numeric(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _read_rows(
    where: str, lines: list[str], start: int, columns: tuple[str, ...], what: str
) -> tuple[np.ndarray, np.ndarray]:
    """Numeric rows from ``lines[start:]`` -> (values (n, k) float64, 1-based line numbers).

    Validation is per line (column count); conversion is one numpy call on all tokens.
    """
    k = len(columns)
    tokens: list[str] = []
    line_no: list[int] = []
    for i in range(start, len(lines)):
        s = lines[i].strip()
        if _is_skippable(s):
            continue
        parts = _split_row(s)
        if len(parts) != k:
            raise InputError(
                f"{where}:{i + 1}: {len(parts)} columns in {what} row "
                f"(expected {k}: {' '.join(columns)}, optionally ending with ';')"
            )
        tokens.extend(parts)
        line_no.append(i + 1)
    lines_arr = np.asarray(line_no, dtype=np.int64)
    if not tokens:
        return np.zeros((0, k)), lines_arr
    try:
        values = np.array(tokens, dtype=np.float64)
    except ValueError:
        values = None
    if values is not None:
        bad = ~np.isfinite(values)
        if not bad.any():
            return values.reshape(-1, k), lines_arr
        first = int(np.flatnonzero(bad)[0])
    else:  # error path only: find the first token numpy could not convert
        first = next(j for j, t in enumerate(tokens) if not _looks_numeric(t))
    raise InputError(
        f"{where}:{line_no[first // k]}: {columns[first % k]} {_show(tokens[first])} is not a finite number "
        f"(expected a number)"
    )


def _check_integral(where: str, values: np.ndarray, line_no: np.ndarray, name: str) -> np.ndarray:
    """Integer column check; returns int64."""
    bad = values != np.round(values)
    if bad.any():
        j = int(np.flatnonzero(bad)[0])
        raise InputError(f"{where}:{line_no[j]}: {name} {float(values[j])!r} is not an integer (expected a whole number)")
    return values.astype(np.int64)


# ---------------------------------------------------------------------------- _net files
def _read_net(path: StrPath) -> tuple[str, dict[str, str], dict[str, int], dict[str, np.ndarray], np.ndarray]:
    where, lines = _read_lines(path)
    meta, meta_line, body = _parse_metadata(where, lines)
    end_line = body  # 1-based line of <END OF METADATA>
    for key in _REQUIRED_NET_METADATA:
        if key not in meta:
            raise InputError(f"{where}:{end_line}: missing <{key}> metadata (expected it before <{_END_OF_METADATA}>)")
    counts = {key: _meta_int(where, meta, meta_line, key) for key in _REQUIRED_NET_METADATA}
    values, line_no = _read_rows(where, lines, body, NET_COLUMNS, "link")
    n_links = values.shape[0]
    if n_links != counts["NUMBER OF LINKS"]:
        raise InputError(
            f"{where}:{meta_line['NUMBER OF LINKS']}: <NUMBER OF LINKS> is {counts['NUMBER OF LINKS']} "
            f"but the file has {n_links} link rows (expected the two to match)"
        )
    cols: dict[str, np.ndarray] = {}
    for j, name in enumerate(NET_COLUMNS):
        col = np.ascontiguousarray(values[:, j])
        cols[name] = _check_integral(where, col, line_no, name) if name in _INT_NET_COLUMNS else col
    if n_links:
        used = np.unique(np.concatenate([cols["init_node"], cols["term_node"]]))
        if used.size > counts["NUMBER OF NODES"]:
            raise InputError(
                f"{where}:{meta_line['NUMBER OF NODES']}: links use {used.size} distinct nodes but "
                f"<NUMBER OF NODES> is {counts['NUMBER OF NODES']} (expected at most that many)"
            )
    return where, meta, counts, cols, line_no


def read_net(path: StrPath) -> tuple[dict[str, str], dict[str, np.ndarray]]:
    """Read a TNTP ``_net`` file.

    Parameters
    ----------
    path
        The ``_net.tntp`` file.

    Returns
    -------
    metadata : dict
        ``<NAME>`` (without brackets, upper case) -> value string.
    columns : dict
        :data:`NET_COLUMNS` -> array per link (int64 for node numbers and link type,
        float64 otherwise).

    Raises
    ------
    InputError
        ``"<file>:<line>: ..."`` for missing metadata, a wrong column count, a value that
        is not a number, or a ``<NUMBER OF LINKS>`` that does not match the rows.
    """
    _, meta, _, cols, _ = _read_net(path)
    return meta, cols


# ---------------------------------------------------------------------------- node files
_NODE_NAMES = ("node", "nodes", "id", "node_id", "nodeid", "n")
_X_NAMES = ("x", "lon", "long", "longitude", "x_coord", "xcoord")
_Y_NAMES = ("y", "lat", "latitude", "y_coord", "ycoord")


def _pick(header: list[str], names: tuple[str, ...], default: int) -> int:
    low = [h.lower() for h in header]
    for name in names:
        if name in low:
            return low.index(name)
    return default


def _read_nodes_tntp(where: str, lines: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    start = 0
    while start < len(lines) and _is_skippable(lines[start].strip()):
        start += 1
    if start < len(lines) and lines[start].lstrip().startswith("<"):
        _, _, start = _parse_metadata(where, lines, start)  # tolerate a metadata block
        while start < len(lines) and _is_skippable(lines[start].strip()):
            start += 1
    if start >= len(lines):
        raise InputError(f"{where}:{max(len(lines), 1)}: no node rows (expected 'node x y' rows)")
    first = _split_row(lines[start].strip())
    if first and not _looks_numeric(first[0]):
        header = tuple(first)
        body = start + 1
    else:  # no header: node, x, y (and possibly more)
        header = ("node", "x", "y") + tuple(f"column{j + 1}" for j in range(3, len(first)))
        body = start
    if len(header) < 3:
        raise InputError(
            f"{where}:{start + 1}: node header has {len(header)} columns (expected at least 3: node x y)"
        )
    values, line_no = _read_rows(where, lines, body, header, "node")
    if values.shape[0] == 0:
        raise InputError(f"{where}:{len(lines)}: no node rows (expected 'node x y' rows)")
    jn, jx, jy = _pick(list(header), _NODE_NAMES, 0), _pick(list(header), _X_NAMES, 1), _pick(list(header), _Y_NAMES, 2)
    ids = _check_integral(where, np.ascontiguousarray(values[:, jn]), line_no, header[jn])
    return ids, np.column_stack([values[:, jx], values[:, jy]]), line_no


def _feature_lines(text: str, n: int) -> list[int]:
    """1-based line of each ``"Feature"`` object (for messages; 1 where not found)."""
    found = [text.count("\n", 0, m.start()) + 1 for m in re.finditer(r'"type"\s*:\s*"Feature"', text)]
    return found + [1] * (n - len(found)) if len(found) < n else found


def _read_nodes_geojson(where: str, path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{where}:1: cannot read file: {err} (expected a UTF-8 GeoJSON file)") from err
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise InputError(f"{where}:{err.lineno}: invalid JSON: {err.msg} (expected a GeoJSON FeatureCollection)") from err
    features = data.get("features") if isinstance(data, dict) else None
    if not isinstance(features, list) or not features:
        raise InputError(f"{where}:1: no 'features' list (expected a GeoJSON FeatureCollection of Point nodes)")
    at = _feature_lines(text, len(features))
    ids: list[int] = []
    xy: list[tuple[float, float]] = []
    for k, feat in enumerate(features):
        props = feat.get("properties") if isinstance(feat, dict) else None
        geom = feat.get("geometry") if isinstance(feat, dict) else None
        props = props if isinstance(props, dict) else {}
        node = next((props[key] for key in ("id", "ID", "Id", "node", "Node", "node_id") if key in props),
                    feat.get("id") if isinstance(feat, dict) else None)
        if isinstance(node, str) and node.strip().lstrip("-").isdigit():
            node = int(node)
        if isinstance(node, float) and node.is_integer():
            node = int(node)
        if not isinstance(node, int) or isinstance(node, bool):
            raise InputError(f"{where}:{at[k]}: feature {k + 1} has node id {node!r} (expected an integer properties.id)")
        coords = geom.get("coordinates") if isinstance(geom, dict) else None
        if (not isinstance(geom, dict) or geom.get("type") != "Point" or not isinstance(coords, list)
                or len(coords) < 2 or not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in coords[:2])
                or not np.all(np.isfinite(coords[:2]))):
            raise InputError(
                f"{where}:{at[k]}: node {node} has geometry {_show(json.dumps(geom))} "
                f"(expected a Point with [lon, lat] coordinates)"
            )
        ids.append(node)
        xy.append((float(coords[0]), float(coords[1])))
    return np.asarray(ids, dtype=np.int64), np.asarray(xy, dtype=np.float64), np.asarray(at, dtype=np.int64)


def read_nodes(path: StrPath) -> tuple[np.ndarray, np.ndarray]:
    """Read node coordinates from a TNTP ``_node`` file or a GeoJSON file.

    TNTP node files may use any header spelling (``Node X Y ;``, ``node X Y``, ``lon``,
    ``lat``) or none, with or without ``;``. GeoJSON (``.geojson``/``.json``, or content
    starting with ``{``) takes the node number from ``properties.id`` and the coordinates
    from a ``Point`` geometry.

    Returns
    -------
    node_ids : ndarray of int64, shape (n,)
        Node numbers, sorted.
    xy : ndarray of float64, shape (n, 2)
        Coordinates aligned with ``node_ids`` (x/y or lon/lat as in the file).

    Raises
    ------
    InputError
        ``"<file>:<line>: ..."`` for wrong column counts, non-numeric values, missing
        coordinates or a duplicate node.
    """
    p = Path(path)
    where, lines = _read_lines(p)
    is_json = p.suffix.lower() in (".geojson", ".json") or next(
        (ln.lstrip().startswith("{") for ln in lines if ln.strip()), False)
    if is_json:
        ids, xy, line_no = _read_nodes_geojson(where, p)
    else:
        ids, xy, line_no = _read_nodes_tntp(where, lines)
    order = np.argsort(ids, kind="stable")
    sorted_ids = ids[order]
    dup = np.flatnonzero(sorted_ids[1:] == sorted_ids[:-1])
    if dup.size:
        j = order[dup + 1]  # the later occurrences
        j = int(j[np.argmin(line_no[j])])
        raise InputError(f"{where}:{line_no[j]}: duplicate node {ids[j]} (expected each node once)")
    return sorted_ids, xy[order]


# ---------------------------------------------------------------------------- flow files
def _read_flows(path: StrPath) -> tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    where, lines = _read_lines(path)
    start = 0
    while start < len(lines) and _is_skippable(lines[start].strip()):
        start += 1
    meta: dict[str, str] = {}
    meta_line: dict[str, int] = {}
    if start < len(lines) and lines[start].lstrip().startswith("<"):
        meta, meta_line, start = _parse_metadata(where, lines, start)
        while start < len(lines) and _is_skippable(lines[start].strip()):
            start += 1
    columns = _FLOW_COLUMNS
    if start < len(lines):
        first = _split_row(lines[start].strip())
        if first and not _looks_numeric(first[0]):
            if len(first) != 4:
                raise InputError(
                    f"{where}:{start + 1}: flow header has {len(first)} columns "
                    f"(expected 4: From To Volume Cost, or Tail Head Volume Cost)"
                )
            start += 1
    values, line_no = _read_rows(where, lines, start, columns, "flow")
    n = values.shape[0]
    if "NUMBER OF LINKS" in meta:
        declared = _meta_int(where, meta, meta_line, "NUMBER OF LINKS")
        if declared >= 0 and declared != n:  # -1 means "not stated"
            raise InputError(
                f"{where}:{meta_line['NUMBER OF LINKS']}: <NUMBER OF LINKS> is {declared} "
                f"but the file has {n} flow rows (expected the two to match, or -1)"
            )
    tail = _check_integral(where, np.ascontiguousarray(values[:, 0]), line_no, "tail")
    head = _check_integral(where, np.ascontiguousarray(values[:, 1]), line_no, "head")
    volume = np.ascontiguousarray(values[:, 2])
    cost = np.ascontiguousarray(values[:, 3])
    if np.any(volume < 0):
        j = int(np.flatnonzero(volume < 0)[0])
        raise InputError(f"{where}:{line_no[j]}: volume {float(volume[j])!r} is negative (expected >= 0 veh/h)")
    return where, tail, head, volume, cost, line_no


def read_flows(path: StrPath) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Read a TNTP ``_flow`` file (either layout).

    Returns
    -------
    tail, head : ndarray of int64
        Link end points (original node numbers), in file order.
    volume : ndarray of float64
        Link volume, veh/h.
    cost : ndarray of float64
        Link cost as given in the file.

    Raises
    ------
    InputError
        ``"<file>:<line>: ..."`` for a wrong column count, a value that is not a number,
        a negative volume or a ``<NUMBER OF LINKS>`` that does not match the rows.
    """
    _, tail, head, volume, cost, _ = _read_flows(path)
    return tail, head, volume, cost


# ---------------------------------------------------------------------------- assembly
def _default_name(net: StrPath) -> str:
    stem = Path(net).name
    for suffix in (".txt", ".tntp"):  # "x_net.tntp.txt" and "x_net.tntp" both name "x"
        if stem.lower().endswith(suffix):
            stem = stem[: -len(suffix)]
    return re.sub(r"_net$", "", stem, flags=re.IGNORECASE)


def load_tntp(
    net: StrPath,
    nodes: StrPath | None = None,
    flows: StrPath | None = None,
    name: str | None = None,
) -> TntpNetwork:
    """Read a TNTP network with its optional node and flow files.

    Parameters
    ----------
    net
        The ``_net.tntp`` file.
    nodes
        A ``_node.tntp`` or node GeoJSON file; every link end point must be listed.
    flows
        A ``_flow.tntp`` file; its rows are aligned to the links by (tail, head). Links it
        does not list get NaN flow (with a warning naming the count and an example).
    name
        Network name; default: the net file name without ``_net.tntp``.

    Returns
    -------
    TntpNetwork

    Raises
    ------
    InputError
        Malformed files (see :func:`read_net`, :func:`read_nodes`, :func:`read_flows`),
        a link with a node missing from the node file, a flow row for a link the network
        does not have, a link listed twice in the flow file, or duplicate links when
        flows must be aligned.
    """
    where, meta, counts, cols, link_line = _read_net(net)
    sources = {"net": where}
    init, term = cols["init_node"], cols["term_node"]
    node_ids = node_xy = None
    if nodes is not None:
        node_ids, node_xy = read_nodes(nodes)
        sources["node"] = str(Path(nodes))
        ends = np.concatenate([init, term])
        pos = np.clip(np.searchsorted(node_ids, ends), 0, node_ids.size - 1)
        missing = node_ids[pos] != ends
        if missing.any():
            j = int(np.flatnonzero(missing)[0])
            link = j % init.size
            raise InputError(
                f"{where}:{link_line[link]}: link {init[link]}->{term[link]} uses unknown node {ends[j]} "
                f"(expected a node listed in {sources['node']})"
            )
    flow = flow_cost = None
    if flows is not None:
        flow, flow_cost = _align_flows(where, init, term, link_line, flows)
        sources["flow"] = str(Path(flows))
    return TntpNetwork(
        name=name if name is not None else _default_name(net),
        metadata=meta,
        n_zones=counts["NUMBER OF ZONES"],
        first_thru_node=counts["FIRST THRU NODE"],
        init_node=init,
        term_node=term,
        capacity=cols["capacity"],
        length=cols["length"],
        free_flow_time=cols["free_flow_time"],
        b=cols["b"],
        power=cols["power"],
        speed=cols["speed"],
        toll=cols["toll"],
        link_type=cols["link_type"],
        node_ids=node_ids,
        node_xy=node_xy,
        flow=flow,
        flow_cost=flow_cost,
        sources=sources,
    )


def _align_flows(
    net_where: str, init: np.ndarray, term: np.ndarray, link_line: np.ndarray, flows: StrPath
) -> tuple[np.ndarray, np.ndarray]:
    """Flow file rows -> (volume, cost) per link by (tail, head), NaN where not listed."""
    fwhere, tail, head, volume, cost, flow_line = _read_flows(flows)
    m = init.size
    lo = min(int(init.min(initial=0)), int(tail.min(initial=0)), 0)
    base = max(int(init.max(initial=0)), int(term.max(initial=0)), int(tail.max(initial=0)),
               int(head.max(initial=0))) - lo + 1
    # One int64 key per (tail, head) pair; node numbers are far below 2**31.
    link_key = (init - lo) * base + (term - lo)
    flow_key = (tail - lo) * base + (head - lo)
    order = np.argsort(link_key, kind="stable")
    sorted_keys = link_key[order]
    dup = np.flatnonzero(sorted_keys[1:] == sorted_keys[:-1])
    if dup.size:
        j = int(order[dup[0] + 1])
        raise InputError(
            f"{net_where}:{link_line[j]}: duplicate link {init[j]}->{term[j]} "
            f"(expected each tail-head pair once, so that flows can be aligned)"
        )
    forder = np.argsort(flow_key, kind="stable")
    fsorted = flow_key[forder]
    fdup = np.flatnonzero(fsorted[1:] == fsorted[:-1])
    if fdup.size:
        j = int(forder[fdup[0] + 1])
        raise InputError(f"{fwhere}:{flow_line[j]}: duplicate flow row for link {tail[j]}->{head[j]} "
                         f"(expected each link once)")
    pos = np.clip(np.searchsorted(sorted_keys, flow_key), 0, max(m - 1, 0))
    found = sorted_keys[pos] == flow_key if m else np.zeros(flow_key.size, dtype=bool)
    if not found.all():
        bad = np.flatnonzero(~found)
        j = int(bad[0])
        more = f" and {bad.size - 1} more rows" if bad.size > 1 else ""
        raise InputError(
            f"{fwhere}:{flow_line[j]}: flow row for link {tail[j]}->{head[j]}{more}, not a link of {net_where} "
            f"(expected only links of the network)"
        )
    link_of_row = order[pos]
    flow = np.full(m, np.nan)
    flow_cost = np.full(m, np.nan)
    flow[link_of_row] = volume
    flow_cost[link_of_row] = cost
    missing = np.flatnonzero(np.isnan(flow))
    if missing.size:
        e = int(missing[0])
        warnings.warn(
            f"{fwhere}: no flow for {missing.size} of {m} links (first: {init[e]}->{term[e]}, "
            f"{net_where}:{link_line[e]}); their flow is NaN",
            UserWarning,
            stacklevel=3,
        )
    return flow, flow_cost
