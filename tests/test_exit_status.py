"""Every exit status the CLI can return is in the README's list, and a test here produces each.

The statuses the CLI can return are read from the code: the ``exit_code`` of every
:class:`~bimodal.errors.BimodalError` class, click's for a bad command line, and the
literal statuses of ``bimodal.cli`` (``return N`` in ``main``, ``typer.Exit(N)``). Each
documented status is then produced by a real command: one line on stderr, no traceback.
"""

from __future__ import annotations

import errno
import inspect
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import click
import pytest

import bimodal.cli as cli
import bimodal.errors as errors
from bimodal.cli import main

from conftest import REPO, test_model

BIN = Path(sys.executable).parent / "bimodal"


def documented_statuses() -> dict[int, str]:
    """The README's list of exit statuses: status -> what it means."""
    text = " ".join((REPO / "README.md").read_text(encoding="utf-8").split())
    found = re.findall(r"non-zero exit status \(([^)]*)\)", text)
    assert len(found) == 1, found
    items = [item.strip() for item in found[0].split(",")]
    out = {}
    for item in items:
        m = re.fullmatch(r"(\d+) (.+)", item)
        assert m, item
        out[int(m.group(1))] = m.group(2)
    return out


def possible_statuses() -> set[int]:
    """Every non-zero status the CLI can return, read from the code."""
    codes: set[int] = set()
    stack = [errors.BimodalError]
    while stack:
        cls = stack.pop()
        codes.add(cls.exit_code)
        stack.extend(cls.__subclasses__())
    codes |= {click.UsageError.exit_code, click.ClickException.exit_code}  # bad command line, click's own
    src = inspect.getsource(cli)
    codes |= {int(n) for n in re.findall(r"typer\.Exit\((\d+)\)", src)}
    codes |= {int(n) for n in re.findall(r"return (\d+)\b", inspect.getsource(cli.main))}
    return codes - {0}


# ------------------------------------------------------------------------------ one case per status
@pytest.fixture
def model_file(tmp_path) -> Path:
    p = tmp_path / "model.json"
    p.write_text(json.dumps(test_model().to_dict()))
    return p


def _io_error(tmp_path, model_file, monkeypatch):
    """1: writing fails for a reason that is not the target's (here: EIO while syncing)."""
    import bimodal.fileio as fileio

    def broken(path):
        raise OSError(errno.EIO, "Input/output error", str(path))

    monkeypatch.setattr(fileio, "_fsync_file", broken)
    return ["solve", "--latency-model", str(model_file), "-g", "1", "--drones", "--out", str(tmp_path / "out")]


def _bad_input(tmp_path, model_file, monkeypatch):
    return ["solve", "--latency-model", str(model_file), "-g", "1.5"]


def _data(tmp_path, model_file, monkeypatch):
    return ["solve", "sioux-falls", "--latency-model", str(model_file), "--data-dir", str(tmp_path / "nowhere")]


def _infeasible(tmp_path, model_file, monkeypatch):
    return ["solve", "--latency-model", str(model_file), "--budget", "1"]


def _solver(tmp_path, model_file, monkeypatch):
    monkeypatch.setitem(sys.modules, "osqp", None)  # the backend is not installed
    return ["solve", "--latency-model", str(model_file), "-g", "1", "--drones", "--solver", "osqp"]


QUICK = ["calibrate", "--road", "two-lane", "--grid", "quick", "--ratios", "1", "--flow-step", "1500", "--no-progress",
         "--workers", "1"]


def _sumo(tmp_path, model_file, monkeypatch):
    for module in ("sumo", "libsumo", "traci"):  # SUMO is not installed
        monkeypatch.setitem(sys.modules, module, None)
    return [*QUICK, "--cache", str(tmp_path / "cache")]


def _calibration_cache(tmp_path, model_file, monkeypatch):
    from bimodal.calibration.sweep import grid_points, make_grid

    cache = tmp_path / "cache"
    p = grid_points(make_grid("quick", 1, 1500.0), ["two-lane"], 0)[0]
    (cache / "points" / "two-lane").mkdir(parents=True)
    (cache / "points" / "two-lane" / f"{p.key}.json").write_text("{ truncated")
    return [*QUICK, "--cache", str(cache)]


CASES = {
    1: (_io_error, r"writing .* failed: Input/output error"),
    2: (_bad_input, r"gamma"),
    3: (_data, r"nowhere.*not found"),
    4: (_infeasible, r"budget"),
    5: (_solver, r"pip install osqp"),
    6: (_sumo, r"install .*eclipse-sumo"),
    7: (_calibration_cache, r"corrupt calibration record"),
}


