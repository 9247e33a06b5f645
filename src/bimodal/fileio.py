"""Atomic output: every file and folder the package writes appears complete or not at all.

* :func:`atomic_write_text`, :func:`atomic_write_bytes` and :func:`atomic_output` write a
  file through a temporary file next to it (``.{name}.tmp-<pid>-<random>``), fsync it and
  rename it onto the target: a reader, or a run killed mid-write, sees the old file or the
  complete new one.
* :func:`atomic_write_csv` (a list of row dicts) and :func:`atomic_write_columns` (a table
  as columns, formatted a column at a time: no Python object per row) write CSV, the bytes
  :class:`csv.DictWriter` writes; :func:`csv_columns_text` gives the same text in memory
  (:func:`csv_cells` and :func:`csv_cells_text`: the same in two steps, for a caller that
  uses a column's text twice).
* :func:`atomic_directory` builds a whole folder in a staging folder next to it
  (``.{name}.staging-<pid>-<random>``) and swaps it in: the target is at every moment the
  old complete folder or the new complete one. The previous folder is moved aside
  (``.{name}.old-<pid>-<random>``) and removed.
* :func:`check_writable_dir` (a folder to write files into) and
  :func:`check_replaceable_dir` (a folder :func:`atomic_directory` is to replace) refuse,
  with one :class:`~bimodal.errors.InputError` that names the parameter, the path and what
  was expected, a target that cannot be made or written, so that a caller can check
  before its work rather than after.

New files and folders get the modes ``open()`` and ``mkdir()`` give them under the
process umask (``0o666 & ~umask``, ``0o777 & ~umask``): the kernel applies the umask when
the temporary file or staging folder is created, so it is never read or changed here.

A run killed with SIGKILL cannot remove its temporary file or staging folder. The next
write to the same target removes such debris when the process id in its name is no longer
running; debris of a live process (another run writing the same target) is left alone.
Process ids are those of this machine: a shared folder written from several machines at
the same target and the same time is not supported.

An :class:`OSError` while writing becomes an :class:`~bimodal.errors.InputError` when the
target cannot be written (permission, not a folder, read-only file system ...) and a
:class:`~bimodal.errors.BimodalError` otherwise (disk full, I/O error), with the
``OSError`` as its ``__cause__``.
"""

from __future__ import annotations

import contextlib
import errno
import functools
import os
import re
import secrets
import shutil
import sys
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from ._processes import pid_alive
from .errors import BimodalError, InputError

__all__ = [
    "atomic_output",
    "atomic_write_text",
    "atomic_write_bytes",
    "atomic_write_csv",
    "atomic_write_columns",
    "csv_columns_text",
    "csv_cells",
    "csv_cells_text",
    "atomic_directory",
    "check_writable_dir",
    "check_replaceable_dir",
]

#: Kinds of debris a write leaves next to its target if it is killed (see the module doc).
_DEBRIS_KINDS = ("tmp", "staging", "old")

#: errno values that mean "this target cannot be written" (bad input), not a failing disk.
_TARGET_ERRNOS = frozenset({
    errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOTDIR, errno.EISDIR, errno.EEXIST,
    errno.ENOENT, errno.ENAMETOOLONG, errno.ELOOP, errno.ENOTEMPTY, errno.EXDEV,
})


# ------------------------------------------------------------------------------ public API
def check_writable_dir(path: str | Path, parameter: str = "out_dir") -> Path:
    """Check that ``path`` is a folder this process can write into, or can be created as one.

    Nothing is left behind: the check creates and removes one empty probe folder in
    ``path`` (or, if it does not exist, in its nearest existing ancestor), the only test
    that also holds for root, read-only file systems and pseudo file systems such as /proc.

    Parameters
    ----------
    path
        The folder.
    parameter
        The name of the caller's parameter, used in the message (for instance ``out_dir``).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    InputError
        ``path`` exists and is not a folder, one of its parents is not a folder, or the
        folder cannot be created or written into; the message names ``parameter``,
        ``path`` and what was expected.
    """
    p = Path(path)
    _check_folder(p.absolute(), parameter, p.absolute(), probe=True)
    return p


