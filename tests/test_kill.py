"""Kill tests: `solve --out`, `reproduce --out` and `calibrate` killed (SIGKILL, SIGTERM) at many moments.

After every kill the destination is the old output or the new one, complete; no process
of the killed command is left running (its session, read from /proc, is empty); the next
complete run leaves no temporary debris; and a calibration resumed after the kills equals
an uninterrupted one.

Each command runs in its own session (``start_new_session``), so every process it starts
(SUMO pool workers, the multiprocessing resource tracker) shares its session id, and only
the command's own process is signalled: the others must end by themselves. With
``--scheduler`` the points run on the user's Dask cluster, whose workers are not ours and
stay.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from conftest import test_model

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")

BIN = Path(sys.executable).parent / "bimodal"
PNG_END = b"IEND\xaeB`\x82"


# ------------------------------------------------------------------------------ helpers
def session_pids(sid: int) -> dict[int, str]:
    """Live (not zombie) processes of session ``sid``: pid -> command line."""
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
            cmd = Path(f"/proc/{d}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()  # state ppid pgrp session ...
        if int(fields[3]) == sid and fields[0] not in ("Z", "X"):
            out[int(d)] = cmd.strip()
    return out


def wait_session_gone(sid: int, timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    left = session_pids(sid)
    while left and time.monotonic() < deadline:
        time.sleep(0.05)
        left = session_pids(sid)
    assert not left, f"processes of the killed command still running: {left}"


def snapshot(folder: Path) -> dict[str, str]:
    """Relative path -> SHA-256 of every file under ``folder`` (dot files included)."""
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def png_complete(path: Path) -> bool:
    data = path.read_bytes()
    return data.startswith(b"\x89PNG\r\n\x1a\n") and data.endswith(PNG_END)


def debris(folder: Path, name: str) -> list[str]:
    """Temporary, staging and moved-aside entries of ``folder/name`` (bimodal.fileio's names)."""
    pat = re.compile(rf"\.{re.escape(name)}\.(tmp|staging|old)-\d+-[0-9a-f]{{8}}")
    return sorted(e for e in os.listdir(folder) if pat.fullmatch(e))


def dot_files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob(".*")) if folder.exists() else []


class Run:
    """A command in its own session, to be signalled at some moment."""

    def __init__(self, args: list[str], cwd: Path | None = None):
        self.proc = subprocess.Popen([str(a) for a in args], cwd=cwd, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, start_new_session=True)
        self.t0 = time.monotonic()
        self.seen: dict[int, str] = {}

    def wait_for(self, condition, timeout_s: float = 120.0) -> bool:
        """Poll ``condition()`` until true (True) or the command ended first (False)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.seen.update(session_pids(self.proc.pid))
            if condition():
                return True
            if self.proc.poll() is not None:
                return False
            time.sleep(0.01)
        raise AssertionError("the moment to kill never came")

    def kill(self, sig: int) -> int | None:
        """Signal the command's own process (not its group); wait for it and its session."""
        self.seen.update(session_pids(self.proc.pid))
        try:
            os.kill(self.proc.pid, sig)
        except ProcessLookupError:
            pass
        try:
            self.proc.wait(timeout=60)
        finally:
            if self.proc.poll() is None:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        self.stderr = self.proc.stderr.read().decode(errors="replace")
        self.proc.stderr.close()
        wait_session_gone(self.proc.pid)
        return self.proc.returncode

    def finish(self, timeout_s: float = 300.0) -> int:
        try:
            self.proc.wait(timeout=timeout_s)
        finally:
            if self.proc.poll() is None:
                os.killpg(self.proc.pid, signal.SIGKILL)
        self.stderr = self.proc.stderr.read().decode(errors="replace")
        self.proc.stderr.close()
        wait_session_gone(self.proc.pid)
        return self.proc.returncode


def expected_rc(sig: int, rc: int) -> bool:
    """A command killed by ``sig`` exits by the signal, or (SIGTERM, once handled) with 130."""
    return rc in (-sig, 130) or rc == 0  # 0: it finished before the signal came


def after(delay_s: float):
    t = time.monotonic()
    return lambda: time.monotonic() - t >= delay_s


def appears(folder: Path, name: str, kinds=("staging", "tmp")):
    pat = re.compile(rf"\.{re.escape(name)}\.({'|'.join(kinds)})-\d+-[0-9a-f]{{8}}")
    return lambda: folder.exists() and any(pat.fullmatch(e) for e in os.listdir(folder))


# ------------------------------------------------------------------------------ solve --out
SOLVE_FILES = (".json", "_edges.csv", "_nodes.csv", "_paths.csv", ".png")  # at least these, per run


