"""bimodal.fileio: modes under the umask, old-or-new folders, debris of killed runs, bad targets."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bimodal import fileio
from bimodal._processes import pid_alive
from bimodal.errors import BimodalError, InputError
from bimodal.fileio import (
    atomic_directory,
    atomic_output,
    atomic_write_bytes,
    atomic_write_text,
    check_replaceable_dir,
    check_writable_dir,
)


# ------------------------------------------------------------------------------ helpers
@pytest.fixture
def umask():
    """Set the process umask for one test and restore it afterwards."""
    saved = os.umask(0o022)
    os.umask(saved)

    def set_(value: int) -> int:
        os.umask(value)
        return value

    yield set_
    os.umask(saved)


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def _tree(root: Path) -> dict[str, bytes | None]:
    """Relative path -> bytes (files) or None (folders), everything under ``root``."""
    return {p.relative_to(root).as_posix(): (p.read_bytes() if p.is_file() else None)
            for p in sorted(root.rglob("*"))}


def _siblings(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def _dead_pid() -> int:
    """A process id no process has: above the kernel's pid_max where it can be read."""
    try:
        pid = int(Path("/proc/sys/kernel/pid_max").read_text()) + 1
    except (OSError, ValueError):
        child = subprocess.Popen([sys.executable, "-c", "pass"])
        child.wait()
        pid = child.pid
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    return pid


def _write_folder(path: Path, files: dict[str, str]) -> None:
    with atomic_directory(path) as tmp:
        for name, text in files.items():
            (tmp / name).parent.mkdir(parents=True, exist_ok=True)
            (tmp / name).write_text(text)


# ------------------------------------------------------------------------------ modes
@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002])
def test_files_get_the_umask_mode(tmp_path, umask, mask):
    umask(mask)
    a = atomic_write_text(tmp_path / "a.txt", "text\n")
    b = atomic_write_bytes(tmp_path / "sub" / "b.bin", b"\x00\x01")
    with atomic_output(tmp_path / "c.png") as tmp:
        assert _mode(tmp) == 0o666 & ~mask  # the temporary file already has it
        tmp.write_bytes(b"png")
    for p in (a, b, tmp_path / "c.png"):
        assert _mode(p) == 0o666 & ~mask, p
    assert _mode(tmp_path / "sub") == 0o777 & ~mask
    assert a.read_text() == "text\n" and b.read_bytes() == b"\x00\x01"


@pytest.mark.parametrize("mask", [0o022, 0o077])
def test_folders_get_the_umask_mode(tmp_path, umask, mask):
    umask(mask)
    out = tmp_path / "deeper" / "out"
    with atomic_directory(out) as tmp:
        (tmp / "figs").mkdir()
        (tmp / "figs" / "f.png").write_bytes(b"png")
        atomic_write_text(tmp / "report.md", "# r\n")
    assert _mode(out) == 0o777 & ~mask
    assert _mode(out / "figs") == 0o777 & ~mask
    assert _mode(tmp_path / "deeper") == 0o777 & ~mask
    assert _mode(out / "report.md") == _mode(out / "figs" / "f.png") == 0o666 & ~mask


def test_text_is_written_untranslated(tmp_path):
    p = atomic_write_text(tmp_path / "t.csv", "a,b\r\nc,ü\n")
    assert p == tmp_path / "t.csv"
    assert p.read_bytes() == "a,b\r\nc,ü\n".encode("utf-8")


# ------------------------------------------------------------------------------ old or new
@pytest.fixture(params=["exchange", "two-renames"])
def swap(request, monkeypatch):
    """Run a test with the kernel's one-step exchange and with the two-rename fallback."""
    if request.param == "two-renames":
        monkeypatch.setattr(fileio, "_exchange", lambda a, b: False)
    elif fileio._renameat2() is None:
        pytest.skip("no renameat2 on this platform")
    return request.param


