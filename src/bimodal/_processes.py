"""Worker processes of the local pools (calibration sweeps, SUMO validation, hub siting):
whether a process runs, workers that end with their parent, and a pool stopped at once.

A killed or interrupted run must leave no process of its own behind: each pool's
initializer is :func:`die_with_parent`, and an interrupted run calls :func:`stop_pool`.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

__all__ = ["pid_alive", "die_with_parent", "set_parent_death_signal", "start_parent_watchdog", "stop_pool"]

_PR_SET_PDEATHSIG = 1


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` runs on this machine (True when that cannot be told).

    A zombie (ended, not yet reaped by its parent) does not run.
    """
    if pid <= 0 or sys.platform == "win32":  # os.kill(pid, 0) is no probe on Windows
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # PermissionError: it runs, as another user
        return True
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:  # no /proc (macOS), or it has just ended
        return True
    return stat[stat.rindex(")") + 2:][:1] not in ("Z", "X")


def die_with_parent(parent_pid: int, poll_s: float = 1.0) -> None:
    """Pool initializer: end this worker process when ``parent_pid`` (its parent) ends.

    Linux sends the worker SIGKILL when its parent dies (``prctl(PR_SET_PDEATHSIG)``);
    everywhere, a daemon thread polls the parent process id and exits the worker once it
    has changed (the worker was reparented), the fallback where prctl is missing. Ctrl-C
    is ignored here: the parent handles it and terminates its workers.
    """
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except (ValueError, OSError):  # not the main thread: leave it
        pass
    set_parent_death_signal()
    if os.getppid() != parent_pid:  # the parent died before the death signal was set
        os._exit(1)
    start_parent_watchdog(parent_pid, poll_s)


def set_parent_death_signal() -> bool:
    """``prctl(PR_SET_PDEATHSIG, SIGKILL)`` on Linux; False where it is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def start_parent_watchdog(parent_pid: int, poll_s: float) -> threading.Thread:
    """A daemon thread that exits this process (``os._exit``) once its parent is not ``parent_pid``."""
    def watch() -> None:
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent_pid or not pid_alive(parent_pid):
                os._exit(1)

    t = threading.Thread(target=watch, name="bimodal-parent-watchdog", daemon=True)
    t.start()
    return t


def stop_pool(pool: ProcessPoolExecutor, grace_s: float = 5.0) -> None:
    """Shut ``pool`` down now: cancel what is queued and terminate the running workers.

    ``shutdown(wait=False)`` alone leaves the workers to finish their tasks, and the
    interpreter waits for them at exit; an interrupted run stops at once instead (the
    tasks they were running are not cached and run again on resume).
    """
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        try:
            proc.terminate()
        except (OSError, ValueError, AttributeError):
            pass
    deadline = time.monotonic() + grace_s
    for proc in procs:
        try:
            proc.join(max(0.0, deadline - time.monotonic()))
            # (is_alive() stays True for a worker the pool's manager thread reaped: by pid,
            # so that no signal goes to a pid the system may have given to another process)
            if proc.is_alive() and pid_alive(proc.pid):
                proc.kill()
                proc.join(1.0)
        except (OSError, ValueError, AssertionError, AttributeError):
            pass