def _solve_complete(out: Path, gamma: str) -> bool:
    """``out`` holds exactly one run's complete output: its plan, tables and figure."""
    from bimodal import Plan

    stem = f"example_g{gamma}_drones"
    names = sorted(p.name for p in out.iterdir())
    if not (all(n.startswith(stem) for n in names) and {stem + s for s in SOLVE_FILES} <= set(names)):
        return False
    Plan.read(out / f"{stem}.json")
    return png_complete(out / f"{stem}.png") and all((out / n).read_text().endswith("\n")
                                                     for n in names if n.endswith(".csv"))


@pytest.mark.slow
def test_solve_out_killed_at_many_moments(tmp_path):
    model = tmp_path / "model.json"
    model.write_text(json.dumps(test_model().to_dict()))
    out = tmp_path / "out"

    def solve(gamma: str) -> Run:
        return Run([BIN, "solve", "example", "--latency-model", model, "--drones", "-g", gamma, "--out", out])

    assert solve("0").finish() == 0 and _solve_complete(out, "0")
    moments = [("delay", 0.3), ("delay", 0.7), ("delay", 1.0), ("delay", 1.3), ("staging", 0.0),
               ("staging", 0.05), ("staging", 0.15), ("delay", 1.6), ("staging", 0.1), ("delay", 1.9)]
    states = {"old": 0, "new": 0}
    leftovers = 0
    for i, (when, delay) in enumerate(moments):
        sig = (signal.SIGKILL, signal.SIGTERM)[i % 2]
        gamma = f"{(i + 1) / 100:g}"  # as the file names write it
        before = snapshot(out)
        run = solve(gamma)
        hit = run.wait_for(appears(tmp_path, "out") if when == "staging" else after(delay))
        if hit and delay and when == "staging":
            run.wait_for(after(delay))
        rc = run.kill(sig)
        assert expected_rc(sig, rc), (i, rc, run.stderr)
        if snapshot(out) == before:
            states["old"] += 1
        else:
            assert _solve_complete(out, gamma), (i, sorted(os.listdir(out)))
            states["new"] += 1
        leftovers += bool(debris(tmp_path, "out")) + bool(dot_files(out))
    assert states["old"] >= 1 and leftovers >= 1, (states, leftovers)  # the kills did hit the writing
    assert solve("1").finish() == 0 and _solve_complete(out, "1")
    assert debris(tmp_path, "out") == [] and dot_files(out) == []  # the next run removed the debris
    assert sorted(os.listdir(tmp_path)) == ["model.json", "out"]


# ------------------------------------------------------------------------------ reproduce --out
def _reproduction_complete(out: Path) -> bool:
    doc = json.loads((out / "reproduction.json").read_text())
    files = {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()}
    return files == set(doc["files"]) and all(png_complete(out / f) for f in files if f.endswith(".png"))


@pytest.mark.slow
def test_reproduce_out_killed_at_many_moments(tmp_path, networks_dir):
    out = tmp_path / "repro"

    def reproduce() -> Run:
        return Run([BIN, "reproduce", "--out", out, "--sweep-points", "3", "--data-dir", networks_dir])

    assert reproduce().finish() == 0 and _reproduction_complete(out)
    moments = [("delay", 0.5), ("delay", 1.2), ("delay", 1.8), ("staging", 0.0), ("staging", 0.2),
               ("staging", 0.5), ("delay", 2.4), ("staging", 0.1), ("staging", 1.0), ("delay", 3.2)]
    states = {"old": 0, "new": 0}
    leftovers = 0
    for i, (when, delay) in enumerate(moments):
        sig = (signal.SIGKILL, signal.SIGTERM)[i % 2]
        before = snapshot(out)
        run = reproduce()
        hit = run.wait_for(appears(tmp_path, "repro") if when == "staging" else after(delay))
        if hit and delay and when == "staging":
            run.wait_for(after(delay))
        rc = run.kill(sig)
        assert expected_rc(sig, rc), (i, rc, run.stderr)
        now = snapshot(out)
        if now == before:
            states["old"] += 1
        else:
            assert _reproduction_complete(out), (i, sorted(now))
            states["new"] += 1
        leftovers += bool(debris(tmp_path, "repro")) + bool(dot_files(out))
    assert states["old"] >= 1 and leftovers >= 1, (states, leftovers)
    assert reproduce().finish() == 0 and _reproduction_complete(out)
    assert debris(tmp_path, "repro") == [] and dot_files(out) == []
    assert sorted(os.listdir(tmp_path)) == ["repro"]


# ------------------------------------------------------------------------------ calibrate
SWEEP = ["--road", "two-lane", "--grid", "quick", "--ratios", "2", "--flow-step", "300", "--seed", "1",
         "--no-progress", "--workers", "2"]