def test_folder_is_replaced_whole(tmp_path, swap):
    out = tmp_path / "out"
    _write_folder(out, {"a.txt": "old a", "only_old.txt": "x", "sub/s.txt": "old s"})
    with atomic_directory(out) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(f".out.staging-{os.getpid()}-")
        assert list(tmp.iterdir()) == []
        (tmp / "a.txt").write_text("new a")
        assert _tree(out) == {"a.txt": b"old a", "only_old.txt": b"x", "sub": None, "sub/s.txt": b"old s"}
    assert _tree(out) == {"a.txt": b"new a"}
    assert _siblings(tmp_path) == ["out"]  # staging and moved-aside folders are gone


def test_target_never_missing_during_the_exchange(tmp_path, monkeypatch):
    """With renameat2 the old folder is swapped for the new one in one step: after every
    rename of the swap there is a complete folder at the target."""
    if fileio._renameat2() is None:
        pytest.skip("no renameat2 on this platform")
    out = tmp_path / "out"
    _write_folder(out, {"a.txt": "old"})
    seen: list[bytes] = []
    real_rename = os.rename

    def rename(src, dst):
        real_rename(src, dst)
        seen.append((out / "a.txt").read_bytes())

    monkeypatch.setattr(fileio.os, "rename", rename)
    _write_folder(out, {"a.txt": "new"})
    assert seen == [b"new"]  # only the move of the previous folder aside, after the exchange


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt, OSError])
def test_exception_mid_write_leaves_the_old_folder(tmp_path, swap, exc):
    out = tmp_path / "out"
    _write_folder(out, {"a.txt": "old a", "sub/s.txt": "old s"})
    before = _tree(out)
    expect = BimodalError if exc is OSError else exc  # an OSError while writing is reported as ours
    with pytest.raises(expect):
        with atomic_directory(out) as tmp:
            (tmp / "a.txt").write_text("half")
            (tmp / "sub").mkdir()
            raise exc("simulated failure mid-write")
    assert _tree(out) == before
    assert _siblings(tmp_path) == ["out"]


def test_exception_on_a_new_folder_leaves_nothing(tmp_path, swap):
    with pytest.raises(RuntimeError):
        with atomic_directory(tmp_path / "fresh") as tmp:
            (tmp / "a.txt").write_text("x")
            raise RuntimeError("boom")
    assert _siblings(tmp_path) == []


def test_failed_swap_puts_the_old_folder_back(tmp_path, monkeypatch):
    """Two-rename fallback: if the new folder cannot be renamed in, the old one returns."""
    out = tmp_path / "out"
    _write_folder(out, {"a.txt": "old"})
    monkeypatch.setattr(fileio, "_exchange", lambda a, b: False)
    real_rename = os.rename

    def rename(src, dst):
        if ".staging-" in str(src) and Path(dst) == out:
            raise OSError(28, "No space left on device", str(dst))
        return real_rename(src, dst)

    monkeypatch.setattr(fileio.os, "rename", rename)
    with pytest.raises(BimodalError, match="No space left") as info:
        with atomic_directory(out) as tmp:
            (tmp / "a.txt").write_text("new")
    assert not isinstance(info.value, InputError) and isinstance(info.value.__cause__, OSError)
    assert _tree(out) == {"a.txt": b"old"}
    assert _siblings(tmp_path) == ["out"]


