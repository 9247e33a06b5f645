"""What every solve strategy sees and returns.

A strategy is a named way of solving a :class:`~bimodal.problem.DeliveryProblem`: it says
when it applies (:meth:`Strategy.applies`) and how it solves (:meth:`Strategy.solve`), which
may decline by returning None so that the next strategy in
:data:`bimodal.strategies.STRATEGIES` is tried.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Protocol

import numpy as np

from ..errors import InfeasibleError, SolverError
from ..problem import DeliveryProblem
from ..solution import VerifiedFlows
from ..solvers import QPSolution, QPWorkspace, network_flow_settings

__all__ = ["SolveContext", "WarmStart", "Solved", "Strategy", "Inner", "checked"]


@dataclass
class WarmStart:
    """What a run of neighbouring problems (a sweep over gamma) carries from one to the next.

    Attributes
    ----------
    edge_hint
        Link form: the edge flows of a neighbouring solution (veh/h), or a boolean mask
        of edges likely to carry trucks (see :mod:`.edge_subset`).
    workspace
        A backend set up on a problem with the same constraints (see :mod:`.workspace`).
    reuse_workspace
        Whether to set up a workspace on the first problem that needs a QP solve and keep
        it for the next ones.
    unbounded_edge_hint
        The edge flows of the previous problem's optimum without the fit domain's truck
        bounds (:mod:`.fit_domain`, which solves that first): the hint for the next one's,
        where ``edge_hint`` holds the bounded plan's.
    """

    edge_hint: np.ndarray | None = None
    workspace: QPWorkspace | None = None
    reuse_workspace: bool = False
    unbounded_edge_hint: np.ndarray | None = None


@dataclass(frozen=True)
class SolveContext:
    """The caller's choices for one solve: backend, its settings, the gamma = 0 tie-break."""

    solver: str = "clarabel"
    settings: Mapping[str, Any] | None = None
    tie_break: bool = True
    warm: WarmStart | None = None

    def settings_for(self, problem: DeliveryProblem) -> dict[str, Any]:
        """Backend settings: the backend's network-flow defaults for link layouts, the caller's on top."""
        if problem.formulation == "link":
            return network_flow_settings(self.solver, self.settings)
        return dict(self.settings or {})

    def cold(self) -> "SolveContext":
        """The same choices without warm-start state."""
        return dataclasses.replace(self, warm=None)

    def describe(self, problem: DeliveryProblem) -> str:
        """How errors name the run."""
        form = "path" if problem.is_relaxation else problem.formulation
        return f"gamma={problem.gamma:g}, drones={'on' if problem.drones else 'off'}, {form} form"


@dataclass(frozen=True, eq=False)
class Solved:
    """A solution z of ``problem.qp``, and how it was found.

    Attributes
    ----------
    problem
        The problem z solves (for the link relaxation of a path form: that relaxation, or
        the hop-layered problem it fell back to).
    runs
        The backend solutions, in order (two at gamma = 0: the optimum and the tie-break).
    strategy
        Names of the strategies that produced z, outermost first, joined by " > ".
    tie_broken
        Whether the gamma = 0 tie-break has been applied (or is not needed).
    flows
        The verified flows and truck paths of z, if a strategy already derived them.
    extra_build_seconds
        Problem building done while solving (the hop-layered fallback).
    """

    problem: DeliveryProblem
    z: np.ndarray
    runs: tuple[QPSolution, ...]
    strategy: str
    seconds: float
    tie_broken: bool = False
    flows: VerifiedFlows | None = None
    extra_build_seconds: float = 0.0


#: Runs the strategies after the current one: ``inner(problem, context)``.
Inner = Callable[[DeliveryProblem, SolveContext], Solved]


class Strategy(Protocol):
    """A way of solving: when it applies and how it solves (None: let the next one try)."""

    name: str

    def applies(self, problem: DeliveryProblem, ctx: SolveContext) -> bool: ...

    def solve(self, problem: DeliveryProblem, ctx: SolveContext, inner: Inner) -> Solved | None: ...


def checked(sol: QPSolution, solver: str, what: str) -> QPSolution:
    """``sol`` if the backend found a solution, else the matching error."""
    if sol.status == "infeasible":
        raise InfeasibleError(f"{what}: the solver {solver} reports the problem infeasible", solver=solver)
    if not sol.found:
        raise SolverError(f"{what}: solver {solver} ended with status {sol.status!r} (iterations {sol.iterations})",
                          solver=solver, status=sol.status)
    return sol
