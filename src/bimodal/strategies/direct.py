"""The fallback: hand the QP to the backend as it is."""

from __future__ import annotations

import time

from ..problem import DeliveryProblem
from ..solvers import solve_qp
from .base import Inner, SolveContext, Solved, checked

__all__ = ["Direct"]


class Direct:
    """One backend solve of ``problem.qp``. Applies always."""

    name = "direct"

    def applies(self, problem: DeliveryProblem, ctx: SolveContext) -> bool:
        return True

    def solve(self, problem: DeliveryProblem, ctx: SolveContext, inner: Inner) -> Solved:
        t0 = time.perf_counter()
        sol = checked(solve_qp(problem.qp, solver=ctx.solver, settings=ctx.settings_for(problem)), ctx.solver,
                      ctx.describe(problem))
        return Solved(problem=problem, z=sol.z, runs=(sol,), strategy=self.name, seconds=time.perf_counter() - t0)
