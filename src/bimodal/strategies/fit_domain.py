"""Plans inside the latency fit's domain: solve without the truck bounds first.

A problem with :class:`~bimodal.problem.TruckBounds` is solved as the same problem without
them (``TruckBounds.unbounded``, by the strategies after this one, warm starts and the
network solver included). Where its optimum keeps every bound, it is the bounded problem's
optimum too (a relaxation's optimum that is feasible is optimal); the bounded problem is
solved only where a bound binds, without the sweep's workspace and edge hints (they belong
to the unbounded problems) but, in the link form, with an edge hint: a sweep's
previous plan (bounded where its bounds bound: on Chicago regional the network solver's
polish from its face is certified in one step) or else the unbounded optimum, the bounds it
breaks saturated (:func:`~.network.solve_network`; from there the polish usually gives up at
once and the interior point runs). Where no plan keeps the bounds (the network has too little room for
the trucks within the domain), ``auto`` keeps the unbounded plan and says so in the
strategy; ``stay`` raises :class:`~bimodal.errors.InfeasibleError` naming ``fit_domain``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import InfeasibleError
from ..latency import FitDomainUse
from ..layouts import LinkLayout
from ..problem import DeliveryProblem
from .base import Inner, SolveContext, Solved, WarmStart

__all__ = ["StayInFitDomain"]


class StayInFitDomain:
    """The bounded problem through its unbounded relaxation; the bounds where they bind."""

    name = "fit-domain"

    def applies(self, problem: DeliveryProblem, ctx: SolveContext) -> bool:
        return problem.truck_bounds is not None

    def solve(self, problem: DeliveryProblem, ctx: SolveContext, inner: Inner) -> Solved:
        tb = problem.truck_bounds
        assert tb is not None
        warm = ctx.warm
        free_ctx = ctx
        if warm is not None and warm.edge_hint is not None and warm.unbounded_edge_hint is not None:
            # (a sweep: the previous unbounded optimum, not the bounded plan, for the unbounded problem)
            free_ctx = dataclasses.replace(ctx, warm=dataclasses.replace(warm, edge_hint=warm.unbounded_edge_hint))
        free = inner(tb.unbounded, free_ctx)
        x = free.flows.x_veh_h if free.flows is not None else free.problem.split(free.z)[0]
        if warm is not None:
            warm.unbounded_edge_hint = x if problem.gamma > 0.0 else None
        over = tb.violated(x)
        if over.size == 0:
            return dataclasses.replace(free, strategy=f"{self.name} (no bound binds) > {free.strategy}")
        hint = None
        if isinstance(problem.layout, LinkLayout) and tb.n_rows == 0 and problem.gamma > 0.0:
            prev = ctx.warm.edge_hint if ctx.warm is not None else None
            hint = WarmStart(edge_hint=prev if (prev is not None and np.asarray(prev).dtype != bool) else x)
        try:
            bounded = inner(problem, dataclasses.replace(ctx, warm=hint))
        except InfeasibleError as err:
            if tb.use is FitDomainUse.AUTO:
                return dataclasses.replace(
                    free, strategy=f"{self.name} (no plan within the domain: extrapolated on {over.size} edges) "
                                   f"> {free.strategy}")
            raise InfeasibleError(_no_room(problem, over, ctx.describe(problem)), parameter="fit_domain",
                                  value=FitDomainUse.STAY.value) from err
        return dataclasses.replace(
            bounded, strategy=f"{self.name} (bounded: {over.size} edge(s) over it unbounded) > {bounded.strategy}",
            seconds=free.seconds + bounded.seconds,
            extra_build_seconds=free.extra_build_seconds + bounded.extra_build_seconds)


def _no_room(problem: DeliveryProblem, over: np.ndarray, what: str) -> str:
    """The one line of a problem no plan solves within the fit domain: what the hubs' edges take."""
    sc = problem.scenario
    net = sc.network
    out = np.isin(net.tail, sc.ops.hubs.node)
    room = float(problem.truck_bounds.bound_veh_h[out].sum())
    return (f"fit_domain: no plan keeps every edge's truck flow within the latency fit's domain ({what}): the hubs' "
            f"{int(out.sum())} road edges take at most {room:.1f} trucks/h within it, and the unbounded plan puts "
            f"more trucks than the domain allows on {over.size} edge(s); plan with fit_domain 'auto' or "
            f"'extrapolate' (the edges outside are then flagged){'' if problem.drones else ', with drones'} "
            "or with more hubs")