def test_file_exception_leaves_the_old_file(tmp_path):
    p = atomic_write_text(tmp_path / "f.json", "old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_output(p) as tmp:
            tmp.write_text("half")
            raise KeyboardInterrupt
    assert p.read_text() == "old" and _siblings(tmp_path) == ["f.json"]


# ------------------------------------------------------------------------------ debris
def test_debris_of_a_dead_run_is_removed(tmp_path):
    dead = _dead_pid()
    out = tmp_path / "out"
    _write_folder(out, {"a.txt": "old"})
    staging = tmp_path / f".out.staging-{dead}-0123abcd"
    (staging / "sub").mkdir(parents=True)
    (staging / "sub" / "half.png").write_bytes(b"x")
    old = tmp_path / f".out.old-{dead}-deadbeef"
    old.mkdir()
    file_tmp = tmp_path / f".f.txt.tmp-{dead}-00ff00ff"
    file_tmp.write_text("half")
    _write_folder(out, {"a.txt": "new"})
    assert not staging.exists() and not old.exists()
    assert file_tmp.exists()  # another target's debris: left for that target's next write
    atomic_write_text(tmp_path / "f.txt", "done")
    assert _siblings(tmp_path) == ["f.txt", "out"]


def test_live_and_foreign_debris_is_kept(tmp_path):
    dead = _dead_pid()
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        keep = [
            tmp_path / f".out.staging-{os.getpid()}-0123abcd",    # this process (another thread)
            tmp_path / f".out.staging-{sleeper.pid}-0123abcd",    # another live run
            tmp_path / f".other.staging-{dead}-0123abcd",         # another target
            tmp_path / f".out.staging-{dead}-nothex00",           # not a name fileio makes
            tmp_path / ".out.abcd1234.tmp",                       # mkstemp-style: no pid to judge
        ]
        for p in keep:
            p.mkdir()
        _write_folder(tmp_path / "out", {"a.txt": "x"})
        assert all(p.is_dir() for p in keep)
    finally:
        sleeper.kill()
        sleeper.wait()


def test_moved_aside_folder_is_kept_while_the_target_is_missing(tmp_path):
    """A run killed between the two renames of the fallback leaves the only complete copy."""
    dead = _dead_pid()
    old = tmp_path / f".out.old-{dead}-0123abcd"
    old.mkdir()
    (old / "a.txt").write_text("the previous run")
    check = tmp_path / "unrelated"
    check.mkdir()
    fileio._remove_debris(tmp_path / "out")
    assert (old / "a.txt").read_text() == "the previous run"
    (tmp_path / "out").mkdir()
    fileio._remove_debris(tmp_path / "out")
    assert not old.exists()


def test_killed_writer_leaves_debris_that_the_next_run_removes(tmp_path):
    """A real SIGKILL mid-write: the next write to the same folder cleans up after it."""
    out = tmp_path / "out"
    code = (
        "import sys, time\n"
        "from pathlib import Path\n"
        "from bimodal.fileio import atomic_directory\n"
        "with atomic_directory(sys.argv[1]) as tmp:\n"
        "    (tmp / 'half.txt').write_text('x')\n"
        "    print(tmp, flush=True)\n"
        "    time.sleep(60)\n"
    )
    child = subprocess.Popen([sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        staging = Path(child.stdout.readline().strip())
        assert staging.is_dir() and staging.parent == tmp_path
    finally:
        child.kill()
        child.wait()
    assert staging.is_dir() and not out.exists()  # SIGKILL: nothing could clean up
    deadline = time.monotonic() + 10
    while pid_alive(child.pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    _write_folder(out, {"a.txt": "x"})
    assert _siblings(tmp_path) == ["out"]


# ------------------------------------------------------------------------------ bad targets
def test_a_file_is_refused_as_a_folder(tmp_path):
    f = tmp_path / "out"
    f.write_text("keep")
    for check in (check_writable_dir, check_replaceable_dir):
        with pytest.raises(InputError, match=r"^out_dir: .*out exists and is not a folder; expected a folder"):
            check(f)
    with pytest.raises(InputError, match=r"^results_dir: .*not a folder") as info:
        check_writable_dir(f, parameter="results_dir")
    assert info.value.parameter == "results_dir"  # the CLI maps it to its flag
    with pytest.raises(InputError, match="not a folder"):
        with atomic_directory(f) as tmp:  # refused before the block runs
            pytest.fail(f"atomic_directory yielded {tmp}")
    assert f.read_text() == "keep" and _siblings(tmp_path) == ["out"]


def test_a_parent_that_is_a_file_is_refused(tmp_path):
    f = tmp_path / "file"
    f.write_text("keep")
    with pytest.raises(InputError, match=r"^out_dir: cannot create .*file/a/b: .*file is not a folder"):
        check_writable_dir(f / "a" / "b")
    with pytest.raises(InputError, match=r"file is not a folder"):
        with atomic_directory(f / "out"):
            pytest.fail("atomic_directory yielded")
    with pytest.raises(InputError, match=r"^path: cannot write .*file/x.txt: .*file is not a folder"):
        atomic_write_text(f / "x.txt", "x")
    assert f.read_text() == "keep" and _siblings(tmp_path) == ["file"]


def test_a_folder_is_refused_as_a_file(tmp_path):
    (tmp_path / "d").mkdir()
    with pytest.raises(InputError, match=r"^model: .*d is a folder; expected the path of a file"):
        atomic_write_text(tmp_path / "d", "x", parameter="model")
    assert _siblings(tmp_path) == ["d"]


def test_a_symlink_is_refused_as_a_folder_to_replace(tmp_path):
    (tmp_path / "real").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "real")
    check_writable_dir(tmp_path / "link")  # writing into it is fine
    with pytest.raises(InputError, match="symbolic link"):
        with atomic_directory(tmp_path / "link"):
            pytest.fail("atomic_directory yielded")
    assert (tmp_path / "link").is_symlink()


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs /proc")
def test_a_folder_that_cannot_be_created_is_refused():
    with pytest.raises(InputError, match=r"^out_dir: cannot create /proc/bimodal-x/y: creating an entry in /proc"):
        check_writable_dir("/proc/bimodal-x/y")
    with pytest.raises(InputError) as info:
        atomic_write_text("/proc/bimodal-x.txt", "x")
    assert isinstance(info.value.__cause__, OSError) and "/proc/bimodal-x.txt" in str(info.value)
    assert info.value.parameter == "path"


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="permissions do not bind root")
def test_a_read_only_folder_is_refused(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(InputError, match="cannot create"):
            check_writable_dir(ro / "out")
        with pytest.raises(InputError, match="cannot write into"):
            check_writable_dir(ro)
    finally:
        ro.chmod(0o700)


def test_checks_pass_and_leave_nothing(tmp_path):
    assert check_writable_dir(tmp_path / "a" / "b") == tmp_path / "a" / "b"
    (tmp_path / "c").mkdir()
    check_writable_dir(tmp_path / "c")
    check_replaceable_dir(tmp_path / "c")
    assert _siblings(tmp_path) == ["c"] and _siblings(tmp_path / "c") == []


def test_a_parent_another_process_creates_meanwhile_is_accepted(tmp_path, monkeypatch):
    """Workers writing into one new folder race to create it: a parent that appears between
    the checks (here: while it is looked at) is a folder, not an error."""
    parent = tmp_path / "shared"
    real_lexists = os.path.lexists
    looks = []

    def lexists(path):
        if Path(path) == parent:
            looks.append(path)
            if not real_lexists(path):  # the other worker wins the race now
                parent.mkdir()
        return real_lexists(path)

    monkeypatch.setattr(fileio.os.path, "lexists", lexists)
    atomic_write_text(parent / "sub" / "record.json", "{}")
    assert looks
    assert (parent / "sub" / "record.json").read_text() == "{}"


# ------------------------------------------------------------------------------ CSV from columns
def _dict_writer_text(columns: dict, lineterminator: str = "\r\n") -> str:
    """The previous writer: one dict per row through csv.DictWriter (the reference bytes)."""
    import csv
    import io

    import numpy as np

    lists = {k: v.tolist() if isinstance(v, np.ndarray) else list(v) for k, v in columns.items()}
    n = len(next(iter(lists.values())))
    rows = [{k: v[i] for k, v in lists.items()} for i in range(n)]
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator=lineterminator)
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()


def _odd_table():
    import numpy as np

    return {
        "float": np.array([0.1, 1e-300, 5e-324, np.nan, np.inf, -np.inf, -0.0, 1e22, 2.0 / 3.0]),
        "int": np.array([0, -1, 2**62, 7, 8, 9, 10, 11, 12], dtype=np.int64),
        "bool": np.array([True, False] * 4 + [True]),
        "text": ["plain", "a,b", 'say "hi"', "line\nbreak", "cr\rhere", "", " lead", "é", "x"],
        "mixed": [None, 1, 2.5, True, "", "q,", float("nan"), None, "z"],
        'odd "name", here': ["a"] * 9,
    }


@pytest.mark.parametrize("lineterminator", ["\r\n", "\n"])
def test_columns_text_is_the_dict_writers(lineterminator):
    cols = _odd_table()
    assert fileio.csv_columns_text(cols, lineterminator=lineterminator) == _dict_writer_text(cols, lineterminator)


def test_columns_text_of_one_column_writes_empty_cells_as_the_csv_module():
    for cols in ({"a": ["", "x", None]}, {"": ["", "y"]}, {"v": [0.5, 1.5]}):
        assert fileio.csv_columns_text(cols) == _dict_writer_text(cols)


def test_columns_random_tables_match_the_dict_writer():
    import random

    import numpy as np

    rng = random.Random(7)
    alphabet = ["a", ",", '"', "\r", "\n", " ", "'", "\t", "é", "\\"]
    for _ in range(300):
        n = rng.randint(1, 5)
        cols = {}
        for j in range(rng.randint(1, 4)):
            kind = rng.choice("fibsm")
            name = "".join(rng.choice(alphabet) for _ in range(rng.randint(0, 3))) + str(j)
            if kind == "f":
                cols[name] = np.array([rng.choice([0.1, 1e-300, np.nan, np.inf, 123.456, rng.random()])
                                       for _ in range(n)])
            elif kind == "i":
                cols[name] = np.array([rng.randint(-10**12, 10**12) for _ in range(n)])
            elif kind == "b":
                cols[name] = np.array([rng.random() < 0.5 for _ in range(n)])
            elif kind == "s":
                cols[name] = ["".join(rng.choice(alphabet) for _ in range(rng.randint(0, 4))) for _ in range(n)]
            else:
                cols[name] = [rng.choice([None, 1, 2.5, False, "x,y", "", "z"]) for _ in range(n)]
        for lt in ("\r\n", "\n"):
            assert fileio.csv_columns_text(cols, lineterminator=lt) == _dict_writer_text(cols, lt), cols


def test_columns_without_rows_write_an_empty_file(tmp_path):
    import numpy as np

    p = fileio.atomic_write_columns(tmp_path / "t.csv", {"a": np.zeros(0), "b": []})
    assert p.read_bytes() == b""


def test_atomic_write_columns_writes_the_bytes_atomically(tmp_path):
    cols = _odd_table()
    p = fileio.atomic_write_columns(tmp_path / "sub" / "t.csv", cols)
    assert p.read_bytes() == _dict_writer_text(cols).encode("utf-8")
    assert [q.name for q in p.parent.iterdir()] == ["t.csv"]


def test_columns_of_different_lengths_or_shapes_are_refused(tmp_path):
    import numpy as np

    with pytest.raises(InputError, match="columns: of different lengths") as err:
        fileio.atomic_write_columns(tmp_path / "t.csv", {"a": [1, 2], "b": [1]})
    assert err.value.parameter == "columns"
    with pytest.raises(InputError, match="columns: column 'a' has shape"):
        fileio.csv_columns_text({"a": np.zeros((2, 2))})
    assert not (tmp_path / "t.csv").exists()


def test_cells_then_text_is_the_columns_text():
    cols = _odd_table()
    for lt in ("\r\n", "\n"):
        cells = {k: fileio.csv_cells(v, lineterminator=lt) for k, v in cols.items()}
        assert fileio.csv_cells_text(cells, lineterminator=lt) == fileio.csv_columns_text(cols, lineterminator=lt)
    assert fileio.csv_cells_text({"a": []}) == ""
    with pytest.raises(InputError, match="cells: columns of different lengths") as err:
        fileio.csv_cells_text({"a": ["1"], "b": []})
    assert err.value.parameter == "cells"
