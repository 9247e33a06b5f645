"""A Dask client for the ``scheduler`` parameter of the runners that can use a user's cluster
(calibration sweeps, SUMO validation, hub siting): one way to connect and one error message."""

from __future__ import annotations

import contextlib
from typing import Any, Iterator

from .errors import InputError

__all__ = ["connect", "client_for"]


def connect(scheduler: Any) -> tuple[Any, bool]:
    """A ``distributed.Client`` for ``scheduler`` and whether it is ours to close.

    Parameters
    ----------
    scheduler
        A Dask scheduler address (``tcp://host:port``) or a ``distributed.Client`` (used as
        it is, and left open).

    Raises
    ------
    InputError
        Dask is not installed (the ``dask`` extra), or the scheduler cannot be reached
        within 30 s; ``parameter="scheduler"``.
    """
    try:
        from distributed import Client
    except ImportError as err:
        raise InputError("scheduler: needs Dask: pip install 'bimodal[dask]'", parameter="scheduler") from err
    if isinstance(scheduler, Client):
        return scheduler, False
    try:
        return Client(scheduler, timeout="30s"), True
    except (OSError, TimeoutError, ValueError) as err:
        raise InputError(f"scheduler: cannot connect to Dask at {scheduler!r} ({err})",
                         parameter="scheduler", value=str(scheduler)) from err


@contextlib.contextmanager
def client_for(scheduler: Any) -> Iterator[Any]:
    """:func:`connect` for one block: the client is closed after it if it is ours."""
    client, own = connect(scheduler)
    try:
        yield client
    finally:
        if own:
            client.close()