def check_replaceable_dir(path: str | Path, parameter: str = "out_dir") -> Path:
    """Check that :func:`atomic_directory` can put a new folder at ``path``, before the work.

    Like :func:`check_writable_dir`, except that an existing folder at ``path`` is to be
    replaced, so its parent (where the staging folder goes) must be writable rather than
    the folder itself, and a symbolic link is refused (it would be replaced by a folder).

    Raises
    ------
    InputError
        As :func:`check_writable_dir`, or ``path`` is a symbolic link.
    """
    p = Path(path)
    target = p.absolute()
    if target.is_symlink():
        raise InputError(f"{parameter}: {path} is a symbolic link, not a folder; expected a folder "
                         "(or a path where one can be created), which is replaced as a whole",
                         parameter=parameter)
    if target.is_dir():
        _check_folder(target.parent, parameter, target, probe=True)
    else:
        _check_folder(target, parameter, target, probe=True)
    return p


@contextlib.contextmanager
def atomic_output(path: str | Path, *, parameter: str = "path") -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success fsync it and rename it onto ``path``.

    The temporary file exists (empty, mode ``0o666 & ~umask``) when the block starts; write
    it by name (``open(tmp, "wb")``, ``fig.savefig(tmp)`` ...). On an exception, including
    KeyboardInterrupt, the temporary file is removed and ``path`` is left as it was.

    Parameters
    ----------
    path
        The file to write; missing parent folders are created.
    parameter
        The caller's parameter name, used in error messages.

    Raises
    ------
    InputError
        ``path`` is a folder, a parent is not a folder, or the file cannot be written.
    BimodalError
        Writing failed for another reason (disk full, I/O error).
    """
    target = Path(path).absolute()
    if target.is_dir():
        raise InputError(f"{parameter}: {path} is a folder; expected the path of a file", parameter=parameter)
    _check_folder(target.parent, parameter, target, probe=False)
    with _os_errors(parameter, path):
        target.parent.mkdir(parents=True, exist_ok=True)
        _remove_debris(target)
        tmp = _sibling(target, "tmp")
        os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666))
    try:
        with _os_errors(parameter, path):
            yield tmp
            _fsync_file(tmp)
            os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_dir(target.parent)


def atomic_write_bytes(path: str | Path, data: bytes, *, parameter: str = "path") -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_output`); return ``Path(path)``."""
    with atomic_output(path, parameter=parameter) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
    return Path(path)


def atomic_write_text(path: str | Path, text: str, *, parameter: str = "path") -> Path:
    """Write ``text`` as UTF-8, newlines untranslated, to ``path`` atomically; return ``Path(path)``."""
    return atomic_write_bytes(path, text.encode("utf-8"), parameter=parameter)


def atomic_write_csv(path: str | Path, rows: list[dict], *, parameter: str = "path") -> Path:
    """Write ``rows`` (dicts with the same keys, the first row's order) as CSV to ``path`` atomically."""
    import csv
    import io

    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return atomic_write_text(path, buf.getvalue(), parameter=parameter)


def atomic_write_columns(path: str | Path, columns: Mapping[str, Sequence[Any]], *, parameter: str = "path",
                         lineterminator: str = "\r\n") -> Path:
    """Write a table given as columns as CSV to ``path`` atomically (see :func:`csv_columns_text`).

    Parameters
    ----------
    path
        The file to write.
    columns
        Column name -> values (a 1-D numpy array, a list ...), all of one length; the
        mapping's order is the columns' order.
    parameter
        The caller's parameter name, used in error messages.
    lineterminator
        Written after every row (``"\r\n"``, :class:`csv.DictWriter`'s default).

    Returns
    -------
    Path
        ``Path(path)``.

    Raises
    ------
    InputError
        Columns of different lengths or not 1-D (the message names ``columns``), or
        ``path`` cannot be written (see :func:`atomic_output`).
    """
    return atomic_write_text(path, csv_columns_text(columns, lineterminator=lineterminator), parameter=parameter)


