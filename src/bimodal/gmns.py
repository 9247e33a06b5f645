"""GMNS (the General Modeling Network Specification, zephyr-data-specs/GMNS): ``node.csv`` and
``link.csv`` in and out.

Reading (:func:`read_gmns`) gives the same raw tables as a TNTP network
(:class:`bimodal.tntp.TntpNetwork`, file units kept), so a scenario with
``[network] kind = "gmns"`` derives lengths, road classes and nominal flows by the very
rules of a TNTP one. Columns read:

``node.csv``
    ``node_id`` (integer), ``x_coord``, ``y_coord`` (in the CRS the scenario states in
    ``[network.coordinates]``; all empty: no coordinates), optional ``node_type``: nodes of
    type ``centroid`` are zone centroids that traffic does not pass through (:func:`centroids`).
``link.csv``
    ``from_node_id``, ``to_node_id``, ``length`` (the unit the scenario's
    ``[network.length]`` states; GMNS tools write metres); optional ``link_id``, ``dir_flag``
    (1 from->to, -1 to->from, 0 both ways: two links), ``lanes`` (default 1), ``capacity``
    (GMNS: veh/h **per lane**; the link's capacity is capacity x lanes), ``free_speed``,
    ``link_type``, the delay function ``vdf_fftt`` / ``vdf_alpha`` / ``vdf_beta`` (also
    spelled ``VDF_fftt1`` ..., as path4gmns does; default free-flow time length /
    free_speed, alpha 0.15, beta 4), and a flow column for ``best-known-flow`` rules:
    ``nominal_flow_veh_h`` (what :func:`write_gmns` writes), else ``ref_volume`` or ``volume``.

Writing (:func:`write_gmns`) puts a :class:`~bimodal.results.Plan` into a folder
``node.csv`` + ``link.csv`` with the plan's results as extra fields (GMNS allows any):
per link the truck flow, nominal flow, latency, its increase and whether the latency fit
was extrapolated; per node the demand, the parcels by truck and by drone, the drone
latency and whether it is a hub; and ``config.csv`` (GMNS' units: lengths in metres, and
``crs``, the coordinates' EPSG code where the scenario places them on the earth, else
empty). Reading that folder back gives the plan's network again (tests/test_gmns.py).
"""

from __future__ import annotations

import csv
import io
import itertools
import os
from pathlib import Path
from typing import Any

import numpy as np

from ._arrays import unique
from .errors import InputError
from .fileio import atomic_directory, csv_columns_text
from .tntp import TntpNetwork

__all__ = ["read_gmns", "centroids", "zone_nodes", "trips_to_nodes", "write_gmns", "LINK_RESULT_FIELDS",
           "NODE_RESULT_FIELDS"]

#: Plan results written as extra link fields.
LINK_RESULT_FIELDS = ("road_class", "nominal_flow_veh_h", "truck_flow_veh_h", "latency_min", "latency_increase_pct",
                      "outside_fit_domain")
#: Plan results written as extra node fields.
NODE_RESULT_FIELDS = ("hub", "demand_parcels_h", "truck_parcels_h", "drone_parcels_h", "drone_latency_min")

_FLOW_COLUMNS = ("nominal_flow_veh_h", "ref_volume", "volume")
_ALIASES = {"vdf_fftt": ("vdf_fftt", "vdf_fftt1"), "vdf_alpha": ("vdf_alpha", "vdf_alpha1"),
            "vdf_beta": ("vdf_beta", "vdf_beta1")}
#: The link file's columns read as numbers (any others, e.g. name or geometry, are skipped).
_LINK_NUMBERS = ("from_node_id", "to_node_id", "length", "lanes", "capacity", "free_speed", "link_type", "dir_flag",
                 *(a for v in _ALIASES.values() for a in v), *_FLOW_COLUMNS)


#: Bytes read and converted at once (about 15,000 link rows): bounds the memory of a read.
_BLOCK_BYTES = 1 << 20