N_POINTS = 2 * 11  # 2 ratios x flows 10, 300, ..., 3000
FIGURES = sorted(f"{k}_two-lane.png" for k in ("sumo_latency", "sumo_3d", "residuals"))
VOLATILE = {"sumo_wall_s", "sumo_cpu_s", "api"}  # differ between two runs of the same point


def _records(cache: Path) -> dict[str, dict]:
    """Every record of a cache (each must read back whole): road/key -> its stable fields."""
    out = {}
    for f in sorted((cache / "points").rglob("*.json")):
        if f.name.startswith("."):
            continue
        doc = json.loads(f.read_text())
        k = f"{f.parent.name}/{doc['key']}"
        assert k not in out and f.name == f"{doc['key']}.json"
        out[k] = {k2: v for k2, v in doc["point"].items() if k2 not in VOLATILE}
    return out


def _weights(model: Path) -> dict:
    from bimodal.latency import LatencyModel

    m = LatencyModel.load(model)
    return {name: (tuple(c.w), c.length_km) for name, c in m.classes.items()}


def _calibrate(cache: Path, out: Path, plots: Path) -> Run:
    return Run([sys.executable, "-m", "bimodal.calibration", *SWEEP, "--cache", cache, "--out", out,
                "--plots", plots])


def _scratch_dirs(pids) -> list[Path]:
    """The route-file scratch folders (bimodal.calibration.road) of processes ``pids``."""
    bases = {Path("/dev/shm"), Path(tempfile.gettempdir())}
    return [b / f"bimodal-sumo-{pid}" for b in bases for pid in pids if (b / f"bimodal-sumo-{pid}").exists()]


@pytest.mark.sumo
@pytest.mark.slow
def test_calibrate_killed_at_many_moments_resumes_to_the_uninterrupted_result(tmp_path):
    # the uninterrupted reference
    ref = tmp_path / "ref"
    assert _calibrate(ref / "cache", ref / "m.json", ref / "figs").finish() == 0
    reference, ref_w = _records(ref / "cache"), _weights(ref / "m.json")
    assert len(reference) == N_POINTS

    cache, out, plots = tmp_path / "cache", tmp_path / "m.json", tmp_path / "figs"
    out.write_text(json.dumps(test_model().to_dict()))  # an older model and figures, to be replaced
    plots.mkdir()
    for name in FIGURES:
        (plots / name).write_bytes(b"an older figure")

    def records_grow(n: int):
        start = len(_records(cache)) if cache.exists() else 0
        return lambda: cache.exists() and len(list((cache / "points").rglob("[!.]*.json"))) >= start + n

    # the moments: during start-up, the first (lowest-flow) points, the sweep, the fit and outputs
    moments = [("delay", 0.4), ("records", 1), ("records", 3), ("delay", 2.0), ("records", 3), ("records", 4),
               ("records", 2), ("records", 5), ("records", 30),  # the last one runs to the end
               ("outputs", 0.0), ("outputs", 0.3), ("delay", 1.2), ("outputs", 0.1), ("outputs", 0.6)]
    workers_seen: set[int] = set()
    kinds = {"old": 0, "new": 0}
    for i, (when, arg) in enumerate(moments):
        sig = (signal.SIGKILL, signal.SIGTERM)[i % 2]
        before_records = _records(cache) if cache.exists() else {}
        before_model, before_plots = out.read_bytes(), snapshot(plots)
        run = _calibrate(cache, out, plots)
        if when == "delay":
            cond = after(arg)
        elif when == "records":
            cond = records_grow(arg)
        else:
            staging, tmp = appears(tmp_path, "figs", ("staging",)), appears(tmp_path, "m.json", ("tmp",))
            cond = lambda: staging() or tmp()  # noqa: E731
        hit = run.wait_for(cond)
        if hit and when == "outputs" and arg:
            run.wait_for(after(arg))
        rc = run.kill(sig)
        assert expected_rc(sig, rc), (i, rc, run.stderr[-2000:])
        workers_seen |= {pid for pid, cmd in run.seen.items() if "multiprocessing.spawn" in cmd}
        # the cache holds whole records only, each equal to the uninterrupted run's
        now = _records(cache) if cache.exists() else {}
        assert before_records.items() <= now.items() and all(reference[k] == v for k, v in now.items()), i
        # the model and the figures folder: each the old one or the new one, complete
        if out.read_bytes() != before_model:
            assert _weights(out) == ref_w, i
            kinds["new"] += 1
        else:
            kinds["old"] += 1
        if snapshot(plots) != before_plots:
            assert sorted(os.listdir(plots)) == FIGURES and all(png_complete(plots / f) for f in FIGURES), i
    assert len(workers_seen) >= 2, "no kill hit the sweep while its workers ran"
    assert kinds["old"] >= 1 and kinds["new"] >= 1, kinds
    # resume: the cache, the model and the figures equal the uninterrupted run's
    run = _calibrate(cache, out, plots)
    assert run.finish() == 0, run.stderr[-2000:]
    assert _records(cache) == reference
    assert _weights(out) == ref_w
    assert sorted(os.listdir(plots)) == FIGURES and all(png_complete(plots / f) for f in FIGURES)
    # no debris after the next run: record temporaries, output staging, route scratch folders
    assert dot_files(cache / "points") == [] and dot_files(cache / "runs") == []
    assert debris(tmp_path, "m.json") == [] and debris(tmp_path, "figs") == [] and dot_files(plots) == []
    assert _scratch_dirs(workers_seen) == []
    from bimodal.calibration.road import _BUILD_DIR, _net_base

    nets = _net_base(None)
    stale = [e for e in os.listdir(nets) if (m := _BUILD_DIR.fullmatch(e)) and int(m.group(1)) in workers_seen]
    assert stale == []


