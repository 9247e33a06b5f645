"""Problem -> plan: the one entry point over the solve strategies, for one run or a sweep.

:func:`plan` builds and solves one instance; :func:`solve_problem` solves an assembled
:class:`~bimodal.problem.DeliveryProblem`; :func:`run_grid` solves every (drones, gamma)
combination, reusing constraints and warm starts. All three go through
:func:`bimodal.strategies.solve` and turn its solution into a :class:`~bimodal.results.Plan`
with :func:`plan_of`. None of them modifies its inputs.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor, as_completed
from typing import Any, Callable, Mapping

import numpy as np

from .formulation import Formulation
from .latency import LatencyModel
from .limits import limit_values
from .layouts import LinkLayout, PathLayout
from .layouts.hubs import HubLinkLayout
from .metrics import compute_metrics
from .paths import PathSet
from .problem import DeliveryProblem, build_problem
from .reach import truck_capacity_trucks_h
from .results import Plan, SolverRun
from .scenario import Scenario
from .solution import Decompose, verified_flows
from .solvers import QPWorkspace, flow_unit_veh_h
from .strategies import TIE_BREAK_RTOL, SolveContext, Solved, WarmStart, solve
from .strategies.network import NetworkSolver
from .verification import Verification, verify

__all__ = ["plan", "solve_problem", "run_grid", "run_budgets", "plan_of", "verify", "Verification", "TIE_BREAK_RTOL"]


def _x_unit(scenario: Scenario, solver: str) -> float:
    """The link layout's flow unit for ``solver`` (the solvers say which)."""
    return flow_unit_veh_h(solver, float(truck_capacity_trucks_h(scenario).sum()))


def plan(
    scenario: Scenario,
    latency_model: LatencyModel,
    *,
    gamma: float,
    drones: bool = True,
    formulation: str | Formulation | None = None,
    max_path_edges: int | None = None,
    k_shortest: int | None = None,
    budget_usd_h: float | None = None,
    solver: str = "auto",
    settings: Mapping[str, Any] | None = None,
    paths: PathSet | None = None,
    decompose: Decompose | str = Decompose.ALL,
) -> Plan:
    """Build and solve one instance; see :func:`~bimodal.problem.build_problem` for the arguments.

    ``solver`` is a backend name (:func:`~bimodal.solvers.available_solvers`), ``"network"``
    or ``"auto"`` (the default: the network solver where it was measured faster, link layouts
    at gamma > 0 with at least 5,000 edge variables, Clarabel elsewhere; same optimum, see
    docs/network_solver.md); ``settings`` override its options. ``decompose`` (:class:`~bimodal.solution.Decompose`): the link
    form's truck paths now (``"all"``), on first use (``"lazy"``) or never (``"none"``).
    """
    problem = build_problem(
        scenario, latency_model, gamma=gamma, drones=drones, formulation=formulation,
        max_path_edges=max_path_edges, k_shortest=k_shortest, budget_usd_h=budget_usd_h, paths=paths,
        x_unit_veh_h=_x_unit(scenario, solver),
    )
    return solve_problem(problem, solver=solver, settings=settings, decompose=decompose)


def solve_problem(
    problem: DeliveryProblem,
    *,
    solver: str = "auto",
    settings: Mapping[str, Any] | None = None,
    tie_break: bool = True,
    workspace: QPWorkspace | None = None,
    edge_hint: np.ndarray | None = None,
    decompose: Decompose | str = Decompose.ALL,
) -> Plan:
    """Solve an assembled problem with the strategies, verify the solution, return the Plan.

    Parameters
    ----------
    tie_break
        At gamma = 0, return the least parcel latency among the solutions whose societal
        latency is optimal to a relative :data:`TIE_BREAK_RTOL` (SPEC section 5).
    workspace
        A :class:`~bimodal.solvers.QPWorkspace` set up on a problem with the same
        constraints (``problem`` comes from :meth:`DeliveryProblem.with_gamma` of it).
    edge_hint
        Link form, gamma > 0, with drones: the edge flows of a neighbouring solution, or a
        boolean mask of edges likely to carry trucks (:mod:`bimodal.strategies.edge_subset`).
    decompose
        When the link form's truck paths are decomposed (see :func:`plan`).

    Raises
    ------
    InfeasibleError
        The solver proves infeasibility.
    SolverError
        The solver fails, or its solution fails verification.
    """
    warm = None
    if workspace is not None or edge_hint is not None:
        warm = WarmStart(edge_hint=edge_hint, workspace=workspace)
    ctx = SolveContext(solver=solver, settings=settings, tie_break=tie_break, warm=warm)
    return plan_of(problem, solve(problem, ctx), ctx, decompose=decompose)