class _Table:
    """A GMNS CSV file read block by block into columns: per column of ``numeric`` that the
    file has, the cells as float64 (NaN where empty or not a number) and a mask of the empty
    ones; per column of ``text``, the stripped cells. Header names are stripped, lower case.

    A block of whole lines without quotes, empty cells or anything but numbers in the
    columns read is converted by numpy's C reader (no Python object per row); any other
    block row by row with :mod:`csv`.
    """

    def __init__(self, path: Path, required: tuple[str, ...], what: str, numeric: tuple[str, ...] = (),
                 text: tuple[str, ...] = ()) -> None:
        self.path = path
        try:
            with open(path, "rb") as fh:
                self._read(fh, required, what, numeric, text)
        except OSError as err:
            raise InputError(f"{path}: cannot read GMNS {what} file ({err.strerror or err})") from err
        except UnicodeDecodeError:
            raise InputError(f"{path}: not UTF-8 text (byte {_bad_utf8_byte(path)}); GMNS files are UTF-8 "
                             "CSV") from None
        if not self.n_rows:
            raise InputError(f"{path}: no {what} rows")

    def _read(self, fh, required: tuple[str, ...], what: str, numeric: tuple[str, ...],
              text: tuple[str, ...]) -> None:
        head = fh.readline()
        if head.startswith(b"\xef\xbb\xbf"):
            head = head[3:]
        header = [h.strip() for h in next(csv.reader([head.decode("utf-8")]), [])]
        missing = [c for c in required if c not in {h.lower() for h in header}]
        if missing:
            raise InputError(f"{self.path}:1: GMNS {what} file lacks column(s) {', '.join(missing)} "
                             f"(has: {', '.join(header)})")
        self.names = [h.lower() for h in header]
        width = len(self.names)
        col = {nm: j for j, nm in enumerate(self.names)}  # a repeated name: its last column
        num = {nm: col[nm] for nm in dict.fromkeys(numeric) if nm in col}
        txt = {nm: col[nm] for nm in dict.fromkeys(text) if nm in col}
        values: dict[str, list[np.ndarray]] = {nm: [] for nm in num}
        empty: dict[str, list[np.ndarray]] = {nm: [] for nm in num}
        texts: dict[str, list[np.ndarray]] = {nm: [] for nm in txt}
        self.n_rows = 0
        for chunk in _blocks(fh):
            fast = _fast_block(chunk, list(num.values()), list(txt.values()))
            if fast is not None:
                v, t = fast
                for i, nm in enumerate(num):
                    values[nm].append(v[:, i])
                    empty[nm].append(np.zeros(v.shape[0], dtype=bool))
                for i, nm in enumerate(txt):
                    texts[nm].append(np.char.strip(t[:, i]))
                self.n_rows += v.shape[0] if num else t.shape[0]
                continue
            batch = [r for r in csv.reader(io.StringIO(chunk.decode("utf-8"), newline="")) if r]
            if not batch:
                continue
            if set(map(len, batch)) != {width}:  # short rows padded, long ones cut (as csv.DictReader)
                batch = [r[:width] + [""] * (width - len(r)) for r in batch]
            cells = list(zip(*batch))
            self.n_rows += len(batch)
            for nm, j in num.items():
                v, e = _numbers(cells[j])
                values[nm].append(v)
                empty[nm].append(e)
            for nm, j in txt.items():
                texts[nm].append(np.array([c.strip() for c in cells[j]], dtype=str))
        self._values = {nm: np.concatenate(v) if v else np.zeros(0) for nm, v in values.items()}
        self._empty = {nm: np.concatenate(e) if e else np.zeros(0, bool) for nm, e in empty.items()}
        self._text = {nm: np.concatenate(t) if t else np.zeros(0, dtype=str) for nm, t in texts.items()}
        self._all = set(col)

    def has(self, name: str) -> bool:
        """Whether the file has the column."""
        return name in self._all

    def values(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(float64 cells, NaN where empty or not a number; empty mask) of a ``numeric`` column."""
        return self._values[name], self._empty[name]

    def text(self, name: str) -> np.ndarray:
        """The stripped cells of a ``text`` column."""
        return self._text[name]

    def cell(self, name: str, row: int) -> str:
        """One stripped cell, read again from the file (for messages)."""
        j = len(self.names) - 1 - self.names[::-1].index(name)
        with open(self.path, encoding="utf-8-sig", newline="") as fh:
            rows = (r for r in itertools.islice(csv.reader(fh), 1, None) if r)
            r = next(itertools.islice(rows, row, None))
        return r[j].strip() if j < len(r) else ""


def _blocks(fh):
    """Blocks of whole lines (``\\r\\n`` as ``\\n``), none ending inside a quoted field."""
    tail = b""
    while True:
        block = fh.read(_BLOCK_BYTES)
        buf = tail + block
        if not block:
            if buf:
                yield buf if buf.endswith(b"\n") else buf + b"\n"
            return
        cut = buf.rfind(b"\n") + 1
        if cut == 0 or buf.count(b'"', 0, cut) % 2:  # no line end yet, or a quote still open
            tail = buf
            continue
        chunk, tail = buf[:cut], buf[cut:]
        yield chunk.replace(b"\r\n", b"\n") if b"\r" in chunk else chunk


def _fast_block(chunk: bytes, num: list[int], txt: list[int]) -> tuple[np.ndarray, np.ndarray] | None:
    """The columns ``num`` (float64) and ``txt`` (str) of a block of plain CSV rows by numpy's
    reader; None where the block needs the csv module: quotes, a lone ``\\r``, a blank line,
    an empty or non-numeric cell in ``num``, a short row (and messages come from that path)."""
    if b'"' in chunk or b"\r" in chunk or b"\n\n" in chunk or chunk.startswith(b"\n"):
        return None
    try:
        text = chunk.decode("utf-8")
        n_lines = chunk.count(b"\n")
        v = (np.loadtxt(io.StringIO(text), dtype=np.float64, delimiter=",", usecols=num, comments=None, ndmin=2)
             if num else np.zeros((n_lines, 0)))
        t = (np.loadtxt(io.StringIO(text), dtype=str, delimiter=",", usecols=txt, comments=None, ndmin=2)
             if txt else np.zeros((n_lines, 0), dtype=str))
    except (ValueError, UnicodeDecodeError):
        return None
    if v.shape[0] != n_lines or t.shape[0] != n_lines:
        return None
    return v, t


def _numbers(cells: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Cells -> (float64, NaN where empty or not a number; empty mask), as ``float`` reads them."""
    arr = np.asarray(cells, dtype=str)
    empty = arr == ""
    try:
        v = np.where(empty, "nan", arr).astype(np.float64)  # numpy parses as float() does
    except ValueError:  # a cell that is not a number, or blank but not empty: cell by cell
        v = np.full(len(cells), np.nan)
        for i, c in enumerate(cells):
            c = c.strip()
            empty[i] = c == ""
            try:
                v[i] = float(c) if c else np.nan
            except ValueError:
                pass
    return v, empty


def _bad_utf8_byte(path: Path) -> int:
    """Offset of the first byte that is not UTF-8 (error path)."""
    try:
        path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as err:
        return err.start
    return -1


def _column(table: _Table, names: tuple[str, ...], kind: type, default: Any = None,
            line0: int = 2) -> np.ndarray | None:
    """The first of ``names`` present, as an array of ``kind`` (``default`` for empty cells);
    None if no such column and no default."""
    name = next((n for n in names if table.has(n)), None)
    n = table.n_rows
    if name is None:
        return None if default is None else np.full(n, default, dtype=float if kind is float else np.int64)
    v, empty = table.values(name)
    fill = empty if default is not None else np.zeros(n, dtype=bool)
    with np.errstate(invalid="ignore"):
        bad = ~fill & (~np.isfinite(v) | ((v != np.round(v)) if kind is int else False))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"{table.path}:{line0 + i}: {name} {table.cell(name, i)!r} is not "
                         f"{'an integer' if kind is int else 'a number'}")
    out = np.where(fill, default if default is not None else 0, v)
    return out.astype(np.float64) if kind is float else np.round(out).astype(np.int64)


