"""The gamma = 0 tie-break on the optimal face: the network solver against Clarabel.

Usage::

    BIMODAL_DATA=../shared/networks .venv/bin/python benchmarks/bench_tie_break.py [--repeats 15] [--scenario chicago-regional]

At gamma = 0 the link form's societal optimum comes from shortest paths
(``least_societal_latency``); its tie-break minimises parcel latency over the optimal face
(``face_tie_break``). With ``solver="auto"`` (on at least ``AUTO_MIN_EDGES`` edges) the face's
QP goes to the network solver, with ``"clarabel"`` to Clarabel. Both routes run alternating
in one process on the benchmark model of ``bench_scale`` (drones, the budget binding); per
route the wall and process CPU seconds (min and median of ``--repeats``, CPU read 0.2 s
after each call so that BLAS threads spinning after it count), the solver that answered and
the objective, and their relative difference. Then the whole gamma = 0 solve
(``strategies.solve``, shortest paths and tie-break) with each solver.

Then (``--bounded-repeats``, 0 to skip) the bounded gamma = 0 problem of the default latency
model (fit domain ``auto``: the fit domain's truck bounds as upper bounds on the edge
variables), as the fit-domain strategy solves it where a bound binds: the exact route
(``exact-societal``: HiGHS's LP, its optimal face, ``face_tie_break``; the face's tie-break
by the network solver with ``solver="auto"``, route ``exact``, and by Clarabel, route
``exact-clarabel``) against the previous one (``direct`` + constrained tie-break: Clarabel
on the degenerate LP, then Clarabel's tie-break), alternating in the same run. Per route the wall seconds (min / median), the
objective J (= LS at gamma = 0, h), the parcel latency (h) and the strategy; then the
relative differences and the wall ratio of the medians.

Then (``--hubs-repeats``, 0 to skip) the several-hub link form (``--hubs-scenario``, default
``chicago-regional-hubs``; SPEC section 8) at gamma = 0 with drones, with the default model
extrapolating (``extrapolate``) and with its fit domain (``auto``: the unbounded problem, then
the bounded one where a bound binds), the whole dispatch (``strategies.solve``, solver
``auto``) alternating in the same run: the exact route (``exact-societal``: HiGHS's LP, its
face with the binding fleet, payload and budget rows pinned, the face's tie-break by
Clarabel) against the previous one (the same dispatch with ``exact-societal`` declining
several-hub problems: ``direct`` + constrained tie-break). Per model and route the wall
seconds (min / median), the objective J (= LS at gamma = 0, h), the parcel latency (h) and
the strategy; then the relative differences and the wall ratio of the medians. Once per
model also ``tight``: the constrained tie-break from the exact route's LP vertex with the LS
row at a relative 1e-12 instead of SPEC's 1e-9 (the exact face is its limit as the slack
goes to 0; at 1e-9 the tie-break spends that much of LS, mostly the cars', on parcel latency).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_scale import latency_model  # noqa: E402

from bimodal.latency import default_latency_model  # noqa: E402
from bimodal.metrics import compute_metrics  # noqa: E402
from bimodal.problem import build_problem  # noqa: E402
from bimodal.scenario import load_scenario  # noqa: E402
from bimodal.layouts.hubs import HubLinkLayout  # noqa: E402
from bimodal.strategies import SolveContext, solve, strategy_names  # noqa: E402
from bimodal.strategies import exact_societal, tie_break  # noqa: E402
from bimodal.strategies.exact_societal import face_tie_break, least_societal_latency  # noqa: E402

ROUTES = (("network", "auto"), ("clarabel", "clarabel"))


def _timed(f):
    t0, c0 = time.perf_counter(), time.process_time()
    out = f()
    wall = time.perf_counter() - t0
    time.sleep(0.2)
    return out, wall, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--scenario", default="chicago-regional")
    ap.add_argument("--bounded-repeats", type=int, default=3,
                    help="repeats of the bounded case (default model, fit domain auto); 0 skips it")
    ap.add_argument("--hubs-repeats", type=int, default=3,
                    help="repeats of the several-hub case (default model, extrapolate and auto); 0 skips it")
    ap.add_argument("--hubs-scenario", default="chicago-regional-hubs")
    ap.add_argument("--skip-one-hub", action="store_true", help="only the several-hub case")
    a = ap.parse_args()
    if a.skip_one_hub:
        if a.hubs_repeats > 0:
            _hubs(a.hubs_scenario, a.hubs_repeats)
        return
    sc = load_scenario(a.scenario)
    prob = build_problem(sc, latency_model(), gamma=0.0, drones=True, formulation="link")
    opt = least_societal_latency(prob)
    tie = {r: [] for r, _ in ROUTES}
    whole = {r: [] for r, _ in ROUTES}
    for _ in range(a.repeats):
        for route, solver in ROUTES:
            (z, sol), w, c = _timed(lambda: face_tie_break(prob, opt.z, opt, SolveContext(solver=solver)))
            tie[route].append((w, c, sol.solver if sol is not None else "-", sol.objective if sol is not None else None))
            _, w, c = _timed(lambda: solve(prob, SolveContext(solver=solver)))
            whole[route].append((w, c))
    print(f"{a.scenario}, gamma = 0, drones, link form; {prob.layout.edges.size:,} edge variables; "
          f"{a.repeats} alternating repeats")
    print(f"{'route':9} {'tie-break wall s min/median':>28} {'CPU s min/median':>18} {'solver':>9} "
          f"{'objective':>18} {'whole solve wall s':>19} {'CPU s':>7}")
    for route, _ in ROUTES:
        v = tie[route]
        w, c = sorted(x[0] for x in v), sorted(x[1] for x in v)
        ww, wc = statistics.median(x[0] for x in whole[route]), statistics.median(x[1] for x in whole[route])
        print(f"{route:9} {w[0]:13.4f} / {statistics.median(w):.4f} {c[0]:9.4f} / {statistics.median(c):.4f} "
              f"{v[0][2]:>9} {v[0][3]:18.9f} {ww:19.4f} {wc:7.4f}")
    on, oc = tie["network"][0][3], tie["clarabel"][0][3]
    print(f"objective relative difference {abs(on - oc) / abs(oc):.1e}; wall ratio of the tie-break (medians) "
          f"{statistics.median(x[0] for x in tie['network']) / statistics.median(x[0] for x in tie['clarabel']):.2f}x")
    if a.bounded_repeats > 0:
        _bounded(sc, a.scenario, a.bounded_repeats)
    if a.hubs_repeats > 0:
        _hubs(a.hubs_scenario, a.hubs_repeats)


#: The bounded case's routes: the strategy the dispatcher starts from, and the solver.
BOUNDED_ROUTES = (("exact", "exact-societal", "auto"), ("exact-clarabel", "exact-societal", "clarabel"),
                  ("direct", "direct", "clarabel"))


def _bounded(sc, name: str, repeats: int) -> None:
    """The bounded gamma = 0 problem of the default model: the exact route against direct + constrained tie-break."""
    prob = build_problem(sc, default_latency_model(), gamma=0.0, drones=True, formulation="link")
    tb = prob.truck_bounds
    if tb is None or tb.n_rows:
        print(f"\n{name}: the default model's gamma = 0 link problem has no truck bounds on z; no bounded case")
        return
    runs = {r: [] for r, *_ in BOUNDED_ROUTES}
    for _ in range(repeats):
        for route, start, solver in BOUNDED_ROUTES:
            out, w, _ = _timed(lambda: solve(prob, SolveContext(solver=solver), start=strategy_names().index(start)))
            runs[route].append((w, out))
    print(f"\n{name}, gamma = 0, drones, link form, default model (fit domain auto): {tb.edges.size:,} edges bounded "
          f"on z; the bounded problem alone; {repeats} alternating repeats")
    print(f"{'route':14} {'wall s min/median':>20} {'objective J h':>16} {'parcel latency h':>17}  strategy (solvers)")
    got = {}
    for route, *_ in BOUNDED_ROUTES:
        w = sorted(x[0] for x in runs[route])
        out = runs[route][0][1]
        m = compute_metrics(prob.scenario, prob.weights, *prob.split(out.z), gamma=0.0)
        j = prob.qp.objective(out.z) / prob.objective_scale
        got[route] = (statistics.median(w), j, m.parcel_latency_h)
        print(f"{route:14} {w[0]:9.3f} / {statistics.median(w):.3f} {j:16.12f} {m.parcel_latency_h:17.9f}  "
              f"{out.strategy} ({', '.join(r.solver for r in out.runs)})")
    (we, je, pe), (wc, jc, pc), (wd, jd, pd) = got["exact"], got["exact-clarabel"], got["direct"]
    print(f"exact against exact-clarabel: objective {(je - jc) / abs(jc):+.1e}, parcel latency {(pe - pc) / abs(pc):+.1e}, "
          f"wall ratio {we / wc:.3f}x")
    print(f"objective (exact - direct) / direct {(je - jd) / abs(jd):+.1e}; parcel latency {(pe - pd) / abs(pd):+.1e}; "
          f"wall ratio (medians) exact / direct {we / wd:.3f}x ({wd / we:.1f}x faster)")



class _NoHubs(exact_societal.ExactSocietalOptimum):
    """The exact route as before several hubs: it declines them (to direct + constrained tie-break)."""

    def applies(self, problem, ctx) -> bool:
        return not isinstance(problem.layout, HubLinkLayout) and super().applies(problem, ctx)


def _hub_solve(prob, route: str):
    """The whole dispatch of ``prob`` (solver auto): ``exact`` as it is, ``direct`` with the
    exact route declining several hubs (the STRATEGIES entry swapped for the run)."""
    import bimodal.strategies as strategies

    ctx = SolveContext(solver="auto")
    if route == "exact":
        return solve(prob, ctx)
    i = strategy_names().index("exact-societal")
    saved = strategies.STRATEGIES
    strategies.STRATEGIES = saved[:i] + (_NoHubs(),) + saved[i + 1:]
    try:
        return solve(prob, ctx)
    finally:
        strategies.STRATEGIES = saved


def _hubs(name: str, repeats: int) -> None:
    """Several hubs at gamma = 0: the exact route against direct + constrained tie-break, per model."""
    sc = load_scenario(name)
    models = (("extrapolate", default_latency_model().with_fit_domain("extrapolate")), ("auto", default_latency_model()))
    for label, model in models:
        prob = build_problem(sc, model, gamma=0.0, drones=True, formulation="link")
        if not isinstance(prob.layout, HubLinkLayout):
            print(f"\n{name}: not a several-hub link problem; no several-hub case")
            return
        runs = {r: [] for r in ("exact", "direct")}
        for _ in range(repeats):
            for route in runs:
                out, w, _ = _timed(lambda: _hub_solve(prob, route))
                runs[route].append((w, out))
        tb = prob.truck_bounds
        print(f"\n{name}, gamma = 0, drones, link form, default model (fit domain {label}"
              f"{f': {tb.edges.size:,} edges bounded on z' if tb is not None else ''}); {prob.qp.n:,} variables, "
              f"{prob.qp.n_ineq} inequality rows; the whole dispatch (solver auto); {repeats} alternating repeats")
        print(f"{'route':8} {'wall s min/median':>20} {'objective J h':>16} {'parcel latency h':>17}  strategy (solvers, s)")
        got = {}
        for route in runs:
            w = sorted(x[0] for x in runs[route])
            out = runs[route][0][1]
            p = out.problem
            m = compute_metrics(p.scenario, p.latency, *p.split(out.z), gamma=0.0,
                                drone_parcels_h=p.layout.drone_flows(out.z))
            j = p.qp.objective(out.z) / p.objective_scale
            got[route] = (statistics.median(w), j, m.parcel_latency_h)
            how = ", ".join(f"{r.solver} {r.solve_seconds:.2f}" for r in out.runs)
            print(f"{route:8} {w[0]:9.3f} / {statistics.median(w):.3f} {j:16.12f} {m.parcel_latency_h:17.9f}  "
                  f"{out.strategy} ({how})")
        # the constrained tie-break at LS <= (1 + 1e-12) LS* from the exact route's vertex
        out = runs["exact"][0][1]
        p = out.problem
        saved = tie_break.RETRY_RTOLS
        tie_break.RETRY_RTOLS = (1e-12,)
        try:
            (z, tb_sol), w, _ = _timed(lambda: tie_break.constrained_tie_break(p, out.runs[0].z, SolveContext()))
        finally:
            tie_break.RETRY_RTOLS = saved
        if tb_sol is not None:
            m = compute_metrics(p.scenario, p.latency, *p.split(z), gamma=0.0, drone_parcels_h=p.layout.drone_flows(z))
            jt = p.qp.objective(z) / p.objective_scale
            print(f"{'tight':8} {w:9.3f} / {w:.3f} {jt:16.12f} {m.parcel_latency_h:17.9f}  constrained tie-break at "
                  f"1e-12 from the exact route's vertex ({tb_sol.solver})")
        (we, je, pe), (wd, jd, pd) = got["exact"], got["direct"]
        print(f"objective (exact - direct) / direct {(je - jd) / abs(jd):+.1e}; parcel latency {(pe - pd) / abs(pd):+.1e}; "
              f"wall ratio (medians) exact / direct {we / wd:.3f}x ({wd / we:.1f}x faster)")
        if tb_sol is not None:
            print(f"parcel latency (exact - tight) / tight {(pe - m.parcel_latency_h) / abs(m.parcel_latency_h):+.1e}")


if __name__ == "__main__":
    main()
