"""When a plan's truck paths are decomposed: now, on first use, or never (:class:`Decompose`),
and what stands for paths not decomposed yet (:class:`DeferredPathFlows`).

Decomposing a link form's flows into paths (:mod:`bimodal.decomposition`) is the longest
step after the solve on a large network and its output can be huge (a 1M-link grid: a
quarter of a million paths). ``plan(..., decompose="lazy")`` defers it to the first use
of the paths, ``"none"`` skips it (the tables that need paths then refuse, naming the
parameter). This module imports no solver, so that reading a plan back stays light.
"""

from __future__ import annotations

import threading
from enum import Enum
from typing import Callable

from .decomposition import PathFlows
from .errors import InputError

__all__ = ["Decompose", "DeferredPathFlows"]


class Decompose(str, Enum):
    """When a link form's flows are decomposed into truck paths (``plan(..., decompose=)``).

    ``ALL`` when solved (x and y then re-derived from the paths, exact); ``LAZY`` on first
    use of the plan's paths (x and y are the verified solver flows); ``NONE`` never: what
    needs paths refuses. Other layouts' paths are their variables and always there.
    """

    ALL = "all"
    LAZY = "lazy"
    NONE = "none"


class DeferredPathFlows:
    """A plan's truck paths not decomposed when it was solved (:class:`Decompose` LAZY or
    NONE): stands for the :class:`~bimodal.decomposition.PathFlows`, whose attributes it
    hands on, decomposing on first use (LAZY; once, thread-safe) or refusing (NONE).
    """

    def __init__(self, mode: Decompose, compute: Callable[[], PathFlows] | None = None) -> None:
        self.mode = Decompose(mode)
        self._compute = compute if self.mode is Decompose.LAZY else None
        self._value: PathFlows | None = None
        self._lock = threading.Lock()

    @property
    def decomposed(self) -> bool:
        """Whether the paths have been decomposed (LAZY, on a first use)."""
        return self._value is not None

    @property
    def available(self) -> bool:
        """Whether the paths are (or can be) had: decomposed already, or LAZY."""
        return self._value is not None or self._compute is not None

    def get(self) -> PathFlows:
        """The paths, decomposed now if not yet.

        Raises
        ------
        InputError
            NONE: the paths were not decomposed (parameter ``decompose``).
        """
        with self._lock:
            if self._value is None:
                if self._compute is None:
                    raise InputError("the plan's truck paths were not decomposed (decompose is 'none'); solve with "
                                     "decompose 'lazy' or 'all' for what needs them (path table, served-by lists)",
                                     parameter="decompose", value=self.mode.value)
                self._value = self._compute()
                self._compute = None
            return self._value

    def __getattr__(self, name: str):
        if name.startswith("_"):  # not a PathFlows attribute (copy, pickle and the slots above)
            raise AttributeError(name)
        return getattr(self.get(), name)