def csv_columns_text(columns: Mapping[str, Sequence[Any]], *, lineterminator: str = "\r\n") -> str:
    """A table given as columns as CSV text: exactly what :class:`csv.DictWriter` (the excel
    dialect, ``lineterminator``) writes for the same table as a list of row dicts.

    Each column is formatted at once (``str`` of the values of ``tolist()``: the shortest
    round-trip repr of a float, ``True``/``False``, ints; ``None`` as an empty cell), and
    only strings holding a comma, a quote or a character of ``lineterminator`` are quoted
    by the :mod:`csv` module itself, so that the text is the row writer's. A table without
    rows is the empty string (no header), as :func:`atomic_write_csv` writes an empty list.

    Raises
    ------
    InputError
        Columns of different lengths or not 1-D (``parameter="columns"``).
    """
    lengths = {name: _column_length(name, v) for name, v in columns.items()}
    if len(set(lengths.values())) > 1:
        raise InputError("columns: of different lengths ("
                         + ", ".join(f"{k}: {n}" for k, n in lengths.items()) + "); expected one length",
                         parameter="columns")
    # (no columns or no rows: csv_cells_text's empty string)
    return csv_cells_text({name: csv_cells(v, lineterminator=lineterminator) for name, v in columns.items()},
                          lineterminator=lineterminator)


def csv_cells(values: Sequence[Any], *, lineterminator: str = "\r\n") -> list[str]:
    """The CSV text of each value of one column (see :func:`csv_columns_text`), quoted where
    the csv module quotes it with this ``lineterminator``."""
    return _csv_cells(values, _special(lineterminator), lineterminator)


def csv_cells_text(cells: Mapping[str, list[str]], *, lineterminator: str = "\r\n") -> str:
    """The CSV text of columns already formatted by :func:`csv_cells` (same ``lineterminator``),
    with the header; the empty string without rows, as :func:`csv_columns_text`.

    Raises
    ------
    InputError
        Columns of different lengths (``parameter="cells"``).
    """
    lengths = {name: len(c) for name, c in cells.items()}
    if len(set(lengths.values())) > 1:
        raise InputError("cells: columns of different lengths ("
                         + ", ".join(f"{k}: {n}" for k, n in lengths.items()) + "); expected one length",
                         parameter="cells")
    if not cells or not next(iter(lengths.values())):
        return ""
    cols = list(cells.values())
    header = ",".join(_csv_cells(list(cells), _special(lineterminator), lineterminator))
    if len(cols) == 1:
        # the csv module writes a row of one empty cell as "" (not a blank line)
        rows = ['""' if c == "" else c for c in cols[0]]
        header = header or '""'
    else:
        rows = list(map(",".join, zip(*cols)))
    return lineterminator.join([header, *rows]) + lineterminator


def _special(lineterminator: str) -> re.Pattern[str]:
    """The characters that make the csv module quote a cell: the delimiter, the quote, the line end's."""
    return re.compile("[" + re.escape(',"' + lineterminator) + "]")


def _column_length(name: str, values: Sequence[Any]) -> int:
    if isinstance(values, np.ndarray) and values.ndim != 1:
        raise InputError(f"columns: column {name!r} has shape {values.shape}; expected a 1-D sequence",
                         parameter="columns")
    return len(values)


#: Types whose ``str`` is the csv module's text of them (it writes ``repr`` of a float: the same).
_PLAIN_TYPES = frozenset({int, float, bool})


