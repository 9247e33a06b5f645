"""Worker processes (bimodal._processes): alive or not, and a pool stopped at once.

That workers end with their parent is tested in tests/test_kill.py (a killed run)."""

from __future__ import annotations

import multiprocessing as mp
import os
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor

from bimodal._processes import pid_alive, stop_pool


def test_this_process_runs_and_an_ended_one_does_not():
    assert pid_alive(os.getpid())
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()  # ended and reaped
    assert not pid_alive(child.pid)
    assert pid_alive(0) and pid_alive(-1)  # no pid to probe: cannot be told


def test_a_zombie_does_not_run():
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    deadline = time.monotonic() + 30
    while pid_alive(child.pid) and time.monotonic() < deadline:  # ended, not yet reaped
        time.sleep(0.01)
    assert not pid_alive(child.pid)
    assert os.path.exists(f"/proc/{child.pid}") or sys.platform != "linux"  # still a zombie
    child.wait()


def test_stop_pool_ends_running_workers_now():
    pool = ProcessPoolExecutor(max_workers=2, mp_context=mp.get_context("spawn"))
    futs = [pool.submit(time.sleep, 60) for _ in range(4)]
    while not any(f.running() for f in futs):
        time.sleep(0.01)
    procs = list(pool._processes.values())
    t0 = time.monotonic()
    stop_pool(pool, grace_s=5.0)
    assert time.monotonic() - t0 < 10
    # (by pid, not Process.is_alive(): the pool's manager thread may have reaped a worker,
    # and is_alive() of a process another thread reaped says True)
    assert procs and not any(pid_alive(p.pid) for p in procs)
    assert all(f.cancelled() for f in futs if not f.running() and not f.done())


def test_stop_pool_signals_no_pid_that_no_longer_runs():
    # a worker the pool's manager thread reaped: is_alive() still True, its pid gone (and
    # free for the system to reuse); stop_pool must not kill that pid
    done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    gone = int(done.stdout)

    class Reaped:
        pid = gone
        killed = False

        def terminate(self):
            pass

        def join(self, timeout=None):
            pass

        def is_alive(self):
            return True

        def kill(self):
            Reaped.killed = True

    class Pool:
        _processes = {gone: Reaped()}

        def shutdown(self, wait=True, cancel_futures=False):
            pass

    assert not pid_alive(gone)
    stop_pool(Pool(), grace_s=0.1)
    assert not Reaped.killed
