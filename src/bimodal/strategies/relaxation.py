"""The path form P_K through its link relaxation, kept with a certificate of optimality.

P_K's feasible flows are a subset of the link form's (over the destinations P_K reaches),
so the link optimum is a lower bound; if its decomposition uses only paths of at most K
edges (it never passes a zone and starts at the hub), those paths are in P_K and carry a
path-form solution with the same objective: it is the path-form optimum (and, at
gamma = 0, the link form's least parcel latency over a face that contains the path form's
is also the path form's). Otherwise the hop-layered QP of P_K (the same optimum as its
path variables, :mod:`bimodal.layouts.hops`) is built and solved.
"""

from __future__ import annotations

import dataclasses
from ..formulation import AllPaths, PathWriting
from ..problem import DeliveryProblem, build_problem
from ..solution import verified_flows
from .base import Inner, SolveContext, Solved

__all__ = ["LinkRelaxation"]


class LinkRelaxation:
    """A problem that is the link relaxation of P_K: solve it, certify, else go hop-layered."""

    name = "link-relaxation"

    def applies(self, problem: DeliveryProblem, ctx: SolveContext) -> bool:
        return problem.is_relaxation and isinstance(problem.form, AllPaths)

    def solve(self, problem: DeliveryProblem, ctx: SolveContext, inner: Inner) -> Solved:
        form = problem.form
        assert isinstance(form, AllPaths)
        lp = inner(problem, ctx.cold())
        flows = verified_flows(lp.problem, lp.z, what=ctx.describe(problem), solver=ctx.solver)
        if flows.path_flows.paths.lengths().max(initial=0) <= form.max_edges:
            return dataclasses.replace(lp, strategy=f"{self.name} (certified) > {lp.strategy}",
                                       flows=flows)
        hop = build_problem(problem.scenario, problem.latency_model, gamma=problem.gamma, drones=problem.drones,
                            formulation=dataclasses.replace(form, writing=PathWriting.HOP_LAYERED))
        out = inner(hop, ctx.cold())
        return dataclasses.replace(out, strategy=f"{self.name} (not certified) > hop-layered > {out.strategy}",
                                   seconds=out.seconds + lp.seconds, extra_build_seconds=hop.build_seconds)