def read_gmns(node: str | os.PathLike[str] | None, link: str | os.PathLike[str], *, name: str = "gmns") -> TntpNetwork:
    """Read GMNS ``node.csv`` (optional: without it, no coordinates) and ``link.csv``.

    Returns the raw tables as a :class:`~bimodal.tntp.TntpNetwork` (the link's capacity is
    GMNS' per-lane capacity x lanes; links with ``dir_flag`` 0 become two links, the
    reverse one right after its row; no zones: every node may be passed through).

    Raises
    ------
    InputError
        ``"<file>:<line>: ..."`` for a missing column, a value that is not a number, a
        duplicate node, a link end that is not in the node file, a negative length,
        capacity or lane count.
    """
    lpath = Path(link)
    rows = _Table(lpath, ("from_node_id", "to_node_id", "length"), "link", numeric=_LINK_NUMBERS)
    a = _column(rows, ("from_node_id",), int)
    b = _column(rows, ("to_node_id",), int)
    length = _column(rows, ("length",), float)
    lanes = _column(rows, ("lanes",), float, 1.0)
    cap_lane = _column(rows, ("capacity",), float, np.nan)
    speed = _column(rows, ("free_speed",), float, np.nan)
    ltype = _column(rows, ("link_type",), int, 1)
    direction = _column(rows, ("dir_flag",), int, 1)
    fft = _column(rows, _ALIASES["vdf_fftt"], float, np.nan)
    alpha = _column(rows, _ALIASES["vdf_alpha"], float, 0.15)
    beta = _column(rows, _ALIASES["vdf_beta"], float, 4.0)
    flow = _column(rows, _FLOW_COLUMNS, float, None)
    for nm, arr in (("length", length), ("lanes", lanes), ("capacity", cap_lane)):
        bad = np.flatnonzero(arr < 0)
        if bad.size:
            raise InputError(f"{lpath}:{int(bad[0]) + 2}: {nm} {float(arr[bad[0]])!r} is negative (expected >= 0)")
    bad = np.flatnonzero(~np.isin(direction, (-1, 0, 1)))
    if bad.size:
        raise InputError(f"{lpath}:{int(bad[0]) + 2}: dir_flag {int(direction[bad[0]])} (expected 1, -1 or 0)")
    fft = np.where(np.isnan(fft), np.divide(length, speed, out=np.full_like(length, np.nan), where=speed > 0), fft)
    capacity = cap_lane * np.where(lanes > 0, lanes, 1.0)
    tail = np.where(direction == -1, b, a)
    head = np.where(direction == -1, a, b)
    # dir_flag 0: the reverse link right after its row
    rep = np.where(direction == 0, 2, 1)
    idx = np.repeat(np.arange(rows.n_rows), rep)
    second = np.zeros(idx.size, dtype=bool)
    second[1:] = idx[1:] == idx[:-1]
    cols = {k: v[idx] for k, v in dict(length=length, capacity=capacity, fft=fft, alpha=alpha, beta=beta,
                                           speed=speed, ltype=ltype).items()}
    t, h = tail[idx].copy(), head[idx].copy()
    t[second], h[second] = head[idx][second], tail[idx][second]
    f = None if flow is None else flow[idx]

    node_ids = node_xy = None
    sources = {"link": str(lpath)}
    if node is not None:
        npath = Path(node)
        nrows = _Table(npath, ("node_id", "x_coord", "y_coord"), "node", numeric=("node_id", "x_coord", "y_coord"))
        ids = _column(nrows, ("node_id",), int)
        if nrows.values("x_coord")[1].all() and nrows.values("y_coord")[1].all():
            xy = np.full((ids.size, 2), np.nan)  # a node file without coordinates (written for such a network)
        else:
            xy = np.column_stack([_column(nrows, ("x_coord",), float), _column(nrows, ("y_coord",), float)])
        order = np.argsort(ids, kind="stable")
        dup = np.flatnonzero(ids[order][1:] == ids[order][:-1])
        if dup.size:
            j = int(order[dup[0] + 1])
            raise InputError(f"{npath}:{j + 2}: duplicate node {int(ids[j])} (expected each node_id once)")
        node_ids, node_xy = ids[order], xy[order]
        ends = np.concatenate([a, b])
        known = np.isin(ends, node_ids)
        if not known.all():
            j = int(np.flatnonzero(~known)[0])
            raise InputError(f"{lpath}:{j % rows.n_rows + 2}: link {int(a[j % rows.n_rows])}->{int(b[j % rows.n_rows])} "
                             f"uses node {int(ends[j])}, which is not in {npath}")
        sources["node"] = str(npath)
        if np.isnan(node_xy).all():
            node_ids = node_xy = None
    all_nodes = node_ids if node_ids is not None else unique(np.concatenate([t, h]))
    return TntpNetwork(
        name=name, metadata={"FORMAT": "GMNS"}, n_zones=0, first_thru_node=int(all_nodes.min()),
        init_node=t, term_node=h, capacity=cols["capacity"], length=cols["length"], free_flow_time=cols["fft"],
        b=cols["alpha"], power=cols["beta"], speed=cols["speed"], toll=np.zeros(idx.size),
        link_type=cols["ltype"], node_ids=node_ids, node_xy=node_xy, flow=f, sources=sources)


