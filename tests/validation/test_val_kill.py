"""bimodal validate killed with SIGTERM mid-run: exit 130, workers gone, finished seeds kept, resume simulates the rest."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.sumo, pytest.mark.slow]


def _children(pid: int) -> set[int]:
    out: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out |= {int(c) for c in (task / "children").read_text().split()}
        except OSError:
            pass
    return out


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is gone for our purposes
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_then_resume(tmp_path):
    cache = tmp_path / "cache"
    cmd = [sys.executable, "-m", "bimodal.cli", "validate", "example", "--gamma", "0.5", "--drones", "--seeds", "3",
           "--workers", "2", "--warmup-min", "2", "--measure-min", "5", "--drain-max-min", "5", "--cache", str(cache),
           "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    workers: set[int] = set()
    while time.monotonic() < deadline and not list(cache.glob("validation/*/seed-*.json")):
        workers |= _children(proc.pid)
        time.sleep(0.05)
    assert list(cache.glob("validation/*/seed-*.json")), "no seed finished in time"
    workers |= _children(proc.pid)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted; finished seeds are cached" in err
    time.sleep(0.5)
    assert not [w for w in workers if _alive(w)]  # no SUMO worker left behind
    kept = sorted(p.name for p in cache.glob("validation/*/seed-*.json"))
    assert 1 <= len(kept) < 3
    assert not list(cache.glob("validation/*/.*tmp*"))  # no half-written record
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"{3 - len(kept)} seed(s) simulated, {len(kept)} from the cache" in done.stdout
