"""A solver process for one explorer session: solves run outside the server, and a solve that a
newer change makes stale is stopped by ending its process.

A thread cannot be stopped in the middle of a Clarabel solve; a process can. A
:class:`SolverProcess` keeps one child process (started from a fork server that has already
imported the planner, so a fresh child costs a fork and the scenario's unpickling, not an
import) that runs one job at a time: a picklable function and its arguments, the session's
scenario and model sent once when the child starts. :meth:`SolverProcess.cancel` kills the
child while it works; the next job starts a new one. A job that runs longer than its
``timeout_s`` is killed the same way and reported as :class:`SolveTimeout`.

No import of the session module: the functions come in as arguments (pickled by name).
"""

from __future__ import annotations

import multiprocessing
import threading
import traceback
from typing import Any, Callable

from ..errors import BimodalError

__all__ = ["SolverProcess", "SolveCancelled", "SolveTimeout", "CONTEXT", "start_fork_server"]

#: The fork server imports these once; every child is forked from it with them loaded.
_PRELOAD = ["bimodal.planner", "bimodal.explorer.session"]
_context = None
_context_lock = threading.Lock()


def CONTEXT():
    """The multiprocessing context: ``forkserver`` (forking the threaded server itself is
    unsafe), preloaded with the planner."""
    global _context
    with _context_lock:
        if _context is None:
            ctx = multiprocessing.get_context("forkserver")
            ctx.set_forkserver_preload(_PRELOAD)
            _context = ctx
        return _context


def start_fork_server() -> None:
    """Start the fork server now (it imports the planner once, about a second), so that the
    first page's first solve does not wait for it."""
    CONTEXT()
    from multiprocessing import forkserver

    forkserver.ensure_running()


class SolveCancelled(Exception):
    """The job was stopped by :meth:`SolverProcess.cancel` (a newer request exists)."""


class SolveTimeout(BimodalError):
    """The job ran past its time limit and its process was stopped."""


def _child(conn, fixed: tuple) -> None:
    """The child's loop: ``(fn, args)`` in, ``("ok", value)`` / ``("error", BimodalError)`` /
    ``("crash", traceback text)`` out; ``None`` ends it."""
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        fn, args = job
        try:
            reply = ("ok", fn(*fixed, *args))
        except BimodalError as err:
            reply = ("error", err)
        except Exception:  # noqa: BLE001 - a bug: its traceback goes to the parent
            reply = ("crash", traceback.format_exc())
        conn.send(reply)


class SolverProcess:
    """One child process that runs ``fn(*fixed, *args)`` jobs (see the module docstring).

    Parameters
    ----------
    fixed
        The arguments every job starts with (the session's scenario and model), pickled once
        per child.
    """

    def __init__(self, fixed: tuple) -> None:
        self.fixed = fixed
        self._lock = threading.Lock()
        self._proc = None
        self._conn = None
        self._busy = False
        self._cancelled = False
        self._closed = False
        self.started = 0        # children started
        self.killed = 0         # children ended by cancel or timeout
        self.killed_pids: list[int] = []

    @property
    def pid(self) -> int | None:
        """The current child's process id (None before the first job or after a kill)."""
        p = self._proc
        return None if p is None else p.pid

    @property
    def busy(self) -> bool:
        return self._busy

    def _ensure(self) -> None:
        if self._closed:
            raise SolveCancelled
        if self._proc is not None and self._proc.is_alive():
            return
        ctx = CONTEXT()
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_child, args=(child, self.fixed), name="bimodal-explorer-solve", daemon=True)
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent
        self.started += 1

    def warm(self) -> None:
        """Start the child now (before the first job needs it)."""
        with self._lock:
            if not self._closed:
                self._ensure()

    def run(self, fn: Callable[..., Any], *args: Any, timeout_s: float | None = None,
            stale: Callable[[], bool] | None = None) -> Any:
        """Run ``fn(*fixed, *args)`` in the child and return its value (called from one thread
        at a time). ``stale`` is asked once the job counts as in flight (from then on
        :meth:`cancel` stops it): true, and the job is not sent (a cancel that came while the
        child was starting).

        Raises
        ------
        SolveCancelled
            :meth:`cancel` stopped it.
        SolveTimeout
            It ran longer than ``timeout_s``; the child was stopped.
        BimodalError
            The one ``fn`` raised (re-raised here).
        """
        with self._lock:
            self._ensure()
            self._busy, self._cancelled = True, False
            conn, proc = self._conn, self._proc
        try:
            try:
                if stale is not None and stale():
                    raise SolveCancelled
                conn.send((fn, args))
                ready = conn.poll(timeout_s)
                if self._cancelled:
                    raise SolveCancelled
                if not ready:
                    self._kill(proc)
                    raise SolveTimeout(f"the solve took longer than {timeout_s:g} s and was stopped",
                                       parameter="time_limit_s", time_limit_s=timeout_s)
                kind, value = conn.recv()
            except (EOFError, OSError, BrokenPipeError):
                if self._cancelled:
                    raise SolveCancelled from None
                raise RuntimeError(f"the explorer's solver process ended (exit code {proc.exitcode})") from None
        finally:
            self._busy = False
            if self._proc is not proc:  # killed: its pipe goes with it
                conn.close()
        if kind == "ok":
            return value
        if kind == "error":
            raise value
        raise RuntimeError(f"the explorer's solver process failed:\n{value}")

    def _kill(self, proc) -> None:
        """End ``proc`` if it is still the current child (its pipe is closed by :meth:`run`)."""
        with self._lock:
            if proc is None or self._proc is not proc:
                return
            self._proc = None
            self.killed += 1
            self.killed_pids.append(proc.pid)
        proc.kill()
        proc.join(5)

    def cancel(self) -> bool:
        """Stop the job in flight by ending the child; returns whether one was stopped."""
        if not self._busy:
            return False
        self._cancelled = True
        self._kill(self._proc)
        return True

    def close(self) -> None:
        """End the child: at once if it is busy (its job is cancelled), else after telling it to
        stop; no child is started after this."""
        with self._lock:
            self._closed = True
        if self._busy:
            self.cancel()
            return
        with self._lock:
            proc, conn = self._proc, self._conn
            self._proc = None
        if proc is None:
            return
        try:
            conn.send(None)
        except (OSError, BrokenPipeError):
            pass
        proc.join(5)
        if proc.is_alive():
            proc.kill()
            proc.join(5)
        conn.close()