def plan_of(problem: DeliveryProblem, solved: Solved, ctx: SolveContext, *,
            decompose: Decompose | str = Decompose.ALL) -> Plan:
    """The :class:`Plan` of a strategy's solution of ``problem`` (verified; metrics from x and y;
    truck paths as ``decompose`` says, where the strategy has not decomposed them)."""
    qp_problem = solved.problem
    flows = solved.flows or verified_flows(qp_problem, solved.z, what=ctx.describe(problem), solver=ctx.solver,
                                           decompose=decompose)
    sc = problem.scenario
    metrics = compute_metrics(sc, problem.latency, flows.x_veh_h, flows.y_trucks_h, gamma=problem.gamma,
                              drone_parcels_h=flows.drone_parcels_h)
    return Plan(
        scenario=sc,
        latency_model=problem.latency_model,
        gamma=problem.gamma,
        drones=problem.drones,
        formulation=problem.form.name,
        n_paths=problem.n_paths,
        strategy=solved.strategy,
        solver=ctx.solver,
        solver_runs=tuple(SolverRun.of(s) for s in solved.runs),
        x_veh_h=flows.x_veh_h,
        y_trucks_h=flows.y_trucks_h,
        metrics=metrics,
        drone_flow_parcels_h=flows.drone_parcels_h,
        limits=limit_values(qp_problem, solved.runs[0], metrics.operational_cost_usd_h) if solved.runs else (),
        path_flows=flows.path_flows,
        verification=flows.verification,
        qp_objective_h=qp_problem.qp.objective(solved.z) / qp_problem.objective_scale,
        n_variables=qp_problem.n_variables,
        build_seconds=problem.build_seconds + solved.extra_build_seconds,
        solve_seconds=solved.seconds,
    )


def run_grid(
    scenario: Scenario,
    latency_model: LatencyModel,
    *,
    gammas: tuple[float, ...] | None = None,
    drones: tuple[bool, ...] = (False, True),
    formulation: str | Formulation | None = None,
    max_path_edges: int | None = None,
    k_shortest: int | None = None,
    budget_usd_h: float | None = None,
    solver: str = "auto",
    settings: Mapping[str, Any] | None = None,
    progress: Callable[[Plan], None] | None = None,
    workers: int | None = None,
    reuse_workspace: bool = True,
    warm_start: bool = True,
    decompose: Decompose | str = Decompose.ALL,
) -> list[Plan]:
    """Solve every (drones, gamma) combination; the path set and constraints are built once
    per drone setting and reused across gammas.

    The gammas of one drone setting are split into ``workers`` runs of neighbouring values,
    solved in parallel threads if ``workers > 1`` (the backends release the GIL while they
    solve). Within a run, each gamma starts from the previous one's plan
    (:class:`~bimodal.strategies.WarmStart`):

    * link form with drones (``warm_start``): the previous edge flows are the edge hint of
      the edge-subset strategy, which solves over the edges they use (plus the cheapest
      routes at their marginal costs) and proves the result optimal for all edges by a
      shortest-path check, adding edges if needed.
    * otherwise (``reuse_workspace``): one :class:`~bimodal.solvers.QPWorkspace` per run,
      set up once, with only P and q updated from gamma to gamma; OSQP also starts from
      the previous solution.

    Parameters
    ----------
    gammas
        Default: the scenario's gammas.
    progress
        Optional callable ``progress(plan)``, called in the calling thread for every plan
        (with several workers, as each worker's run of gammas completes).
    workers
        Threads; default ``min(2, os.cpu_count())``, or 1 where the network solver solves
        one-hub problems (each gamma polishes from its neighbour's face, so a second run of
        gammas only adds a cold start; and it holds the GIL in CHOLMOD, so two threads do not
        overlap there). With several hubs its solves start cold anyway: 2 threads (QDLDL
        releases the GIL), the 11-gamma sweep of ``chicago-regional-hubs`` 2.86 s wall against
        4.41 s in one (drones, extrapolating; a scratch measurement, session 9). 1 solves in
        order, in this thread. Measured with
        Clarabel on the 2-core machine, 11 gammas on Chicago regional: 2.4 s with 2 threads,
        2.7 s with 1 when the machine is otherwise idle; when other processes compete for
        the cores, 2 threads lose (each solve slows down twice).
    reuse_workspace
        Set up the backend once per run of gammas (default) instead of once per solve.
    warm_start
        Link form with drones: solve each gamma over the previous gamma's edges first.
    decompose
        When the link form's truck paths are decomposed (see :func:`plan`).

    Returns
    -------
    list of Plan
        Ordered by drone setting, then by gamma as given.
    """
    gs = tuple(scenario.gammas if gammas is None else gammas)
    plans: list[Plan] = []
    paths = None
    for with_drones in drones:
        base = build_problem(
            scenario, latency_model, gamma=gs[0], drones=with_drones, formulation=formulation,
            max_path_edges=max_path_edges, k_shortest=k_shortest, budget_usd_h=budget_usd_h, paths=paths,
            x_unit_veh_h=_x_unit(scenario, solver),
        )
        # reuse a path set of explicit path variables for the next drone setting
        paths = base.layout.paths if isinstance(base.layout, PathLayout) else None
        problems = [base] + [base.with_gamma(g) for g in gs[1:]]
        if workers is None and NetworkSolver().applies(problems[-1], SolveContext(solver=solver)):
            # one chain (see ``workers``); with several hubs every gamma starts cold, so the
            # chain buys nothing and the gammas split across the threads
            cold = isinstance(problems[-1].layout, HubLinkLayout)
            n_workers = max(1, min(2, os.cpu_count() or 1, len(gs))) if cold else 1
        else:
            n_workers = max(1, min(workers or min(2, os.cpu_count() or 1), len(gs)))
        chunks = [c for c in np.array_split(np.arange(len(gs)), n_workers) if c.size]

        def run(chunk: np.ndarray) -> list[tuple[int, Plan]]:
            warm = WarmStart(reuse_workspace=reuse_workspace)
            out = []
            for i in chunk:
                prob = problems[int(i)]
                ctx = SolveContext(solver=solver, settings=settings, warm=warm)
                p = plan_of(prob, solve(prob, ctx), ctx, decompose=decompose)
                # a gamma = 0 plan is a poor start (the tie-break packs trucks on few routes)
                warm.edge_hint = p.x_veh_h if (warm_start and prob.gamma > 0 and _warm_startable(prob)) else None
                out.append((int(i), p))
            return out

        done: dict[int, Plan] = {}
        if n_workers == 1:
            for i, p in run(chunks[0]):
                done[i] = p
                if progress is not None:
                    progress(p)
        else:
            with ThreadPoolExecutor(n_workers) as pool:
                futures = [pool.submit(run, c) for c in chunks]
                for fut in as_completed(futures):
                    for i, p in fut.result():
                        done[i] = p
                        if progress is not None:
                            progress(p)
        plans.extend(done[i] for i in range(len(gs)))
    return plans


