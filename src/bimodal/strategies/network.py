"""The network solver: the link form's QP solved by its structure, with its own certificate.

The link QP (:mod:`bimodal.layouts.link`) is a single-commodity flow from the hub with
separable, strictly convex quadratic edge costs (gamma > 0), linear node sinks
``0 <= y_v <= cap_v`` and at most one budget row ``a' y <= b`` (``a = +-1``). This module
solves it without a general QP solver (see ``docs/network_solver.md`` for the choice):

* **Dual in node potentials.** With pi_v the price of one more truck delivered at v
  (``dual_eq = -pi``, the hub's price 0) and w >= 0 the budget multiplier, the edge flows
  minimising the Lagrangian are explicit, ``z_e(pi) = max(0, (unit (pi_head - pi_tail) -
  q_e) / p_e)``, and the dual function is concave and piecewise quadratic in the edge part.
* **Smoothing.** The dual is not twice differentiable where an edge starts to carry flow
  (u = 0) and is piecewise *linear* in the arrivals (linear cost: all by truck or all by
  drone). Both kinks are smoothed with the Chen-Harker-Kanzow-Smale function,
  ``max(0, u) ~ (u + sqrt(u^2 + 4 eps^2)) / 2`` for the flows and the matching smooth step
  for the arrivals, and eps goes from 1 to 1e-9 (relative to the median |q|) by factors
  of 10, each level warm-started from the last.
* **Newton** on that smoothed dual for (pi, w) (w projected on w >= 0): each step solves
  one weighted graph Laplacian system (``unit^2 / p_e`` times the smoothed activity of
  each edge, every edge > 0, so it is grounded through the hub), plus the arrivals'
  curvature on the diagonal, bordered by the budget row when w is in play; a sparse LU
  of scipy (SuperLU, symmetric minimum-degree order) factorises it. An Armijo
  backtracking line search on the smoothed dual value makes each level globally
  convergent; the start is the free-flow shortest-path potentials
  (``scipy.sparse.csgraph.dijkstra``), or those at a sweep neighbour's flows.
* **Exact polish.** From the active sets of the last level (edges with u > 0, arrivals
  strictly between their bounds, the budget binding or not), one saddle-point solve gives
  the exact optimum of that face (:func:`_polish`); a few active-set corrections follow if
  a sign is wrong. Nodes without a determined price get the cheapest price by road.

The certificate (:func:`certificate`) is computed afterwards from the primal z and the
duals alone, like :meth:`~bimodal.solvers.QP.dual_residual`: the stationarity residual
with the bound multipliers of the right sign, the primal residual and the duality gap.
Everything runs on whole arrays (no Python loop per edge or node).

gamma = 0 is linear and is solved exactly by :mod:`.exact_societal`, which applies first.
Layouts other than :class:`~bimodal.layouts.LinkLayout` (several hubs, path forms,
hop-layered) are handed to the strategies after this one with Clarabel
(``"network"`` resolves to Clarabel wherever a QP backend is needed, see
:func:`bimodal.solvers.backend`), and ``Plan.strategy`` says so.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..layouts import LinkLayout
from ..problem import DeliveryProblem
from ..solvers import QP, QPSolution
from .base import Inner, SolveContext, Solved

__all__ = ["NetworkSolver", "NETWORK_SOLVER", "solve_network", "certificate", "Certificate", "CERTIFICATE_TOL"]

#: The name of the network solver (``--solver network``, ``plan(..., solver="network")``).
NETWORK_SOLVER = "network"

#: Relative tolerances of :func:`certificate`: primal residual / (1 + max |b|), dual
#: residual / (1 + max |q|), duality gap / (1 + |objective|).
CERTIFICATE_TOL = 1e-8


class NetworkSolver:
    """``solver="network"``: link layouts at gamma > 0 by the network solver; others to Clarabel."""

    name = "network"

    def applies(self, problem: DeliveryProblem, ctx: SolveContext) -> bool:
        return ctx.solver == NETWORK_SOLVER

    def solve(self, problem: DeliveryProblem, ctx: SolveContext, inner: Inner) -> Solved | None:
        if not handles(problem):
            out = inner(problem, ctx)
            why = "gamma = 0" if problem.gamma == 0.0 else f"{type(problem.layout).__name__}"
            return dataclasses.replace(out, strategy=f"{self.name} (not for {why}: clarabel) > {out.strategy}")
        t0 = time.perf_counter()
        hint = ctx.warm.edge_hint if ctx.warm is not None else None
        sol = solve_network(problem, edge_hint=hint)
        if sol.status != "optimal":
            out = inner(problem, ctx)
            return dataclasses.replace(out, strategy=f"{self.name} (certificate failed: clarabel) > {out.strategy}")
        return Solved(problem=problem, z=sol.z, runs=(sol,), strategy=self.name, seconds=time.perf_counter() - t0)


def handles(problem: DeliveryProblem) -> bool:
    """Whether the network solver solves ``problem`` itself (a link layout at gamma > 0, every p_e > 0)."""
    if not (isinstance(problem.layout, LinkLayout) and problem.gamma > 0.0):
        return False
    ne = problem.layout.edges.size
    return bool(np.all(problem.qp.P.diagonal()[:ne] > 0.0))


# --------------------------------------------------------------------------------------
# the problem in network terms
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Net:
    """The link QP as a network: edges between rows (-1 = the hub), sinks, one budget row."""

    ne: int
    nr: int
    tr: np.ndarray      # tail row of each edge (-1: the hub)
    hr: np.ndarray      # head row
    p: np.ndarray       # P_ee (> 0)
    qe: np.ndarray      # q_e
    yrow: np.ndarray    # row of each arrival variable
    qy: np.ndarray
    cap: np.ndarray
    b: np.ndarray       # b_eq per row
    unit: float
    a: np.ndarray | None  # budget row over y (+-1), or None
    b_ineq: float


def _network_of(problem: DeliveryProblem) -> _Net:
    lay = problem.layout
    assert isinstance(lay, LinkLayout)
    qp = problem.qp
    net = problem.scenario.network
    n = net.n_nodes
    ne = lay.edges.size
    row_of = np.full(n, -1, dtype=np.int64)
    row_of[lay.row_nodes] = np.arange(lay.row_nodes.size)
    diag = qp.P.diagonal()
    ny = lay.destinations.size
    a = None
    b_ineq = 0.0
    if qp.n_ineq:
        a = np.asarray(qp.A_ineq[0].toarray()).ravel()[ne:]
        b_ineq = float(qp.b_ineq[0])
    return _Net(ne=ne, nr=lay.row_nodes.size, tr=row_of[net.tail[lay.edges]], hr=row_of[net.head[lay.edges]],
                p=diag[:ne].copy(), qe=np.asarray(qp.q[:ne]), yrow=row_of[lay.destinations], qy=np.asarray(qp.q[ne:]),
                cap=np.asarray(qp.ub[ne:]) if ny else np.zeros(0), b=np.asarray(qp.b_eq), unit=lay.x_unit_veh_h,
                a=a, b_ineq=b_ineq)


# --------------------------------------------------------------------------------------
# the certificate (from z and the duals alone)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Certificate:
    """KKT residuals of (z, dual_eq, dual_ineq) for a QP, and whether they pass.

    ``dual_bounds`` are the bound multipliers implied by stationarity, kept only with the
    sign their active bound allows (negative at a lower bound, positive at an upper one,
    zero between); ``dual_residual`` is what they cannot absorb, plus any negative
    ``dual_ineq``; ``duality_gap`` is :meth:`~bimodal.solvers.QP.duality_gap` with them.
    """

    primal_residual: float
    dual_residual: float
    duality_gap: float
    objective: float
    dual_bounds: np.ndarray
    ok: bool
    relative: tuple[float, float, float]


def certificate(qp: QP, z: np.ndarray, dual_eq: np.ndarray | None, dual_ineq: np.ndarray | None,
                tol: float = CERTIFICATE_TOL) -> Certificate:
    """The KKT certificate of a QP solution, computed from ``z`` and the duals alone.

    A variable counts as at its bound if within ``tol * (1 + |bound|)`` of it.
    """
    z = np.asarray(z, dtype=float)
    g = qp.P @ z + qp.q
    if qp.n_eq and dual_eq is not None:
        g = g + qp.A_eq.T @ dual_eq
    neg_w = 0.0
    if qp.n_ineq and dual_ineq is not None:
        g = g + qp.A_ineq.T @ dual_ineq
        neg_w = float(np.max(-np.asarray(dual_ineq), initial=0.0))
    lb, ub = qp.lb_full, qp.ub_full
    s = -g
    at_lb = np.isfinite(lb) & (z - lb <= tol * (1.0 + np.abs(np.where(np.isfinite(lb), lb, 0.0))))
    at_ub = np.isfinite(ub) & (ub - z <= tol * (1.0 + np.abs(np.where(np.isfinite(ub), ub, 0.0))))
    sb = np.where(at_lb, np.minimum(s, 0.0), 0.0) + np.where(at_ub & ~at_lb, np.maximum(s, 0.0), 0.0)
    dual_res = max(float(np.max(np.abs(g + sb), initial=0.0)), neg_w)
    primal = qp.primal_residual(z)
    obj = qp.objective(z)
    gap = qp.duality_gap(z, dual_eq, dual_ineq, sb)
    if qp.n_ineq and dual_ineq is not None:
        # complementarity of the inequality rows (the gap formula sees w'b, not w'(b - Az) alone)
        pass
    scale_b = 1.0 + max(float(np.max(np.abs(qp.b_eq), initial=0.0)) if qp.n_eq else 0.0,
                        float(np.max(np.abs(qp.b_ineq), initial=0.0)) if qp.n_ineq else 0.0)
    rel = (primal / scale_b, dual_res / (1.0 + float(np.max(np.abs(qp.q), initial=0.0))),
           gap / (1.0 + abs(obj)))
    return Certificate(primal_residual=primal, dual_residual=dual_res, duality_gap=gap, objective=obj,
                       dual_bounds=sb, ok=all(r <= tol for r in rel), relative=rel)


# --------------------------------------------------------------------------------------
# the solver
# --------------------------------------------------------------------------------------


class _Newton:
    """One link QP's Newton-matrix pattern (rows + budget), exact flows and conservation residual."""

    def __init__(self, N: _Net) -> None:
        self.N = N
        nr = N.nr
        self.nv = nr + (1 if N.a is not None else 0)  # unknowns: pi (rows), w (budget)
        self.wi = nr  # index of w
        # the fixed pattern of the Newton matrix: edge entries (both endpoints rows), the
        # diagonal, the budget border; each entry's position found once
        inner_e = N.tr >= 0
        e_in = np.flatnonzero(inner_e)
        rows = [N.hr, N.tr[e_in], N.hr[e_in], N.tr[e_in], np.arange(self.nv)]
        cols = [N.hr, N.tr[e_in], N.tr[e_in], N.hr[e_in], np.arange(self.nv)]
        if N.a is not None:
            rows += [N.yrow, np.full(N.yrow.size, self.wi)]
            cols += [np.full(N.yrow.size, self.wi), N.yrow]
        r = np.concatenate(rows)
        c = np.concatenate(cols)
        key = c.astype(np.int64) * self.nv + r
        ukey, self.pos = np.unique(key, return_inverse=True)
        self.indices = (ukey % self.nv).astype(np.int32)
        ucol = ukey // self.nv
        self.indptr = np.searchsorted(ucol, np.arange(self.nv + 1)).astype(np.int32)
        self.nnz = ukey.size
        self.e_in = e_in
        self.w_edge = N.unit ** 2 / N.p

    def flows(self, pi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """u_e = unit (pi_head - pi_tail) - q_e and the exact flows max(0, u) / p."""
        N = self.N
        pe = np.append(pi, 0.0)  # row -1 -> the hub, price 0
        u = N.unit * (pe[N.hr] - pe[N.tr]) - N.qe
        return u, np.maximum(u, 0.0) / N.p

    def residual(self, z: np.ndarray, y: np.ndarray) -> np.ndarray:
        """A_eq [z; y] - b_eq per row."""
        N = self.N
        inflow = np.bincount(N.hr, weights=z, minlength=N.nr)
        inner = N.tr >= 0
        outflow = np.bincount(N.tr[inner], weights=z[inner], minlength=N.nr)
        res = N.unit * (inflow - outflow) - N.b
        if y.size:
            res -= np.bincount(N.yrow, weights=y, minlength=N.nr)
        return res


def _start_potentials(N: _Net, x_z: np.ndarray | None = None) -> np.ndarray:
    """Shortest-path potentials: the price of a truck at zero flow (or at flows ``x_z``), rows only."""
    nr = N.nr
    hub = nr  # the hub as the last graph node
    t = np.where(N.tr >= 0, N.tr, hub)
    h = N.hr
    c = np.maximum(N.qe if x_z is None else N.qe + N.p * x_z, 0.0) / N.unit
    order = np.lexsort((c, h, t))
    t, h, c = t[order], h[order], c[order]
    first = np.ones(t.size, dtype=bool)
    first[1:] = (t[1:] != t[:-1]) | (h[1:] != h[:-1])
    G = sp.csr_matrix((c[first], (t[first], h[first])), shape=(nr + 1, nr + 1))
    dist = sp.csgraph.dijkstra(G, directed=True, indices=hub)
    pi = dist[:nr]
    fin = np.isfinite(pi)
    big = float(pi[fin].max(initial=0.0))
    # nodes no truck reaches: dear enough that no flow leaves them
    pi[~fin] = big + 1.0 + float(np.abs(N.qe).max(initial=0.0)) / N.unit
    return pi


class _Factor:
    """Repeated solves with symmetric positive definite matrices of one sparsity pattern.

    QDLDL (the ``network`` extra: ``pip install bimodal[network]``) keeps its AMD ordering
    and symbolic factorisation across the Newton steps and only refactorises the numbers;
    without it, SuperLU factorises each matrix from scratch.
    """

    def __init__(self) -> None:
        self.solver = None
        try:
            import qdldl
        except ImportError:  # pragma: no cover - depends on the extra
            qdldl = None
        self.qdldl = qdldl

    def solve(self, M: sp.csc_matrix, rhs: np.ndarray) -> np.ndarray | None:
        if self.qdldl is not None:
            try:
                if self.solver is None:
                    self.solver = self.qdldl.Solver(M)
                else:
                    self.solver.update(M)
                d = self.solver.solve(rhs)
                if np.all(np.isfinite(d)):
                    return d
            except Exception:  # noqa: BLE001 - a zero pivot: SuperLU with pivoting below
                self.solver = None
        return _spd_solve(M, rhs)


def _spd_solve(M: sp.csc_matrix, rhs: np.ndarray) -> np.ndarray | None:
    """M^-1 rhs for a symmetric positive definite sparse M (SuperLU, symmetric mode)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            lu = spla.splu(M, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
        except RuntimeError:
            return None
        d = lu.solve(rhs)
    return d if np.all(np.isfinite(d)) else None


def _polish(nw: _Newton, act: np.ndarray, free: np.ndarray, at_cap: np.ndarray, binding: bool,
            delta: float) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The exact optimum for given active sets: one saddle-point solve (no proximal term).

    Unknowns: the row prices pi, the free arrivals y_f and the budget multiplier w (if
    ``binding``); equations: conservation with the flows linear in pi on the active edges,
    zero reduced cost of the free arrivals, and the budget row as an equality. Returns
    (pi, y, w) or None if the system is singular.
    """
    N = nw.N
    nr = N.nr
    f = np.flatnonzero(free)
    nf = f.size
    nb = 1 if binding else 0
    n = nr + nf + nb
    e = np.flatnonzero(act)
    we = nw.w_edge[e]
    hr, tr = N.hr[e], N.tr[e]
    inner = tr >= 0
    rows = [hr, tr[inner], hr[inner], tr[inner], np.arange(nr), N.yrow[f], nr + np.arange(nf)]
    cols = [hr, tr[inner], tr[inner], hr[inner], np.arange(nr), nr + np.arange(nf), N.yrow[f]]
    vals = [we, we[inner], -we[inner], -we[inner], np.full(nr, delta), -np.ones(nf), -np.ones(nf)]
    if binding:
        rows += [nr + np.arange(nf), np.full(nf, n - 1)]
        cols += [np.full(nf, n - 1), nr + np.arange(nf)]
        vals += [-N.a[f], -N.a[f]]
        rows.append(np.array([n - 1]))
        cols.append(np.array([n - 1]))
        vals.append(np.array([-delta]))
    K = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    y_fixed = np.where(at_cap & ~free, N.cap, 0.0)
    qp_e = N.unit * N.qe[e] / N.p[e]
    rhs = np.zeros(n)
    rhs[:nr] = N.b + np.bincount(N.yrow, weights=y_fixed, minlength=nr) \
        + np.bincount(hr, weights=qp_e, minlength=nr) - np.bincount(tr[inner], weights=qp_e[inner], minlength=nr)
    rhs[nr:nr + nf] = N.qy[f]
    if binding:
        rhs[n - 1] = -(N.b_ineq - float(np.dot(N.a, y_fixed)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            sol = spla.splu(K, permc_spec="MMD_AT_PLUS_A").solve(rhs)
        except RuntimeError:
            return None
    if not np.all(np.isfinite(sol)):
        return None
    y = y_fixed.copy()
    y[f] = sol[nr:nr + nf]
    pi = _ground(N, sol[:nr], act, free)
    return pi, y, float(sol[n - 1]) if binding else 0.0


def _ground(N: _Net, pi: np.ndarray, act: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Prices of the nodes the active edges do not tie to the hub or to a free arrival.

    There the polish system fixes no price (only its tiny regularisation does); they get
    the cheapest price by road from the determined ones (a shortest-path pass with the
    zero-flow costs q_e / unit), which keeps their inactive edges' reduced costs >= 0.
    """
    nr = N.nr
    hub = nr
    e = np.flatnonzero(act)
    t = np.where(N.tr[e] >= 0, N.tr[e], hub)
    G = sp.csr_matrix((np.ones(e.size), (t, N.hr[e])), shape=(nr + 1, nr + 1))
    _, comp = sp.csgraph.connected_components(G, directed=False)
    grounded = np.zeros(comp.max(initial=0) + 1, dtype=bool)
    grounded[comp[hub]] = True
    grounded[comp[N.yrow[free]]] = True
    det = grounded[comp[:nr]]
    if det.all():
        return pi
    pe = np.append(pi, 0.0)
    known = np.append(det, True)
    base = float(pe[known].min())
    # a super-source (index nr + 1) to every determined node at its price, then the roads
    src = nr + 1
    tt = np.where(N.tr >= 0, N.tr, hub)
    c = np.maximum(N.qe, 0.0) / N.unit
    kn = np.flatnonzero(known)
    into = ~det[N.hr]  # roads into the undetermined nodes only: the others keep their price
    rows = np.concatenate([np.full(kn.size, src), tt[into]])
    cols = np.concatenate([kn, N.hr[into]])
    vals = np.concatenate([pe[kn] - base, c[into]])
    # parallel entries: keep the cheapest
    order = np.lexsort((vals, cols, rows))
    rows, cols, vals = rows[order], cols[order], vals[order]
    first = np.ones(rows.size, dtype=bool)
    first[1:] = (rows[1:] != rows[:-1]) | (cols[1:] != cols[:-1])
    H = sp.csr_matrix((vals[first] + 0.0, (rows[first], cols[first])), shape=(nr + 2, nr + 2))
    d = sp.csgraph.dijkstra(H, directed=True, indices=src)
    out = pi.copy()
    und = ~det
    fin = np.isfinite(d[:nr])
    out[und & fin] = d[:nr][und & fin] + base
    big = float(np.max(np.abs(pe), initial=0.0)) + 1.0 + float(c.max(initial=0.0))
    out[und & ~fin] = big  # no road from a priced node: dear enough that nothing flows out
    return out


class _Smooth:
    """The dual with the kinks smoothed (Chen-Harker-Kanzow-Smale): max(0, u) ~ (u + sqrt(u^2 + 4 eps^2)) / 2.

    Edge flows ``z_e = (u + s) / (2 p_e)`` and arrivals ``y_v = cap_v (1 - r_v / s_v) / 2``
    (s the square roots) are smooth in the prices; every edge then has a positive Newton
    weight, so the Laplacian is grounded through the hub. As eps -> 0 they become the exact
    ``max(0, u) / p`` and the bang-bang arrivals.
    """

    def __init__(self, nw: _Newton, eps_e: float, eps_y: float) -> None:
        self.nw, self.N = nw, nw.N
        self.ee, self.ey = eps_e, eps_y

    def value(self, pi: np.ndarray, w: float):
        N, nw = self.N, self.nw
        pe = np.append(pi, 0.0)
        u = N.unit * (pe[N.hr] - pe[N.tr]) - N.qe
        e2 = 4.0 * self.ee ** 2
        su = np.sqrt(u * u + e2)
        with np.errstate(divide="ignore", invalid="ignore"):
            plus = np.where(u >= 0.0, u + su, e2 / (su - u))   # u + s, without cancellation
        z = plus / (2.0 * N.p)
        F = 0.25 * u * u + 0.25 * (u * su + e2 * np.arcsinh(u / (2.0 * self.ee)))
        r = N.qy + pi[N.yrow] + (w * N.a if N.a is not None else 0.0)
        f2 = 4.0 * self.ey ** 2
        sr = np.sqrt(r * r + f2)
        with np.errstate(divide="ignore", invalid="ignore"):
            minus = np.where(r <= 0.0, sr - r, f2 / (sr + r))  # s - r, without cancellation
        y = N.cap * minus / (2.0 * sr)
        psi = N.cap * (r - sr) / 2.0
        val = -float(np.sum(F / N.p)) + float(np.sum(psi)) + float(np.dot(pi, N.b))
        grad = np.empty(nw.nv)
        grad[:N.nr] = -nw.residual(z, y)
        if N.a is not None:
            val -= w * N.b_ineq
            grad[nw.wi] = float(np.dot(N.a, y)) - N.b_ineq
        return val, grad, (u, su, plus, r, sr)

    def matrix(self, parts, with_w: bool, delta: float) -> sp.csc_matrix:
        N, nw = self.N, self.nw
        u, su, plus, r, sr = parts
        we = nw.w_edge * plus / (2.0 * su)          # unit^2 / p * (1 + u / s) / 2
        wi = we[nw.e_in]
        ty = N.cap * 2.0 * self.ey ** 2 / sr ** 3    # - d y / d r
        diag = delta + np.bincount(N.yrow, weights=ty, minlength=nw.nv)
        vals = [we, wi, -wi, -wi, diag]
        if N.a is not None:
            diag[nw.wi] += float(np.dot(ty, N.a ** 2)) if with_w else 1.0
            vals += [ty * N.a if with_w else np.zeros(N.yrow.size)] * 2
        data = np.bincount(nw.pos, weights=np.concatenate(vals), minlength=nw.nnz)
        return sp.csc_matrix((data, nw.indices, nw.indptr), shape=(nw.nv, nw.nv))


def _smoothing_newton(nw: _Newton, pi: np.ndarray, w: float, scale_e: float, scale_y: float, bscale: float,
                      delta: float, finish=None, verbose: bool = False) -> tuple[np.ndarray, float, int]:
    """Newton with an Armijo line search on the smoothed dual, eps from EPS_START to EPS_END (relative).

    ``finish(pi, w, eps)`` is tried after every level from POLISH_FROM on; it returns True
    when the exact polish from there is certified, which ends the continuation.
    """
    N = nw.N
    has_w = N.a is not None
    it = 0
    eps = EPS_START
    fac = _Factor()
    while True:
        sm = _Smooth(nw, eps * scale_e, eps * scale_y)
        val, grad, parts = sm.value(pi, w)
        gtol = max(eps, EPS_END) * bscale * 1e-1
        for _ in range(MAX_NEWTON_PER_EPS):
            pr = np.abs(grad[:N.nr]).max(initial=0.0)
            gw = grad[nw.wi] if has_w else 0.0
            w_in = has_w and (w > 0.0 or gw > 0.0)
            if max(pr, abs(gw) if w_in else 0.0) <= gtol:
                break
            it += 1
            rhs = grad.copy()
            if has_w and not w_in:
                rhs[nw.wi] = 0.0
            d = fac.solve(sm.matrix(parts, w_in, delta), rhs)
            if d is None:
                break
            slope = float(np.dot(rhs, d))
            alpha = 1.0
            for _ls in range(40):
                pi_n = pi + alpha * d[:N.nr]
                w_n = max(0.0, w + alpha * d[nw.wi]) if w_in else w
                val_n, grad_n, parts_n = sm.value(pi_n, w_n)
                if val_n >= val + 1e-4 * alpha * slope - 1e-14 * abs(val):
                    break
                alpha *= 0.5
            else:
                break
            pi, w, val, grad, parts = pi_n, w_n, val_n, grad_n, parts_n
        if verbose:
            print(f"  eps {eps:.0e}: newton {it}, |grad| {np.abs(grad[:N.nr]).max(initial=0.0):.2e}, w {w:.4g}")
        if eps <= EPS_END * (1.0 + 1e-9):
            return pi, w, it
        if finish is not None and eps <= POLISH_FROM * (1.0 + 1e-9) and finish(pi, w, eps):
            return pi, w, it
        eps = max(eps * EPS_FACTOR, EPS_END)


EPS_START = 1.0     # smoothing, relative to the median |q_e| (edges) and |q_y| (arrivals)
EPS_END = 1e-9
EPS_FACTOR = 0.1
MAX_NEWTON_PER_EPS = 30
POLISH_STEPS = 6    # active-set refinements of the exact polish
POLISH_FROM = 1e-6  # try the exact polish after every level from this eps on


def _finish(nw: _Newton, qp: QP, pi: np.ndarray, w: float, eps_y: float, delta: float, tol: float):
    """The exact polish from a smoothed optimum, and the certificate of the best point found.

    Returns ((certificate, pi, w, z, y), number of polish solves).
    """
    N = nw.N
    has_w = N.a is not None
    u, z = nw.flows(pi)
    r = N.qy + pi[N.yrow] + (w * N.a if has_w else 0.0)
    sr = np.sqrt(r * r + 4.0 * eps_y ** 2)
    y = np.where(np.abs(r) <= 1e3 * eps_y, np.clip(N.cap * (1.0 - r / sr) / 2.0, 0.0, N.cap),
                 np.where(r < 0.0, N.cap, 0.0))
    cand = [(pi, w, z, y)]
    # the active sets of this point, refined a few times (primal-dual active-set steps)
    act = u > 0.0
    ytol = 1e-9 * (1.0 + N.cap)
    free = (y > ytol) & (y < N.cap - ytol)
    at_cap = y >= N.cap - ytol
    binding = has_w and w > 0.0
    n_solves = 0
    for _k in range(POLISH_STEPS):
        out = _polish(nw, act, free, at_cap, binding, delta)
        n_solves += 1
        if out is None:
            break
        pi_p, y_p, w_p = out
        u_p, z_p = nw.flows(pi_p)
        r_p = N.qy + pi_p[N.yrow] + (w_p * N.a if has_w else 0.0)
        y_c = np.clip(y_p, 0.0, N.cap)
        cand.append((pi_p, max(w_p, 0.0), z_p, y_c))
        act_n = u_p > 0.0
        free_n = (free & (y_p > 0.0) & (y_p < N.cap)) | (~free & ~at_cap & (r_p < 0.0)) | (~free & at_cap & (r_p > 0.0))
        at_cap_n = np.where(free, y_p >= N.cap, at_cap & ~free_n)
        binding_n = has_w and ((binding and w_p > 0.0) or (not binding and float(np.dot(N.a, y_c)) > N.b_ineq))
        if (np.array_equal(act_n, act) and np.array_equal(free_n, free) and np.array_equal(at_cap_n, at_cap)
                and binding_n == binding):
            break
        act, free, at_cap, binding = act_n, free_n, at_cap_n, binding_n
    best = None
    for pi_c, w_c, z_c, y_c in (cand[-1], cand[0]) if len(cand) > 1 else cand:
        cert = certificate(qp, np.concatenate([z_c, y_c]), -pi_c, np.array([w_c]) if has_w else None, tol=tol)
        if best is None or max(cert.relative) < max(best[0].relative):
            best = (cert, pi_c, w_c, z_c, y_c)
        if cert.ok:
            break
    return best, n_solves


def solve_network(problem: DeliveryProblem, *, edge_hint: np.ndarray | None = None, tol: float = CERTIFICATE_TOL,
                  verbose: bool = False) -> QPSolution:
    """Solve the link QP of ``problem`` (gamma > 0) by the network solver.

    Parameters
    ----------
    edge_hint
        Edge flows (veh/h, all edges) of a neighbouring solution: the start potentials are
        then the shortest-path prices at their marginal costs.
    tol
        The relative tolerance of the certificate (:data:`CERTIFICATE_TOL`).

    Returns
    -------
    QPSolution
        ``solver="network"``; status "optimal" if the certificate passes, else "inaccurate";
        residuals and gap from :func:`certificate`; ``dual_eq`` (= -pi), ``dual_ineq``
        (the budget row) and ``dual_bounds``.
    """
    t0 = time.perf_counter()
    N = _network_of(problem)
    qp = problem.qp
    nw = _Newton(N)
    if edge_hint is not None and np.asarray(edge_hint).dtype != bool:
        x_h = np.asarray(edge_hint, dtype=float)[problem.layout.edges] / N.unit
        pi = _start_potentials(N, x_h)
    else:
        pi = _start_potentials(N)
    setup = time.perf_counter() - t0
    w = 0.0
    has_w = N.a is not None
    wscale = float(np.median(nw.w_edge)) if N.ne else 1.0
    bscale = 1.0 + float(np.max(np.abs(N.b), initial=0.0)) + float(N.cap.max(initial=0.0))
    scale_e = float(np.median(np.abs(N.qe))) if N.ne else 1.0
    scale_e = scale_e if scale_e > 0 else 1.0 + float(np.max(np.abs(qp.q), initial=0.0))
    scale_y = float(np.median(np.abs(N.qy))) if N.qy.size else 1.0
    scale_y = scale_y if scale_y > 0 else 1.0
    delta = 1e-12 * wscale
    state = {"best": None, "polish": 0}

    def finish(pi: np.ndarray, w: float, eps: float) -> bool:
        out = _finish(nw, qp, pi, w, eps * scale_y, delta, tol)
        state["polish"] += out[1]
        if state["best"] is None or max(out[0][0].relative) < max(state["best"][0].relative):
            state["best"] = out[0]
        if verbose:
            print(f"  polish at eps {eps:.0e}: {out[0][0].relative}")
        return out[0][0].ok

    pi, w, iters = _smoothing_newton(nw, pi, w, scale_e, scale_y, bscale, delta, finish, verbose)
    best = state["best"]
    if best is None or not best[0].ok:
        finish(pi, w, EPS_END)
        best = state["best"]
    iters += state["polish"]
    cert, pi, w, z, y = best
    solve_s = time.perf_counter() - t0 - setup
    return QPSolution(solver=NETWORK_SOLVER, status="optimal" if cert.ok else "inaccurate",
                      z=np.concatenate([z, y]), objective=cert.objective,
                      primal_residual=cert.primal_residual, dual_residual=cert.dual_residual,
                      duality_gap=cert.duality_gap, iterations=iters, setup_seconds=setup, solve_seconds=solve_s,
                      dual_eq=-pi, dual_ineq=np.array([w]) if has_w else None, dual_bounds=cert.dual_bounds,
                      backend_status=f"certificate {'passed' if cert.ok else 'failed'} "
                                     f"(relative {cert.relative[0]:.1e}, {cert.relative[1]:.1e}, "
                                     f"{cert.relative[2]:.1e})")