@pytest.mark.sumo
@pytest.mark.slow
def test_calibrate_on_a_users_scheduler_killed_leaves_nothing_of_ours(tmp_path):
    """With --scheduler the points run on the user's Dask cluster: a killed calibrate leaves no
    process of its own, whole records only, and the cluster's workers running (they are not ours)."""
    distributed = pytest.importorskip("distributed")
    cache = tmp_path / "cache"
    # more points than SWEEP (3 ratios, 100 veh/h steps): a loaded machine once let all 22 of
    # SWEEP's finish between the first cached record and the signal
    args = ["--road", "two-lane", "--grid", "quick", "--ratios", "3", "--flow-step", "100", "--seed", "1",
            "--no-progress"]
    n_points = 3 * 31  # 3 ratios x flows 10, 100, ..., 3000
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            workers = set(client.scheduler_info()["workers"])
        for sig in (signal.SIGKILL, signal.SIGTERM):
            start = len(list((cache / "points").rglob("[!.]*.json"))) if cache.exists() else 0
            run = Run([sys.executable, "-m", "bimodal.calibration", *args, "--scheduler", cluster.scheduler_address,
                       "--cache", cache])
            run.wait_for(lambda: cache.exists() and len(list((cache / "points").rglob("[!.]*.json"))) > start)
            rc = run.kill(sig)  # and its session is empty
            assert expected_rc(sig, rc), (rc, run.stderr[-2000:])
            assert set(run.seen) == {run.proc.pid}, run.seen  # it started no process of its own
        with distributed.Client(cluster) as client:
            assert set(client.scheduler_info()["workers"]) == workers  # the cluster's workers still serve
    records = _records(cache)
    assert 2 <= len(records) < n_points


# ------------------------------------------------------------------------------ workers die with their parent
_ORPHAN = r"""
import multiprocessing as mp, os, sys, time
from bimodal import _processes

def child(how, parent, ready):
    if how == "watchdog":
        _processes.start_parent_watchdog(parent, 0.1)
    else:
        assert _processes.set_parent_death_signal()
    open(ready, "w").close()
    time.sleep(60)

if __name__ == "__main__":
    ready = sys.argv[2] + ".ready"
    p = mp.get_context("spawn").Process(target=child, args=(sys.argv[1], os.getpid(), ready))
    p.start()
    deadline = time.monotonic() + 50
    while not os.path.exists(ready) and time.monotonic() < deadline:
        time.sleep(0.01)
    with open(sys.argv[2], "w") as fh:
        fh.write(str(p.pid))
    os._exit(0)  # die without terminating the child
"""


@pytest.mark.parametrize("how", ["watchdog", "pdeathsig"])
def test_a_worker_ends_when_its_parent_dies(tmp_path, how):
    """Each of the two mechanisms alone ends a worker whose parent exits without stopping it."""
    script = tmp_path / "orphan.py"
    script.write_text(_ORPHAN)
    pid_file = tmp_path / "child.pid"
    # no pipes: the child would hold them open, and run() wait for it
    r = subprocess.run([sys.executable, str(script), how, str(pid_file)], stdin=subprocess.DEVNULL,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=60, start_new_session=True)
    assert r.returncode == 0
    child = int(pid_file.read_text())
    deadline = time.monotonic() + 5
    while _alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    if _alive(child):
        os.kill(child, signal.SIGKILL)
        pytest.fail(f"the worker {child} outlived its parent ({how})")


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2:].split()[0] not in ("Z", "X")