def _csv_cells(values: Sequence[Any], special: re.Pattern[str], lineterminator: str) -> list[str]:
    """The CSV text of each value of one column, quoted where the csv module quotes it."""
    if isinstance(values, np.ndarray) and values.dtype.kind in "biuf":
        return list(map(str, values.tolist()))  # no str, no None: nothing to quote
    vals = values.tolist() if isinstance(values, np.ndarray) else list(values)
    kinds = set(map(type, vals))
    if kinds <= _PLAIN_TYPES:
        return list(map(str, vals))
    if kinds <= {str}:  # e.g. road classes: few distinct values, each checked once
        quoted = {s: _csv_field(s, lineterminator) for s in set(vals) if special.search(s)}
        return [quoted.get(s, s) for s in vals] if quoted else vals
    return ["" if v is None else str(v) if type(v) in _PLAIN_TYPES
            else v if type(v) is str and not special.search(v) else _csv_field(v, lineterminator) for v in vals]


def _csv_field(value: Any, lineterminator: str) -> str:
    """One cell of a row of several as the csv module writes it (quoted if need be)."""
    import csv
    import io

    buf = io.StringIO()
    # a second, empty cell: a row of one empty cell would be written '""'
    csv.writer(buf, lineterminator=lineterminator).writerow([value, ""])
    return buf.getvalue()[:-(1 + len(lineterminator))]