def centroids(node: str | os.PathLike[str] | None) -> np.ndarray:
    """Node ids of ``node_type`` ``centroid`` in a GMNS node file (empty without the column or file)."""
    if node is None:
        return np.zeros(0, dtype=np.int64)
    npath = Path(node)
    rows = _Table(npath, ("node_id",), "node", numeric=("node_id",), text=("node_type",))
    if not rows.has("node_type"):
        return np.zeros(0, dtype=np.int64)
    ids = _column(rows, ("node_id",), int)
    return ids[np.char.lower(rows.text("node_type")) == "centroid"]


def zone_nodes(node: str | os.PathLike[str]) -> dict[int, int]:
    """Zone id -> the node that stands for it, from a GMNS node file's ``zone_id`` column: the
    zone's one node, or, of several, the one of ``node_type`` ``centroid``.

    Raises
    ------
    InputError
        No ``zone_id`` column, or a zone with several nodes and not exactly one centroid.
    """
    npath = Path(node)
    rows = _Table(npath, ("node_id",), "node", numeric=("node_id",), text=("zone_id", "node_type"))
    if not rows.has("zone_id"):
        raise InputError(f"{npath}:1: no zone_id column; a demand by zone (o_zone_id, d_zone_id) needs the "
                         "nodes' zone_id")
    ids = _column(rows, ("node_id",), int)
    zone_ids = rows.text("zone_id").tolist()
    node_types = rows.text("node_type").tolist() if rows.has("node_type") else [""] * rows.n_rows
    members: dict[int, list[int]] = {}
    cent: dict[int, list[int]] = {}
    for i, (zid, ntype) in enumerate(zip(zone_ids, node_types)):
        if zid == "":
            continue
        try:
            z = int(float(zid))
        except ValueError:
            raise InputError(f"{npath}:{i + 2}: zone_id {zid!r} is not an integer") from None
        members.setdefault(z, []).append(int(ids[i]))
        if ntype.lower() == "centroid":
            cent.setdefault(z, []).append(int(ids[i]))
    out = {}
    for z, nodes in members.items():
        if len(nodes) == 1:
            out[z] = nodes[0]
        elif len(cent.get(z, [])) == 1:
            out[z] = cent[z][0]
        else:
            raise InputError(f"{npath}: zone {z} has nodes {nodes[:6]}{' ...' if len(nodes) > 6 else ''}; mark the "
                             "one that stands for it with node_type centroid")
    return out


