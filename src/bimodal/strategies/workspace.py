"""Sweeps: one backend set-up for a run of problems that differ only in P and q."""

from __future__ import annotations

import dataclasses
import time

from ..problem import DeliveryProblem
from ..solvers import QPWorkspace
from .base import Inner, SolveContext, Solved, checked

__all__ = ["InWorkspace"]


class InWorkspace:
    """Solve in the sweep's :class:`~bimodal.solvers.QPWorkspace`, set up on first use.

    Applies within a sweep that reuses its workspace (or was handed one) and has no edge
    hint for this problem. The problems of one sweep come from
    :meth:`~bimodal.problem.DeliveryProblem.with_gamma` of one another (same constraints):
    only P and q are updated, and backends that can (OSQP) start from the last solution.
    """

    name = "workspace"

    def applies(self, problem: DeliveryProblem, ctx: SolveContext) -> bool:
        w = ctx.warm
        return w is not None and w.edge_hint is None and (w.workspace is not None or w.reuse_workspace)

    def solve(self, problem: DeliveryProblem, ctx: SolveContext, inner: Inner) -> Solved:
        t0 = time.perf_counter()
        w = ctx.warm
        assert w is not None
        if w.workspace is None:
            w.workspace = QPWorkspace(problem.qp, ctx.solver, settings=ctx.settings_for(problem))
        qp = problem.qp
        sol = checked(w.workspace.solve(P=qp.P, q=qp.q, warm_start=True), w.workspace.solver, ctx.describe(problem))
        # the workspace keeps the first problem's constant: report this problem's objective
        sol = dataclasses.replace(sol, objective=qp.objective(sol.z))
        return Solved(problem=problem, z=sol.z, runs=(sol,), strategy=self.name, seconds=time.perf_counter() - t0)