@contextlib.contextmanager
def atomic_directory(path: str | Path, *, parameter: str = "out_dir") -> Iterator[Path]:
    """Yield an empty staging folder next to ``path``; on success it replaces ``path`` whole.

    Write the complete new folder into the staging folder. When the block ends without an
    exception its files are fsync'd and it takes the place of ``path`` (an existing folder
    at ``path`` is exchanged with it in one step where the kernel supports it, else moved
    aside first; then removed), so ``path`` is always either the old complete folder or
    the new complete one. On an exception, including KeyboardInterrupt, the staging folder
    is removed and ``path`` is untouched.

    Before any of this, ``path`` is checked with :func:`check_replaceable_dir` and debris
    of earlier runs for the same target whose process is no longer running is removed.

    Parameters
    ----------
    path
        The folder to write; missing parent folders are created.
    parameter
        The caller's parameter name, used in error messages.

    Raises
    ------
    InputError
        ``path`` exists and is not a folder (a symbolic link counts as not a folder: it
        would be replaced), a parent is not a folder, or the folder cannot be written.
    BimodalError
        Writing failed for another reason (disk full, I/O error).
    """
    target = Path(path).absolute()
    check_replaceable_dir(path, parameter)
    with _os_errors(parameter, path):
        target.parent.mkdir(parents=True, exist_ok=True)
        _remove_debris(target)
        staging = _sibling(target, "staging")
        os.mkdir(staging, 0o777)
    try:
        with _os_errors(parameter, path):
            yield staging
            _fsync_tree(staging)
            _swap_in(staging, target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    _fsync_dir(target.parent)


# ------------------------------------------------------------------------------ checks
def _check_folder(folder: Path, parameter: str, target: Path, *, probe: bool) -> None:
    """Raise InputError unless ``folder`` is, or can be created as, a folder to write into.

    Messages name ``target`` (the path the caller passed). With ``probe`` the nearest
    existing ancestor is tested by creating and removing a folder in it.
    """
    if os.path.lexists(folder) and not folder.is_dir():
        if folder == target:
            raise InputError(f"{parameter}: {target} exists and is not a folder; expected a folder, "
                             "or a path where one can be created", parameter=parameter)
        raise InputError(f"{parameter}: cannot write {target}: {folder} is not a folder; expected a folder there",
                         parameter=parameter)
    existing = folder
    while not existing.is_dir():
        # Checked twice: another process (a sibling worker) may create it between the two calls.
        if os.path.lexists(existing) and not existing.is_dir():
            raise InputError(f"{parameter}: cannot create {target}: {existing} is not a folder; "
                             "expected a folder there", parameter=parameter)
        if existing.parent == existing:
            break
        existing = existing.parent
    if not probe:
        return
    trial = existing / f".bimodal-probe-{os.getpid()}-{secrets.token_hex(4)}"
    try:
        os.mkdir(trial, 0o700)
    except OSError as err:
        what = "write into" if existing == folder else "create"
        raise InputError(f"{parameter}: cannot {what} {target}: creating an entry in {existing} fails "
                         f"({err.strerror or err}); expected a folder this process can write into",
                         parameter=parameter) from err
    with contextlib.suppress(OSError):
        os.rmdir(trial)


@contextlib.contextmanager
def _os_errors(parameter: str, path: str | Path) -> Iterator[None]:
    """Turn an OSError into InputError (target cannot be written) or BimodalError (other)."""
    try:
        yield
    except OSError as err:
        cls = InputError if err.errno in _TARGET_ERRNOS else BimodalError
        where = f" ({err.filename})" if err.filename else ""
        raise cls(f"{parameter}: writing {path} failed: {err.strerror or err}{where}", parameter=parameter) from err


# ------------------------------------------------------------------------------ debris
def _sibling(target: Path, kind: str) -> Path:
    """A fresh name next to ``target`` for this process's ``kind`` of temporary entry."""
    return target.parent / f".{target.name}.{kind}-{os.getpid()}-{secrets.token_hex(4)}"


def _debris_pattern(target: Path) -> re.Pattern[str]:
    return re.compile(rf"\.{re.escape(target.name)}\.({'|'.join(_DEBRIS_KINDS)})-(\d+)-[0-9a-f]{{8}}")


def _remove_debris(target: Path) -> None:
    """Remove temporary, staging and moved-aside entries of ``target`` left by dead processes.

    A moved-aside ``old`` folder is kept while ``target`` does not exist: a run killed
    between moving the old folder aside and renaming the new one in (only possible where
    the kernel cannot exchange the two) leaves it as the only complete copy.
    """
    prefix = f".{target.name}."
    pattern = _debris_pattern(target)
    try:
        names = [e.name for e in os.scandir(target.parent) if e.name.startswith(prefix)]
    except OSError:
        return
    target_exists = os.path.lexists(target)
    for name in names:
        m = pattern.fullmatch(name)
        if m is None or pid_alive(int(m.group(2))):
            continue
        if m.group(1) == "old" and not target_exists:
            continue
        p = target.parent / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            with contextlib.suppress(OSError):
                p.unlink()


# ------------------------------------------------------------------------------ renames
def _swap_in(staging: Path, target: Path) -> None:
    """Put the folder ``staging`` at ``target``; an existing ``target`` is removed afterwards."""
    if not os.path.lexists(target):
        os.rename(staging, target)
        return
    old = _sibling(target, "old")
    if _exchange(staging, target):
        os.rename(staging, old)  # the staging name now holds the previous folder
    else:
        os.rename(target, old)
        try:
            os.rename(staging, target)
        except BaseException:
            os.rename(old, target)  # put the previous folder back
            raise
    shutil.rmtree(old, ignore_errors=True)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two existing paths in one step (Linux ``renameat2(RENAME_EXCHANGE)``).

    False where the kernel, the C library or the file system cannot; then nothing changed.
    """
    fn = _renameat2()
    if fn is None:
        return False
    import ctypes

    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP, getattr(errno, "ENOTSUP", errno.EOPNOTSUPP)):
        return False
    raise OSError(err, os.strerror(err), str(b))


@functools.lru_cache(maxsize=None)
def _renameat2():
    """The C library's ``renameat2`` (loaded on first use), or None where there is none."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


# ------------------------------------------------------------------------------ fsync
def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    """fsync a folder so that renames in it are durable (where folders can be opened)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _fsync_tree(root: Path) -> None:
    """fsync every regular file under ``root``, then every folder, deepest first."""
    for here, dirs, files in os.walk(root, topdown=False):
        for name in files:
            p = Path(here) / name
            if p.is_file() and not p.is_symlink():
                _fsync_file(p)
        _fsync_dir(Path(here))
