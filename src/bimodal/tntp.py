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

Files are streamed block by block and checked as they are read: a read stops at the first
inconsistency (more rows than ``<NUMBER OF LINKS>``, a value that is not a number or out of
range, an unknown or excess node, a line longer than :data:`MAX_LINE_BYTES`), so a huge
malformed file is refused in about the time it takes to reach its first bad row, and the
memory of a read stays a small multiple (about 2-3x) of the tables it keeps.

Parallel links (several ``_net`` rows with the same tail and head) are distinct links; flow
rows map onto them in file order (see :func:`load_tntp`).
"""

from __future__ import annotations

import io
import json
import re
import warnings
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

import numpy as np

from ._arrays import unique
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
        return int(unique(np.concatenate([self.init_node, self.term_node])).size)

    @property
    def links_without_flow(self) -> np.ndarray:
        """Indices of links the flow file does not list (empty without a flow file)."""
        if self.flow is None:
            return np.zeros(0, dtype=np.int64)
        return np.flatnonzero(np.isnan(self.flow))


# ---------------------------------------------------------------------------- low level
#: Longest line read (bytes); TNTP rows are well under 200. A longer one is refused rather
#: than read into memory whole (a file with no line breaks at all).
MAX_LINE_BYTES = 1 << 20
#: Most metadata lines in a block (the pinned files have fewer than 10).
MAX_METADATA_LINES = 1000
#: Rows converted to numbers at once: bounds the working memory of a read, and how far
#: past the first bad value a read goes before it stops.
_CHUNK_ROWS = 4096
#: Node numbers are integers in [0, NODE_NUMBER_LIMIT) (they are paired into int64 keys).
NODE_NUMBER_LIMIT = 2**31
#: Column ranges of a ``_net`` row: (lowest value, whether the bound is included).
_NET_MINIMUM = {"capacity": (0.0, False), "length": (0.0, True), "free_flow_time": (0.0, True),
                "b": (0.0, True), "power": (0.0, True), "speed": (0.0, True)}


class _Lines:
    """The content lines of a text file (neither blank nor ``~`` comments), stripped and
    numbered, read block by block (never the whole file at once).

    UTF-8 (a byte-order mark is dropped), falling back to Latin-1 line by line, so that
    every byte decodes and bad values are caught per field; ``\\n``, ``\\r\\n`` and
    ``\\r`` end lines. Iterating yields ``(line number, text)``; :meth:`content` gives
    one at a time and :meth:`push_back` returns one. :meth:`rest` hands the rest of the
    file on as raw blocks of whole lines (the numeric rows' fast path).
    """

    _BLOCK = 1 << 16
    #: Bytes per block of :meth:`rest` (about 16,000 TNTP rows).
    _ROW_BLOCK = 1 << 20

    def __init__(self, path: StrPath) -> None:
        p = Path(path)
        self.where = str(p)
        try:
            self._fh = open(p, "rb")  # noqa: SIM115 - closed by close() / the context manager
        except OSError as err:
            raise InputError(
                f"{p}: cannot read file: {err.strerror or err} (expected a readable TNTP file)") from err
        self.n = 0  # number of the last line read (all lines, at the end of the file)
        self._size = self._BLOCK
        self._back: list[tuple[int, str]] = []
        self._chunks = self._raw()
        self._cur: list[tuple[int, str]] = []  # content lines of the current chunk not yet handed out
        self._cur_end = 0  # number of the current chunk's last line
        self._it = self._read()

    def __enter__(self) -> "_Lines":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._fh.close()

    def _block(self) -> bytes:
        try:
            return self._fh.read(self._size)
        except OSError as err:
            raise InputError(f"{self.where}: cannot read file: {err.strerror or err} "
                             "(expected a readable TNTP file)") from err

    def _raw(self):
        """``(lines before it, chunk)``: whole lines, ends normalised to ``\\n``, BOM dropped."""
        n = 0
        tail = b""
        first = True
        while True:
            block = self._block()
            buf = tail + block
            if not buf:
                break
            if block:
                # complete lines only; a '\r' at the very end may be half of '\r\n'
                cut = max(buf.rfind(b"\n"), buf.rfind(b"\r", 0, len(buf) - 1))
                if cut < 0:
                    if len(buf) > MAX_LINE_BYTES:
                        raise InputError(f"{self.where}:{n + 1}: line longer than {MAX_LINE_BYTES:,} bytes "
                                         "(expected short TNTP rows)")
                    tail = buf
                    continue
                chunk, tail = buf[:cut + 1], buf[cut + 1:]
            else:  # the last line, without a line end
                chunk, tail = buf + b"\n", b""
            if first:
                first = False
                if chunk.startswith(b"\xef\xbb\xbf"):
                    chunk = chunk[3:]
            if b"\r" in chunk:
                chunk = chunk.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
            lines = chunk.count(b"\n")
            yield n, chunk, lines
            n += lines
            if not block:
                break

    def _lines_of(self, n0: int, chunk: bytes, n_lines: int = 0) -> list[tuple[int, str]]:
        """The content lines of one chunk, numbered from ``n0 + 1``."""
        try:
            texts = chunk.decode("utf-8").split("\n")
        except UnicodeDecodeError:
            texts = [_decode(b) for b in chunk.split(b"\n")]
        texts.pop()  # after the last line end
        out = []
        for i, t in enumerate(texts, n0 + 1):
            s = t.strip()
            if s and s[0] != "~":
                out.append((i, s))
        out.reverse()  # popped from the end
        self._cur_end = n0 + len(texts)
        return out

    def _read(self):
        while True:
            while self._cur:
                item = self._cur.pop()
                self.n = item[0]
                yield item
            self.n = max(self.n, self._cur_end)
            nxt = next(self._chunks, None)
            if nxt is None:
                return
            self._cur = self._lines_of(*nxt)

    def __iter__(self):
        while self._back:
            yield self._back.pop()
        yield from self._it

    def content(self) -> tuple[int, str] | None:
        """The next content line and its number; None at the end of the file."""
        if self._back:
            return self._back.pop()
        return next(self._it, None)

    def push_back(self, item: tuple[int, str]) -> None:
        self._back.append(item)

    def rest(self):
        """The rest of the file: ``("line", (number, text))`` for lines already split off
        (pushed back, or left of the current chunk), then ``("block", (lines before it,
        bytes, lines in it))`` for raw chunks of whole lines (read :data:`_ROW_BLOCK` bytes at a time);
        :meth:`lines_of` splits such a block into content lines."""
        while self._back:
            yield "line", self._back.pop()
        while self._cur:
            item = self._cur.pop()
            self.n = item[0]
            yield "line", item
        self.n = max(self.n, self._cur_end)
        self._size = self._ROW_BLOCK
        for n0, chunk, n_lines in self._chunks:
            self._cur_end = n0 + n_lines
            yield "block", (n0, chunk, n_lines)
            self.n = self._cur_end

    def lines_of(self, n0: int, chunk: bytes, n_lines: int) -> list[tuple[int, str]]:
        """The content lines of a block from :meth:`rest`, in file order."""
        out = self._lines_of(n0, chunk, n_lines)
        out.reverse()
        return out


def _decode(b: bytes) -> str:
    try:
        return b.decode("utf-8")
    except UnicodeDecodeError:
        return b.decode("latin-1")


def _parse_metadata(lines: _Lines) -> tuple[dict[str, str], dict[str, int], int]:
    """Parse ``<NAME> value`` lines up to ``<END OF METADATA>``.

    Returns (metadata, 1-based line number per key, line number of the end marker).
    """
    where = lines.where
    meta: dict[str, str] = {}
    where_line: dict[str, int] = {}
    last = lines.n
    while (item := lines.content()) is not None:
        i, s = item
        last = i
        match = _META_RE.match(s)
        if match is None:
            raise InputError(
                f"{where}:{i}: {_show(s)} is not a metadata line "
                f"(expected '<NAME> value' lines up to <{_END_OF_METADATA}>)"
            )
        key, value = match.group(1).strip().upper(), match.group(2).strip()
        if key == _END_OF_METADATA:
            return meta, where_line, i
        if key in meta:
            raise InputError(f"{where}:{i}: duplicate metadata <{key}> (expected each name once)")
        if len(meta) >= MAX_METADATA_LINES:
            raise InputError(f"{where}:{i}: more than {MAX_METADATA_LINES} metadata lines "
                             f"(expected a short metadata block ending with <{_END_OF_METADATA}>)")
        meta[key] = value
        where_line[key] = i
    raise InputError(
        f"{where}:{max(last, 1)}: missing <{_END_OF_METADATA}> (expected it after the metadata lines)"
    )


def _meta_int(where: str, meta: Mapping[str, str], lines: Mapping[str, int], key: str, *,
              minimum: int | None = None) -> int:
    value = meta[key]
    try:
        n = int(value.replace(";", " ").split()[0])  # "24", "24 ;" and "24\t\t" all occur
    except (ValueError, IndexError) as err:
        raise InputError(
            f"{where}:{lines[key]}: <{key}> {_show(value)} is not an integer (expected a whole number)"
        ) from err
    if minimum is not None and n < minimum:
        raise InputError(f"{where}:{lines[key]}: <{key}> is {n} (expected a whole number >= {minimum})")
    return n


def _show(text: str, limit: int = 40) -> str:
    """A short quoted excerpt of ``text`` for messages."""
    return repr(text if len(text) <= limit else text[: limit - 3] + "...")


def _brief(v: object, limit: int = 40) -> str:
    """``repr(v)``, shortened for messages."""
    r = repr(v)
    return r if len(r) <= limit else r[: limit - 3] + "..."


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


def _to_numbers(where: str, tokens: list[str], line_no: list[int], columns: tuple[str, ...]) -> np.ndarray:
    """One chunk of row tokens -> finite float64 values (rows, k); InputError at the first
    token that is not a finite number."""
    k = len(columns)
    try:
        values = np.array(tokens, dtype=np.float64)
    except (ValueError, OverflowError):
        values = None
    if values is not None:
        bad = ~np.isfinite(values)
        if not bad.any():
            return values.reshape(-1, k)
        first = int(np.flatnonzero(bad)[0])
    else:  # error path only: find the first token numpy could not convert
        first = next(j for j, t in enumerate(tokens) if not _looks_numeric(t))
    raise InputError(
        f"{where}:{line_no[first // k]}: {columns[first % k]} {_show(tokens[first])} is not a finite number "
        f"(expected a number)"
    )


#: A ';' with something after it on its line (rows may only end with one).
_BAD_SEMICOLON = re.compile(rb";[ \t]*[^ \t\n]")


def _parse_block(n0: int, chunk: bytes, n_lines: int, k: int) -> tuple[np.ndarray, np.ndarray] | None:
    """A block of whole lines -> (finite values (rows, k), 1-based line numbers) by numpy's
    C reader, no Python object per line; None if the block holds anything but rows of ``k``
    numbers (optionally ending with ';'): a comment, a blank line, another column count, a
    value that is not a finite number, a byte that is not ASCII. The caller then reads it
    line by line, which finds the message."""
    if b"~" in chunk or _BAD_SEMICOLON.search(chunk):
        return None
    try:
        text = chunk.replace(b";", b" ").decode("ascii")
        values = np.loadtxt(io.StringIO(text), dtype=np.float64, comments=None, ndmin=2)
    except (ValueError, UnicodeDecodeError):
        return None
    # a row per line: loadtxt skips blank lines (and a line of just ';'), which must go by lines
    if values.shape != (n_lines, k) or not np.isfinite(values).all():
        return None
    return values, np.arange(n0 + 1, n0 + 1 + values.shape[0], dtype=np.int64)


def _stream_rows(
    lines: _Lines, columns: tuple[str, ...], what: str, *, max_rows: int | None = None,
    too_many=None, check=None, keep: tuple[int, ...] | None = None,
) -> tuple[list[np.ndarray], np.ndarray]:
    """Numeric rows up to the end of the file -> (one float64 array per column of ``keep``
    (default: all), 1-based line numbers).

    Reads block by block and stops at the first inconsistency: a row with the wrong column
    count, a row past ``max_rows`` (``too_many(line)`` raises the message), a value that is
    not a finite number, or whatever ``check(values, line_no)`` refuses in a block. A block
    of well-formed rows is converted on whole arrays (:func:`_parse_block`); one with
    anything else, line by line (which finds the message).
    """
    k = len(columns)
    where = lines.where
    blocks: list[np.ndarray] = []
    line_blocks: list[np.ndarray] = []
    tokens: list[str] = []
    line_no: list[int] = []
    n_rows = 0

    def add(values: np.ndarray, nums: np.ndarray) -> None:
        if check is not None:
            check(values, nums)
        blocks.append(values)
        line_blocks.append(nums)

    def flush() -> None:
        if not line_no:
            return
        add(_to_numbers(where, tokens, line_no, columns), np.asarray(line_no, dtype=np.int64))
        tokens.clear()
        line_no.clear()

    def one(i: int, s: str) -> bool:
        """One content line; False: stop reading (``max_rows`` reached, no ``too_many``)."""
        nonlocal n_rows
        parts = (s[:-1] if s[-1] == ";" else s).split()
        if len(parts) != k:
            raise InputError(
                f"{where}:{i}: {len(parts)} columns in {what} row "
                f"(expected {k}: {' '.join(columns)}, optionally ending with ';')"
            )
        n_rows += 1
        if max_rows is not None and n_rows > max_rows:
            if too_many is None:  # stop reading: the caller finds what is wrong in the rows read
                return False
            flush()  # a bad value before this row is the first inconsistency
            too_many(i)
        tokens.extend(parts)
        line_no.append(i)
        if len(line_no) >= _CHUNK_ROWS:
            flush()
        return True

    for kind, item in lines.rest():
        if kind == "line":
            if not one(*item):
                break
            continue
        flush()
        fast = _parse_block(*item, k)
        if fast is not None and (max_rows is None or n_rows + fast[1].size <= max_rows):
            n_rows += fast[1].size
            add(*fast)
            continue
        if not all(one(i, s) for i, s in lines.lines_of(*item)):
            break
    flush()
    # column by column, so that the rows are held about twice at most
    return ([np.concatenate([b[:, j] for b in blocks]) if blocks else np.zeros(0)
             for j in (range(k) if keep is None else keep)],
            np.concatenate(line_blocks) if line_blocks else np.zeros(0, dtype=np.int64))


def _check_integral(where: str, values: np.ndarray, line_no: np.ndarray, name: str, *,
                    node: bool = False) -> np.ndarray:
    """Integer column check (node numbers also in [0, NODE_NUMBER_LIMIT)); returns int64."""
    bad = values != np.round(values)
    if bad.any():
        j = int(np.flatnonzero(bad)[0])
        raise InputError(f"{where}:{line_no[j]}: {name} {float(values[j])!r} is not an integer (expected a whole number)")
    lo, hi = (0, NODE_NUMBER_LIMIT) if node else (-(2**62), 2**62)
    out = (values < lo) | (values >= hi)
    if out.any():
        j = int(np.flatnonzero(out)[0])
        what = "node number" if node else "whole number"
        raise InputError(f"{where}:{line_no[j]}: {name} {float(values[j]):.17g} is out of range "
                         f"(expected a {what} from {lo} to {hi - 1})")
    return values.astype(np.int64)


# ---------------------------------------------------------------------------- _net files
def _net_header(lines: _Lines) -> tuple[dict[str, str], dict[str, int], dict[str, int]]:
    """The metadata block of a ``_net`` file, with the four required counts."""
    where = lines.where
    meta, meta_line, end_line = _parse_metadata(lines)
    for key in _REQUIRED_NET_METADATA:
        if key not in meta:
            raise InputError(f"{where}:{end_line}: missing <{key}> metadata (expected it before <{_END_OF_METADATA}>)")
    counts = {key: _meta_int(where, meta, meta_line, key,
                             minimum=0 if key in ("NUMBER OF NODES", "NUMBER OF LINKS", "NUMBER OF ZONES") else None)
              for key in _REQUIRED_NET_METADATA}
    return meta, meta_line, counts


def _net_body(lines: _Lines, meta_line: dict[str, int], counts: dict[str, int],
              node_ids: np.ndarray | None = None, node_where: str | None = None,
              ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The link rows of a ``_net`` file, checked chunk by chunk as they are read: at most
    ``<NUMBER OF LINKS>`` rows, finite numbers in range, node numbers that are integers,
    distinct end points, at most ``<NUMBER OF NODES>`` distinct nodes, and (with
    ``node_ids``) only nodes of the node file."""
    where = lines.where
    declared = counts["NUMBER OF LINKS"]
    n_nodes = counts["NUMBER OF NODES"]
    seen: set[int] = set()
    col = {name: j for j, name in enumerate(NET_COLUMNS)}

    def too_many(line: int) -> None:
        raise InputError(
            f"{where}:{line}: link row {declared + 1:,}, but <NUMBER OF LINKS> is {declared:,} "
            f"at line {meta_line['NUMBER OF LINKS']} (expected the two to match)"
        )

    def check(values: np.ndarray, line_no: np.ndarray) -> None:
        for name in _INT_NET_COLUMNS:
            _check_integral(where, values[:, col[name]], line_no, name, node=name != "link_type")
        for name, (lo, inclusive) in _NET_MINIMUM.items():
            v = values[:, col[name]]
            bad = v < lo if inclusive else v <= lo
            if bad.any():
                j = int(np.flatnonzero(bad)[0])
                raise InputError(f"{where}:{line_no[j]}: {name} {float(v[j])!r} is out of range "
                                 f"(expected a number {'>=' if inclusive else '>'} {lo:g})")
        a = values[:, col["init_node"]].astype(np.int64)
        b = values[:, col["term_node"]].astype(np.int64)
        loop = a == b
        if loop.any():
            j = int(np.flatnonzero(loop)[0])
            raise InputError(f"{where}:{line_no[j]}: link {a[j]}->{b[j]} is a self-loop "
                             "(expected two different end nodes)")
        if node_ids is not None:
            ends = np.concatenate([a, b])
            pos = np.clip(np.searchsorted(node_ids, ends), 0, max(node_ids.size - 1, 0))
            missing = node_ids[pos] != ends if node_ids.size else np.ones(ends.size, dtype=bool)
            if missing.any():
                rows = np.flatnonzero(missing) % a.size
                r = int(rows.min())  # the first row in the file with an unknown end
                j = r if missing[r] else r + a.size
                raise InputError(
                    f"{where}:{line_no[r]}: link {a[r]}->{b[r]} uses unknown node {ends[j]} "
                    f"(expected a node listed in {node_where})"
                )
        seen.update(unique(np.concatenate([a, b])).tolist())
        if len(seen) > n_nodes:  # find the row that went past the count (error path only)
            before = seen - set(np.concatenate([a, b]).tolist())
            for r in range(a.size):
                before.update((int(a[r]), int(b[r])))
                if len(before) > n_nodes:
                    raise InputError(
                        f"{where}:{line_no[r]}: link {a[r]}->{b[r]}: links use more than the {n_nodes:,} distinct "
                        f"nodes of <NUMBER OF NODES> at line {meta_line['NUMBER OF NODES']} (expected at most that many)"
                    )

    values, line_no = _stream_rows(lines, NET_COLUMNS, "link", max_rows=declared, too_many=too_many, check=check)
    n_links = line_no.size
    if n_links != declared:
        raise InputError(
            f"{where}:{meta_line['NUMBER OF LINKS']}: <NUMBER OF LINKS> is {declared} "
            f"but the file has {n_links} link rows (expected the two to match)"
        )
    cols: dict[str, np.ndarray] = {}
    for name, c in zip(NET_COLUMNS, values):
        cols[name] = c.astype(np.int64) if name in _INT_NET_COLUMNS else c
    return cols, line_no


def read_net(path: StrPath) -> tuple[dict[str, str], dict[str, np.ndarray]]:
    """Read a TNTP ``_net`` file.

    The file is streamed: a read stops at the first inconsistency (more rows than
    ``<NUMBER OF LINKS>``, a value that is not a number or is out of range, too many
    distinct nodes), and its memory stays a small multiple of the rows it keeps.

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
        is not a number, a node number that is not an integer in [0, 2**31), a capacity
        <= 0, a negative length, free-flow time, b, power or speed, a self-loop, more
        distinct nodes than ``<NUMBER OF NODES>``, or a ``<NUMBER OF LINKS>`` that does
        not match the rows.
    """
    with _Lines(path) as lines:
        meta, meta_line, counts = _net_header(lines)
        cols, _ = _net_body(lines, meta_line, counts)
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


def _read_nodes_tntp(lines: _Lines, max_rows: int | None = None, limit_what: str = "",
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    where = lines.where
    item = lines.content()
    if item is not None and item[1].startswith("<"):
        lines.push_back(item)
        _parse_metadata(lines)  # tolerate a metadata block
        item = lines.content()
    if item is None:
        raise InputError(f"{where}:{max(lines.n, 1)}: no node rows (expected 'node x y' rows)")
    start, text = item
    first = _split_row(text)
    if first and not _looks_numeric(first[0]):
        header = tuple(first)
    else:  # no header: node, x, y (and possibly more)
        header = ("node", "x", "y") + tuple(f"column{j + 1}" for j in range(3, len(first)))
        lines.push_back(item)
    if len(header) < 3:
        raise InputError(
            f"{where}:{start}: node header has {len(header)} columns (expected at least 3: node x y)"
        )
    jn, jx, jy = _pick(list(header), _NODE_NAMES, 0), _pick(list(header), _X_NAMES, 1), _pick(list(header), _Y_NAMES, 2)

    def too_many(line: int) -> None:
        raise InputError(f"{where}:{line}: node row {max_rows + 1:,}, more than {limit_what} "
                         f"(expected at most {max_rows:,} nodes)")

    def check(values: np.ndarray, line_no: np.ndarray) -> None:
        _check_integral(where, values[:, jn], line_no, header[jn], node=True)

    (ids, x, y), line_no = _stream_rows(lines, header, "node", max_rows=max_rows, too_many=too_many, check=check,
                                        keep=(jn, jx, jy))
    if line_no.size == 0:
        raise InputError(f"{where}:{lines.n}: no node rows (expected 'node x y' rows)")
    return ids.astype(np.int64), np.column_stack([x, y]), line_no


def _feature_lines(text: str, n: int) -> list[int]:
    """1-based line of each ``"Feature"`` object (for messages; 1 where not found)."""
    found = [text.count("\n", 0, m.start()) + 1 for m in re.finditer(r'"type"\s*:\s*"Feature"', text)]
    return found + [1] * (n - len(found)) if len(found) < n else found


def _read_nodes_geojson(where: str, path: Path, max_bytes: int | None = None,
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        if max_bytes is not None and path.stat().st_size > max_bytes:
            raise InputError(f"{where}:1: {path.stat().st_size:,} bytes, too large for the network's nodes "
                             f"(expected at most {max_bytes:,} bytes of GeoJSON)")
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{where}:1: cannot read file: {err} (expected a UTF-8 GeoJSON file)") from err
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise InputError(f"{where}:{err.lineno}: invalid JSON: {err.msg} (expected a GeoJSON FeatureCollection)") from err
    except RecursionError as err:
        raise InputError(f"{where}:1: JSON nested too deeply (expected a GeoJSON FeatureCollection)") from err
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
            raise InputError(f"{where}:{at[k]}: feature {k + 1} has node id {_brief(node)} "
                             "(expected an integer properties.id)")
        if not 0 <= node < NODE_NUMBER_LIMIT:
            raise InputError(f"{where}:{at[k]}: feature {k + 1} has node id {node} "
                             f"(expected a node number from 0 to {NODE_NUMBER_LIMIT - 1})")
        coords = geom.get("coordinates") if isinstance(geom, dict) else None
        if (not isinstance(geom, dict) or geom.get("type") != "Point" or not isinstance(coords, list)
                or len(coords) < 2 or not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in coords[:2])
                or not all(abs(float(c)) < float("inf") for c in coords[:2])):
            raise InputError(
                f"{where}:{at[k]}: node {node} has geometry {_show(json.dumps(geom))} "
                f"(expected a Point with [lon, lat] coordinates)"
            )
        ids.append(node)
        xy.append((float(coords[0]), float(coords[1])))
    return np.asarray(ids, dtype=np.int64), np.asarray(xy, dtype=np.float64), np.asarray(at, dtype=np.int64)


def _is_geojson(p: Path) -> bool:
    if p.suffix.lower() in (".geojson", ".json"):
        return True
    with _Lines(p) as lines:  # the first line that is not blank (or a comment)
        item = lines.content()
    return item is not None and item[1].startswith("{")


#: Most bytes of GeoJSON per node of ``<NUMBER OF NODES>`` (Anaheim's file has 150).
_GEOJSON_BYTES_PER_NODE = 16_384


def _read_nodes(path: StrPath, max_nodes: int | None = None, limit_what: str = "",
                ) -> tuple[str, np.ndarray, np.ndarray]:
    p = Path(path)
    where = str(p)
    if _is_geojson(p):
        cap = None if max_nodes is None else (1 << 20) + _GEOJSON_BYTES_PER_NODE * max_nodes
        ids, xy, line_no = _read_nodes_geojson(where, p, cap)
        if max_nodes is not None and ids.size > max_nodes:
            raise InputError(f"{where}:{line_no[max_nodes]}: feature {max_nodes + 1:,}, more than {limit_what} "
                             f"(expected at most {max_nodes:,} nodes)")
    else:
        with _Lines(p) as lines:
            ids, xy, line_no = _read_nodes_tntp(lines, max_nodes, limit_what)
    order = np.argsort(ids, kind="stable")
    sorted_ids = ids[order]
    dup = np.flatnonzero(sorted_ids[1:] == sorted_ids[:-1])
    if dup.size:
        j = order[dup + 1]  # the later occurrences
        j = int(j[np.argmin(line_no[j])])
        raise InputError(f"{where}:{line_no[j]}: duplicate node {ids[j]} (expected each node once)")
    return where, sorted_ids, xy[order]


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
        coordinates, a node number that is not an integer in [0, 2**31), or a duplicate
        node.
    """
    _, ids, xy = _read_nodes(path)
    return ids, xy


# ---------------------------------------------------------------------------- flow files
def _read_flows(path: StrPath, max_rows: int | None = None,
                ) -> tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The rows of a flow file; with ``max_rows``, reading stops after that many (unless
    ``<NUMBER OF LINKS>`` states fewer, which is then enforced)."""
    with _Lines(path) as lines:
        where = lines.where
        meta: dict[str, str] = {}
        meta_line: dict[str, int] = {}
        item = lines.content()
        if item is not None and item[1].startswith("<"):
            lines.push_back(item)
            meta, meta_line, _ = _parse_metadata(lines)
            item = lines.content()
        if item is not None:
            first = _split_row(item[1])
            if first and not _looks_numeric(first[0]):
                if len(first) != 4:
                    raise InputError(
                        f"{where}:{item[0]}: flow header has {len(first)} columns "
                        f"(expected 4: From To Volume Cost, or Tail Head Volume Cost)"
                    )
            else:
                lines.push_back(item)
        declared = _meta_int(where, meta, meta_line, "NUMBER OF LINKS") if "NUMBER OF LINKS" in meta else -1
        limit, stop = max_rows, True
        if declared >= 0 and (limit is None or declared <= limit):  # -1 means "not stated"
            limit, stop = declared, False

        def too_many(line: int) -> None:
            raise InputError(f"{where}:{line}: flow row {limit + 1:,}, but <NUMBER OF LINKS> is {limit:,} "
                             f"at line {meta_line['NUMBER OF LINKS']} (expected the two to match, or -1)")

        def check(values: np.ndarray, line_no: np.ndarray) -> None:
            _check_integral(where, values[:, 0], line_no, "tail", node=True)
            _check_integral(where, values[:, 1], line_no, "head", node=True)
            neg = values[:, 2] < 0
            if neg.any():
                j = int(np.flatnonzero(neg)[0])
                raise InputError(f"{where}:{line_no[j]}: volume {float(values[j, 2])!r} is negative "
                                 "(expected >= 0 veh/h)")

        (tail, head, volume, cost), line_no = _stream_rows(lines, _FLOW_COLUMNS, "flow", max_rows=limit,
                                                           too_many=None if stop else too_many, check=check)
    n = line_no.size
    if declared >= 0 and declared != n and not (stop and n == limit):
        raise InputError(
            f"{where}:{meta_line['NUMBER OF LINKS']}: <NUMBER OF LINKS> is {declared} "
            f"but the file has {n} flow rows (expected the two to match, or -1)"
        )
    return where, tail.astype(np.int64), head.astype(np.int64), volume, cost, line_no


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
        a negative volume, a node number that is not an integer in [0, 2**31) or a
        ``<NUMBER OF LINKS>`` that does not match the rows.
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

    Every file is streamed and checked as it is read; a read stops at the first
    inconsistency, so a huge malformed file costs little time or memory. The node file is
    read between the ``_net`` file's metadata and its rows (so that every link end can be
    checked as the rows come in), and may list at most ``<NUMBER OF NODES>`` nodes; the
    flow file at most one row per link.

    Parameters
    ----------
    net
        The ``_net.tntp`` file.
    nodes
        A ``_node.tntp`` or node GeoJSON file; every link end point must be listed.
    flows
        A ``_flow.tntp`` file; its rows are aligned to the links by (tail, head). Parallel
        links (several rows with the same tail and head) are kept as distinct links; the
        flow rows of such a pair map onto its links in file order (the first flow row
        a->b to the first link a->b, ...). Links the flow file does not list get NaN flow
        (with a warning naming the count and an example).
    name
        Network name; default: the net file name without ``_net.tntp``.

    Returns
    -------
    TntpNetwork

    Raises
    ------
    InputError
        Malformed files (see :func:`read_net`, :func:`read_nodes`, :func:`read_flows`),
        a link with a node missing from the node file, a node file with more nodes than
        ``<NUMBER OF NODES>``, a flow row for a link the network does not have, or more
        flow rows for a tail-head pair than the network has links between them.
    """
    with _Lines(net) as lines:
        where = lines.where
        meta, meta_line, counts = _net_header(lines)
        sources = {"net": where}
        node_ids = node_xy = None
        if nodes is not None:
            what = f"<NUMBER OF NODES> {counts['NUMBER OF NODES']:,} of {where}"
            node_where, node_ids, node_xy = _read_nodes(nodes, counts["NUMBER OF NODES"], what)
            sources["node"] = node_where
        cols, link_line = _net_body(lines, meta_line, counts, node_ids, sources.get("node"))
    init, term = cols["init_node"], cols["term_node"]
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


def _group_rank(sorted_keys: np.ndarray) -> np.ndarray:
    """Position of every entry of a sorted key array within its run of equal keys."""
    n = sorted_keys.size
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    start = np.ones(n, dtype=bool)
    start[1:] = sorted_keys[1:] != sorted_keys[:-1]
    first = np.flatnonzero(start)
    return np.arange(n) - np.repeat(first, np.diff(np.append(first, n)))


def _align_flows(
    net_where: str, init: np.ndarray, term: np.ndarray, link_line: np.ndarray, flows: StrPath
) -> tuple[np.ndarray, np.ndarray]:
    """Flow file rows -> (volume, cost) per link by (tail, head), NaN where not listed.

    The k-th flow row for a tail-head pair goes to the k-th link of that pair (file order),
    so parallel links are matched by row order.
    """
    m = init.size
    # m + 1 rows cannot all map onto the m links: reading stops there, and the check below
    # names the first row that does not map (a duplicate or a row for no link)
    fwhere, tail, head, volume, cost, flow_line = _read_flows(flows, max_rows=m + 1)
    # One int64 key per (tail, head) pair: node numbers are in [0, 2**31).
    link_key = init * NODE_NUMBER_LIMIT + term
    flow_key = tail * NODE_NUMBER_LIMIT + head
    order = np.argsort(link_key, kind="stable")  # by pair, then file order within a pair
    sorted_keys = link_key[order]
    forder = np.argsort(flow_key, kind="stable")
    frank = np.empty(flow_key.size, dtype=np.int64)
    frank[forder] = _group_rank(flow_key[forder])  # the row's rank among the rows of its pair
    first = np.searchsorted(sorted_keys, flow_key, side="left")
    size = np.searchsorted(sorted_keys, flow_key, side="right") - first  # links of the row's pair
    bad = np.flatnonzero(frank >= size)
    if bad.size:
        j = int(bad[np.argmin(flow_line[bad])])  # the first offending row of the file
        if size[j] == 0:
            unknown = np.flatnonzero(size == 0)
            more = f" and {unknown.size - 1} more rows" if unknown.size > 1 else ""
            raise InputError(
                f"{fwhere}:{flow_line[j]}: flow row for link {tail[j]}->{head[j]}{more}, not a link of {net_where} "
                f"(expected only links of the network)"
            )
        if size[j] == 1:
            raise InputError(f"{fwhere}:{flow_line[j]}: duplicate flow row for link {tail[j]}->{head[j]} "
                             f"(expected each link once)")
        raise InputError(
            f"{fwhere}:{flow_line[j]}: flow row {int(frank[j]) + 1} for link {tail[j]}->{head[j]}, but {net_where} "
            f"has {int(size[j])} parallel links {tail[j]}->{head[j]} (expected at most one flow row per link; "
            f"rows map onto parallel links in file order)"
        )
    link_of_row = order[first + frank]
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
