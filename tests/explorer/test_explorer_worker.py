"""The explorer's solver process: jobs run in a child; cancel and the wall limit end it."""

from __future__ import annotations

import operator
import threading
import time

import pytest

from bimodal.errors import InputError
from bimodal.explorer.worker import SolveCancelled, SolverProcess, SolveTimeout


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _gone(pid: int, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if not _alive(pid):
            return True
        time.sleep(0.02)
    return False


def test_jobs_run_in_one_child_with_the_fixed_arguments_first():
    w = SolverProcess((7,))
    try:
        assert w.run(operator.sub, 2) == 5 and w.run(operator.mul, 3) == 21
        assert w.started == 1 and w.pid is not None and _alive(w.pid)
        with pytest.raises(TypeError):        # not a package error: the child's traceback, as a crash
            try:
                w.run(operator.add, "x")
            except RuntimeError as err:
                assert "TypeError" in str(err)
                raise TypeError from err
        w2 = SolverProcess(())
        with pytest.raises(InputError, match="bad gamma"):  # a package error comes back as itself
            w2.run(_raise_input_error)
        w2.close()
    finally:
        w.close()


def _raise_input_error():
    raise InputError("bad gamma", parameter="gamma", value=2.0)


def test_cancel_ends_the_child_in_flight_and_the_next_job_gets_a_new_one():
    w = SolverProcess(())
    try:
        w.run(abs, -1)                       # the child exists
        pid = w.pid
        threading.Timer(0.5, w.cancel).start()
        with pytest.raises(SolveCancelled):
            w.run(time.sleep, 120)
        assert w.killed_pids == [pid] and _gone(pid)
        assert w.run(abs, -3) == 3 and w.pid != pid and w.started == 2
        assert w.cancel() is False           # nothing in flight: nothing to stop
    finally:
        w.close()


def test_a_job_past_its_time_limit_is_stopped():
    w = SolverProcess(())
    try:
        with pytest.raises(SolveTimeout, match="longer than 0.5 s") as err:
            w.run(time.sleep, 120, timeout_s=0.5)
        assert err.value.parameter == "time_limit_s"
        assert len(w.killed_pids) == 1 and _gone(w.killed_pids[0])
    finally:
        w.close()


def test_close_ends_the_child():
    w = SolverProcess(())
    w.run(abs, 1)
    pid = w.pid
    w.close()
    assert _gone(pid) and w.pid is None
