"""Ways of solving a :class:`~bimodal.problem.DeliveryProblem`, and the one dispatcher.

:data:`STRATEGIES` lists them in the order they are tried; the first that applies and does
not decline solves the problem. A strategy may hand a problem on to the strategies after
it (``inner``), e.g. the link relaxation solves its link QP that way.

=====================  ========================================================  ==================
strategy               applies to                                                module
=====================  ========================================================  ==================
fit-domain             a problem with the fit domain's truck bounds              :mod:`.fit_domain`
link-relaxation        the link relaxation of P_K (the default path form)        :mod:`.relaxation`
exact-societal         gamma = 0 in a link layout, with the tie-break            :mod:`.exact_societal`
network                ``solver="network"`` (or "auto", large): link, gamma > 0  :mod:`.network`
edge-subset            link layout, gamma > 0, drones, an edge hint (sweeps)     :mod:`.edge_subset`
workspace              a sweep that reuses one backend set-up                    :mod:`.workspace`
direct                 everything: one backend solve                             :mod:`.direct`
=====================  ========================================================  ==================

At gamma = 0 a strategy's optimum that is not yet tie-broken gets the constrained
tie-break of SPEC section 5 (:mod:`.tie_break`).

To add a strategy: a module in this package with a class that has ``name``,
``applies(problem, ctx)`` and ``solve(problem, ctx, inner)`` (see :mod:`.base`), and its
instance in :data:`STRATEGIES` at the place it should be tried.
"""

from __future__ import annotations

import dataclasses
import time

from ..problem import DeliveryProblem
from .base import SolveContext, Solved, Strategy, WarmStart
from .direct import Direct
from .edge_subset import CERTIFICATE_RTOL, EdgeSubset
from .exact_societal import ExactSocietalOptimum, SocietalOptimum, least_societal_latency
from .fit_domain import StayInFitDomain
from .network import NetworkSolver
from .relaxation import LinkRelaxation
from .tie_break import TIE_BREAK_RTOL, constrained_tie_break
from .workspace import InWorkspace

__all__ = [
    "STRATEGIES",
    "solve",
    "strategy_names",
    "SolveContext",
    "Solved",
    "Strategy",
    "WarmStart",
    "least_societal_latency",
    "SocietalOptimum",
    "TIE_BREAK_RTOL",
    "CERTIFICATE_RTOL",
]

#: Every strategy, in the order tried. The one place to add one.
STRATEGIES: tuple[Strategy, ...] = (StayInFitDomain(), LinkRelaxation(), ExactSocietalOptimum(), NetworkSolver(),
                                    EdgeSubset(), InWorkspace(), Direct())


def strategy_names() -> list[str]:
    return [s.name for s in STRATEGIES]


def solve(problem: DeliveryProblem, ctx: SolveContext, *, start: int = 0) -> Solved:
    """Solve ``problem`` with the first of ``STRATEGIES[start:]`` that applies and does not decline."""
    for i in range(start, len(STRATEGIES)):
        s = STRATEGIES[i]
        if not s.applies(problem, ctx):
            continue

        def inner(p: DeliveryProblem, c: SolveContext, _after: int = i + 1) -> Solved:
            return solve(p, c, start=_after)

        out = s.solve(problem, ctx, inner)
        if out is None:
            continue
        if ctx.tie_break and out.problem.gamma == 0.0 and not out.tie_broken:
            t0 = time.perf_counter()
            z, tb = constrained_tie_break(out.problem, out.z, ctx)
            out = dataclasses.replace(out, z=z, runs=out.runs + ((tb,) if tb is not None else ()),
                                      tie_broken=True, flows=None if tb is not None else out.flows,
                                      strategy=out.strategy + (" + constrained tie-break" if tb is not None else ""),
                                      seconds=out.seconds + time.perf_counter() - t0)
        return out
    raise AssertionError("the direct strategy applies to every problem")  # pragma: no cover
