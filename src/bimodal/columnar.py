"""A plan's big tables as Parquet files (binary, columnar): written from numpy columns, read
back exactly (float64 bits kept), through pyarrow (``pip install bimodal[parquet]``).

:meth:`bimodal.results.Plan.write` with ``format="parquet"`` writes the edge, node and path
tables with this module instead of CSV, and keeps the flows out of the plan's JSON (which
then names the files); :meth:`~bimodal.results.Plan.read` reads them back. On a 1M-link
network the CSV tables and the JSON flows take minutes of per-row Python; these tables
are a few column copies.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Mapping

import numpy as np

from .errors import InputError
from .fileio import atomic_write_bytes

__all__ = ["write_table", "read_table", "list_column", "dictionary_column", "require_pyarrow"]


def require_pyarrow():
    """The ``pyarrow`` module, or an InputError naming the extra that installs it."""
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError as err:
        raise InputError("format 'parquet' needs pyarrow: pip install 'bimodal[parquet]' (or use format 'csv')",
                         parameter="format", value="parquet") from err
    return pyarrow


def list_column(indptr: np.ndarray, values: np.ndarray):
    """A pyarrow list column from CSR arrays (row ``i`` is ``values[indptr[i]:indptr[i + 1]]``)."""
    pa = require_pyarrow()
    if indptr[-1] < 2**31:
        return pa.ListArray.from_arrays(pa.array(np.asarray(indptr, dtype=np.int32)), pa.array(np.asarray(values)))
    return pa.LargeListArray.from_arrays(pa.array(np.asarray(indptr, dtype=np.int64)), pa.array(np.asarray(values)))


def dictionary_column(codes: np.ndarray, names: tuple[str, ...]):
    """A pyarrow dictionary column: row ``i`` is ``names[codes[i]]`` (no Python string per row)."""
    pa = require_pyarrow()
    return pa.DictionaryArray.from_arrays(pa.array(np.asarray(codes, dtype=np.int32)), pa.array(list(names)))


def write_table(path: str | Path, columns: Mapping[str, object], *, parameter: str = "out_dir") -> Path:
    """Write ``columns`` (name -> numpy array, list of str, or pyarrow array; equal lengths)
    as one Parquet file, atomically (pyarrow's default compression, snappy: twice as fast
    as zstd here, and the flows hardly compress); returns the path."""
    pa = require_pyarrow()
    import pyarrow.parquet as pq

    arrays = {}
    for name, col in columns.items():
        if isinstance(col, np.ndarray) and col.dtype.kind == "U":
            col = col.tolist()
        arrays[name] = col if isinstance(col, (pa.Array, pa.ChunkedArray)) else pa.array(col)
    buf = io.BytesIO()
    pq.write_table(pa.table(arrays), buf)
    return atomic_write_bytes(path, buf.getvalue(), parameter=parameter)


def read_table(path: str | Path, columns: tuple[str, ...]) -> dict[str, object]:
    """The named columns of a Parquet file written by :func:`write_table`: numeric columns as
    numpy arrays, list columns as ``(indptr, values)``.

    Raises
    ------
    InputError
        The file cannot be read as Parquet or lacks a column; the message names it.
    """
    require_pyarrow()
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = Path(path)
    try:
        table = pq.read_table(p, columns=list(columns))
    except (OSError, pa.ArrowException, KeyError) as err:
        raise InputError(f"{p}: cannot read the plan's Parquet table ({err})", parameter="path", value=str(p)) from err
    out: dict[str, object] = {}
    for name in columns:
        col = table.column(name).combine_chunks()
        if pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
            offsets = np.asarray(col.offsets, dtype=np.int64)
            out[name] = (offsets - offsets[0], np.asarray(col.flatten().to_numpy(), dtype=np.int64))
        else:
            out[name] = col.to_numpy(zero_copy_only=False)
    return out