def _warm_startable(problem: DeliveryProblem) -> bool:
    """Whether the next problem of a sweep can start from this one's edge flows (link form, drones)."""
    return isinstance(problem.layout, LinkLayout) and not problem.is_relaxation and problem.drones


def run_budgets(
    scenario: Scenario,
    latency_model: LatencyModel,
    *,
    gamma: float,
    budgets_usd_h: tuple[float, ...],
    drones: bool = True,
    formulation: str | Formulation | None = None,
    max_path_edges: int | None = None,
    k_shortest: int | None = None,
    solver: str = "auto",
    settings: Mapping[str, Any] | None = None,
    progress: Callable[[Plan], None] | None = None,
    warm_start: bool = True,
    decompose: Decompose | str = Decompose.ALL,
) -> list[Plan]:
    """Plans over a range of budgets C0 at one gamma: the trade-off of latency against money.

    The budget changes which constraint rows exist (a budget that cannot bind has no row),
    so each budget gets its own problem (a few milliseconds); in the link form each solve
    starts from the previous budget's edge flows (the edge-subset strategy, certified for all
    edges). Each plan's :attr:`~bimodal.results.Plan.limits` says which limits bind there.

    Raises
    ------
    InfeasibleError
        At the first budget no plan meets (below the cheapest feasible budget).
    """
    plans: list[Plan] = []
    warm = WarmStart()
    for b in budgets_usd_h:
        prob = build_problem(scenario, latency_model, gamma=gamma, drones=drones, formulation=formulation,
                             max_path_edges=max_path_edges, k_shortest=k_shortest, budget_usd_h=float(b),
                             x_unit_veh_h=_x_unit(scenario, solver))
        ctx = SolveContext(solver=solver, settings=settings, warm=warm)
        p = plan_of(prob, solve(prob, ctx), ctx, decompose=decompose)
        warm.edge_hint = p.x_veh_h if (warm_start and prob.gamma > 0 and _warm_startable(prob)) else None
        plans.append(p)
        if progress is not None:
            progress(p)
    return plans