@pytest.mark.sumo
def test_a_damaged_validation_record_is_status_7(tmp_path, capsys):
    """7 is also the validation cache's (bimodal.errors.ValidationCacheError): a seed record
    damaged after a run is refused on the rerun, in one line naming the file."""
    cache = tmp_path / "cache"
    args = ["validate", "example", "--gamma", "0.5", "--drones", "--seeds", "1", "--warmup-min", "0.5",
            "--measure-min", "1", "--drain-max-min", "0.5", "--workers", "1", "--no-progress", "--cache", str(cache)]
    assert main(args) == 0
    (record,) = (cache / "validation").glob("*/seed-0.json")
    record.write_text("{ truncated")
    capsys.readouterr()
    assert main(args) == errors.ValidationCacheError.exit_code == 7
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "corrupt validation record" in lines[0], lines
    assert str(record) in lines[0]


@pytest.mark.parametrize("status", sorted(CASES))
def test_each_status_is_produced_in_one_line(status, tmp_path, model_file, monkeypatch, capsys):
    make, pattern = CASES[status]
    args = make(tmp_path, model_file, monkeypatch)
    capsys.readouterr()
    assert main(args) == status
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("solved gamma")]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err and re.search(pattern, lines[0]), lines[0]


def test_a_bad_command_line_is_status_2(capsys):
    assert main(["solve", "--bogus"]) == click.UsageError.exit_code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: No such option: --bogus") and "\n" not in err


@pytest.mark.sumo
def test_interrupted_is_status_130(tmp_path):
    """Ctrl-C (SIGINT) mid-sweep: status 130 and one line saying how to resume."""
    cache = tmp_path / "cache"
    # enough points that the sweep cannot finish between its first cached point and the signal
    # (with 2 ratios at a 500 veh/h step a quiet machine once did: status 0)
    args = [str(BIN), "calibrate", "--road", "two-lane", "--grid", "quick", "--ratios", "3", "--flow-step", "250",
            "--no-progress", "--workers", "2", "--cache", str(cache)]
    # Ctrl-C as a shell delivers it: the child starts with SIGINT's default action, whatever
    # an earlier test left in this process (an ignored SIGINT is inherited, and Python then
    # installs no KeyboardInterrupt handler: a fresh-clone suite run exited 0 here)
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not list((cache / "points").rglob("[!.]*.json")) and proc.poll() is None:
            time.sleep(0.02)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines == ["interrupted; finished points are cached, rerun the same command to resume"], err


def _release_unlocked_lock(*args, **kwargs):
    """What a worker pool's wait raised when SIGTERM's KeyboardInterrupt arrived while threading
    re-took a condition's lock (a fresh-clone run of test_val_kill): the interrupt as context."""
    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt:
        raise RuntimeError("release unlocked lock")


@pytest.mark.parametrize("command, module, name, message", [
    (["validate", "example", "--seeds", "1", "--no-progress"], "bimodal.validation", "validate",
     "interrupted; finished seeds are cached, rerun the same command to resume"),
    (["calibrate", "--road", "two-lane", "--grid", "quick", "--no-progress"], "bimodal.calibration", "calibrate",
     "interrupted; finished points are cached, rerun the same command to resume"),
])
def test_an_interrupt_inside_a_pools_wait_is_status_130(command, module, name, message, monkeypatch, capsys):
    import importlib

    monkeypatch.setattr(importlib.import_module(module), name, _release_unlocked_lock)
    capsys.readouterr()
    assert main(command) == 130
    err = capsys.readouterr().err
    assert [ln for ln in err.splitlines() if ln.strip()] == [message], err


def test_interrupted_sees_an_interrupt_in_the_context_only():
    assert cli._interrupted(KeyboardInterrupt())
    with pytest.raises(RuntimeError) as info:
        _release_unlocked_lock()
    assert cli._interrupted(info.value)
    assert not cli._interrupted(RuntimeError("release unlocked lock"))
    a, b = ValueError("a"), ValueError("b")
    a.__context__, b.__context__ = b, a  # (a cycle ends the walk)
    assert not cli._interrupted(a)
    assert main(["solve", "--bogus"]) == 2  # (a usage error stays one)


# ------------------------------------------------------------------------------ the list
def test_every_status_the_cli_can_return_is_documented():
    documented = documented_statuses()
    assert set(documented) == possible_statuses(), (documented, possible_statuses())
    assert 0 not in documented


def test_every_documented_status_is_produced_by_a_test():
    produced = set(CASES) | {2, 130}  # 2 also by test_a_bad_command_line..., 130 by test_interrupted...
    assert set(documented_statuses()) == produced