def trips_to_nodes(trips, node: str | os.PathLike[str] | None):
    """A trip table by zone (GMNS ``demand.csv``) onto the zones' nodes (:func:`zone_nodes`);
    a table by node is returned as it is."""
    from .assignment import TripTable

    if not trips.by_zone:
        return trips
    if node is None:
        raise InputError(f"{trips.source}: a demand by zone needs the GMNS node file (its zone_id column)")
    zmap = zone_nodes(node)
    zones = unique(np.concatenate([trips.origin, trips.destination]))
    missing = [int(z) for z in zones if int(z) not in zmap]
    if missing:
        raise InputError(f"{trips.source}: zone {missing[0]} has no node in {node} (zone_id)"
                         + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))
    o = np.array([zmap[int(z)] for z in trips.origin], dtype=np.int64)
    d = np.array([zmap[int(z)] for z in trips.destination], dtype=np.int64)
    return TripTable(o, d, trips.trips, source=trips.source)


def _gmns_values(values: Any) -> Any:
    """A result column as GMNS writes it: booleans as 0 and 1."""
    return values.astype(np.int64) if isinstance(values, np.ndarray) and values.dtype == bool else values


def write_gmns(plan, out_dir: str | os.PathLike[str], *, folder: str | None = None) -> Path:
    """Write ``plan`` (a :class:`~bimodal.results.Plan`) as GMNS: ``<out_dir>/<folder>/node.csv``
    and ``link.csv`` (folder default ``<plan stem>_gmns``), the folder replaced atomically.

    ``length`` is in metres, ``capacity`` in veh/h per lane with ``lanes`` 1 (the link's
    capacity), ``x_coord``/``y_coord`` in the scenario's coordinates (none without them);
    the results are the fields :data:`LINK_RESULT_FIELDS` and :data:`NODE_RESULT_FIELDS`;
    ``config.csv`` states the units and the CRS (``EPSG:N``; lon/lat without a code is
    taken as WGS 84, EPSG:4326; planar without a code: empty). Returns the folder.
    """
    sc = plan.scenario
    net = sc.network
    folder = folder or f"{plan.default_stem()}_gmns"
    edges = plan.edge_columns()
    nodes = plan.node_columns()
    m, n = net.n_edges, net.n_nodes
    cap = net.capacity_veh_h
    # columns, each formatted at once (fileio.csv_columns_text); bools as 0/1, as GMNS has them
    links: dict[str, Any] = {
        "link_id": np.arange(1, m + 1), "from_node_id": edges["from"], "to_node_id": edges["to"],
        "dir_flag": np.ones(m, dtype=np.int64), "length": np.asarray(net.length_km, dtype=float) * 1000.0,
        "lanes": np.ones(m, dtype=np.int64),
        "capacity": np.asarray(cap, dtype=float) if cap is not None else [""] * m,
        "link_type": np.asarray(net.edge_class).astype(np.int64) + 1, "road_class": edges["class"],
        **{k: _gmns_values(edges[k]) for k in LINK_RESULT_FIELDS if k in edges},
    }
    out_nodes: dict[str, Any] = {"node_id": nodes["node"]}
    if net.xy is not None:
        xy = np.asarray(net.xy, dtype=float)
        out_nodes["x_coord"], out_nodes["y_coord"] = xy[:, 0], xy[:, 1]
    else:
        out_nodes["x_coord"] = out_nodes["y_coord"] = [""] * n
    out_nodes["node_type"] = np.where(np.asarray(net.through, dtype=bool), "", "centroid").tolist()
    out_nodes.update({k: _gmns_values(nodes[k]) for k in NODE_RESULT_FIELDS})
    epsg = getattr(sc, "coord_epsg", None)
    crs = f"EPSG:{int(epsg)}" if epsg is not None else "EPSG:4326" if sc.coord_system == "lonlat" else ""
    config = {"dataset_name": [sc.name], "short_length": ["m"], "long_length": ["km"], "crs": [crs],
              "currency": ["USD"]}
    target = Path(out_dir) / folder
    with atomic_directory(target, parameter="out_dir") as tmp:
        (tmp / "node.csv").write_text(csv_columns_text(out_nodes, lineterminator="\n"), encoding="utf-8")
        (tmp / "link.csv").write_text(csv_columns_text(links, lineterminator="\n"), encoding="utf-8")
        # so GMNS tools know the units and CRS
        (tmp / "config.csv").write_text(csv_columns_text(config, lineterminator="\n"), encoding="utf-8")
    return target
