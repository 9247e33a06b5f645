"""The network solver: the link form's QP solved by its structure, with its own certificate.

The link QP (:mod:`bimodal.layouts.link`) is a single-commodity flow from the hub with
separable, strictly convex quadratic edge costs (gamma > 0), linear node sinks
``0 <= y_v <= cap_v`` and at most one budget row ``a' y <= b`` (``a = +-1``). This module
solves it without a general QP solver (``docs/network_solver.md`` says why this way):

* **Interior point on the network** (:func:`_interior_point`). A primal-dual
  Mehrotra predictor-corrector on ``x = [z; y; s]`` (s the budget row's slack). Its
  Newton system reduces to the normal equations ``A D^-1 A'``: with A the node-edge
  incidence (times the flow unit), the arrivals' -1 and the budget row, that is a
  weighted graph Laplacian over the row nodes, grounded at the hub (which has no row),
  bordered by the budget row. Its sparsity pattern is the same in every iteration, so
  the factorisation (:class:`~bimodal._cholesky.SPDFactor`: CHOLMOD from 15,000 rows,
  QDLDL below) does the AMD ordering and symbolic analysis once and only refactorises the
  numbers (one factorisation, two solves and O(|E|) array work per iteration). The start
  is the least-norm flow of ``A x = b`` and least-squares prices (one solve with the
  unweighted Laplacian).
* **Exact polish** (:func:`_polish`). Once the residuals are small the face the interior
  point approaches (a variable at a bound where its slack is below its multiplier) is
  solved exactly: active edges carry ``(unit (pi_head - pi_tail) - q_e) / p_e``, free
  arrivals have zero reduced cost (``pi_v = -q_v - a_v w``: known prices), a binding
  budget holds with equality (the free arrivals merged into one node of potential
  ``-a w``), so each face is again a symmetric positive definite grounded Laplacian
  (:func:`_face_solve`). Primal-dual active-set steps follow until the certificate passes
  (typically 2-4). Nodes no active edge ties to the hub keep the interior point's price or
  get the cheapest by road (:func:`_ground`).
* **Sweeps.** Given a neighbouring solution's edge flows (``edge_hint``), the polish starts
  from their face, and the interior point runs only if that is not certified.
* **Warm start** (:func:`_polish_from_warm_flows`). A cold solve may start the same way from
  the face of approximate flows by bush equilibration (:mod:`._warm_flows`, compiled at
  install), up to :data:`WARM_MAX_EDGES` (250,000) edges.

The certificate (:func:`certificate`) is computed afterwards from the primal z and the
duals alone, like :meth:`~bimodal.solvers.QP.dual_residual`: the stationarity residual
with the bound multipliers of the right sign, the primal residual and the duality gap.
Everything runs on whole arrays (no Python loop per edge or node).

gamma = 0 is linear and is solved exactly by :mod:`.exact_societal`, which applies first;
its tie-break on the optimal face (least parcel latency over the tight edges, a link QP
without a problem of its own) comes back here: :func:`solve_link_qp` reads the network
from the QP's rows, a pinned budget row (sum y at its minimum) an equality.
Several hubs in the link form (:class:`~bimodal.layouts.hubs.HubLinkLayout`: SPEC section
8's super-source, drone edges, payload, fleet and budget rows) are solved by the same
interior point on their own normal matrix (:class:`_HubLink`, the limit rows as bordering
rows) and a polish of the face's quasi-definite KKT matrix (:func:`_hub_polish`).
One-hub link QPs with upper bounds on the edges (the fit domain's truck bounds,
:data:`EDGE_BOUNDED`) are the one-hub operator's: an edge on a face is at 0, free or
saturated at its bound (its flow on the right-hand side; the components saturated edges feed
solved relative to an anchor, :func:`_floating`); where the bounds on the hub's edges leave
the trucks no room, the cut around the hub says so without a solve (:func:`_hub_cut`). Other
layouts (path forms, hop-layered) are handed to the strategies after this one with Clarabel
(``"network"`` resolves to Clarabel wherever a QP backend is needed, see
:func:`bimodal.solvers.backend`), and ``Plan.strategy`` says so. ``solver="auto"`` uses
this solver only where it was measured faster (:data:`AUTO_MIN_EDGES`).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .._cholesky import SPDFactor
from ..layouts import LinkLayout
from ..layouts.hubs import HubLinkLayout
from ..errors import InfeasibleError
from ..problem import DeliveryProblem
from ..solvers import QP, QPSolution
from .base import Inner, SolveContext, Solved

__all__ = ["NetworkSolver", "NETWORK_SOLVER", "AUTO_SOLVER", "AUTO_MIN_EDGES", "solve_network", "solve_link_qp",
           "certificate", "Certificate", "CERTIFICATE_TOL"]

#: The name of the network solver (``--solver network``, ``plan(..., solver="network")``).
NETWORK_SOLVER = "network"

#: ``--solver auto``: the network solver where it was measured faster than Clarabel (link
#: layouts at gamma > 0 with at least :data:`AUTO_MIN_EDGES` edge variables), Clarabel
#: elsewhere. Measured (docs/network_solver.md): 0.85-1.15x Clarabel's time at 2,559 edges
#: (Chicago sketch), 1.4-1.7x slower at 826 (Anaheim), 10-18x slower at 71 (Sioux Falls),
#: 1.7x faster at 37,216 (Chicago regional), 2.5x faster on the 40k grid.
AUTO_SOLVER = "auto"
AUTO_MIN_EDGES = 5_000

#: Relative tolerances of :func:`certificate`: primal residual / (1 + max |b|), dual
#: residual / (1 + max |q|), duality gap / (1 + |objective|).
CERTIFICATE_TOL = 1e-8


class NetworkSolver:
    """``solver="network"``: link layouts at gamma > 0 by the network solver; others to Clarabel."""

    name = "network"

    def applies(self, problem: DeliveryProblem, ctx: SolveContext) -> bool:
        if ctx.solver == AUTO_SOLVER:  # the size first: it settles every small plan cheaply
            edges = getattr(problem.layout, "edges", None)
            return edges is not None and edges.size >= AUTO_MIN_EDGES and handles(problem)
        return ctx.solver == NETWORK_SOLVER

    def solve(self, problem: DeliveryProblem, ctx: SolveContext, inner: Inner) -> Solved | None:
        if not handles(problem):
            out = inner(problem, ctx)
            why = ("a cone program" if problem.qp.has_cones else "gamma = 0" if problem.gamma == 0.0
                   else f"{type(problem.layout).__name__}")
            return dataclasses.replace(out, strategy=f"{self.name} (not for {why}: clarabel) > {out.strategy}")
        t0 = time.perf_counter()
        hint = ctx.warm.edge_hint if ctx.warm is not None else None
        sol = solve_network(problem, edge_hint=hint)
        if sol.status == "infeasible":  # (proved, not a failed certificate: no other solver needed)
            raise InfeasibleError(f"{ctx.describe(problem)}: {sol.backend_status}", solver=self.name)
        if sol.status != "optimal":
            out = inner(problem, ctx)
            return dataclasses.replace(out, strategy=f"{self.name} (certificate failed: clarabel) > {out.strategy}")
        name = EDGE_BOUNDED if _edge_capped(problem) else self.name
        return Solved(problem=problem, z=sol.z, runs=(sol,), strategy=name, seconds=time.perf_counter() - t0)


def handles(problem: DeliveryProblem) -> bool:
    """Whether the network solver solves ``problem`` itself (a link layout at gamma > 0, every p_e > 0)."""
    if isinstance(problem.layout, HubLinkLayout):
        return _handles_hubs(problem)
    if not (isinstance(problem.layout, LinkLayout) and problem.gamma > 0.0) or problem.qp.has_cones:
        return False
    ne = problem.layout.edges.size
    # (the interior point starts strictly inside the fit domain's edge bounds: each > 0)
    return bool(np.all(problem.qp.P.diagonal()[:ne] > 0.0) and np.all(problem.qp.ub_full[:ne] > 0.0))


def _edge_capped(problem: DeliveryProblem) -> bool:
    """Whether a link layout's edge-flow variables have finite upper bounds."""
    lay = problem.layout
    return isinstance(lay, LinkLayout) and bool(np.any(np.isfinite(problem.qp.ub_full[:lay.edges.size])))


#: ``Plan.strategy`` of a one-hub link QP with edge upper bounds (the fit domain's truck
#: bounds): the one-hub operator, whose face polish fixes a saturated edge at its bound.
EDGE_BOUNDED = "network (edge bounds)"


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
    pinned: bool = False  # the budget row an equality a'y = b_ineq (no slack; w of either sign)
    ue: np.ndarray | None = None  # upper bound of each edge's z (inf: none), or None: no edge bounded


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
                a=a, b_ineq=b_ineq, ue=_edge_bounds(qp.ub_full[:ne]))


def _edge_bounds(ub: np.ndarray) -> np.ndarray | None:
    """The edges' upper bounds (the fit domain's truck bounds, in z's unit) if any is finite, else None."""
    return np.asarray(ub, dtype=float).copy() if np.any(np.isfinite(ub)) else None


# --------------------------------------------------------------------------------------
# the certificate (from z and the duals alone)
# --------------------------------------------------------------------------------------


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """a'b without BLAS: its threads cost milliseconds per call on a loaded machine (``a @ b`` of
    39,000 numbers measured 21 ms, this 0.02 ms, with the 2 cores shared by other jobs)."""
    return float(np.einsum("i,i->", a, b))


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
    # objective and duality gap as QP.objective / QP.duality_gap, with BLAS-free dots
    Pz = qp.P @ z
    zPz, qz = _dot(z, Pz), _dot(qp.q, z)
    obj = 0.5 * zPz + qz + qp.constant
    gap = zPz + qz
    if qp.n_eq and dual_eq is not None:
        gap += _dot(qp.b_eq, dual_eq)
    if qp.n_ineq and dual_ineq is not None:
        gap += _dot(qp.b_ineq, dual_ineq)
    fin_u, fin_l = np.isfinite(ub), np.isfinite(lb)
    gap = abs(gap + _dot(ub[fin_u], np.maximum(sb[fin_u], 0.0)) + _dot(lb[fin_l], np.minimum(sb[fin_l], 0.0)))
    scale_b = 1.0 + max(float(np.max(np.abs(qp.b_eq), initial=0.0)) if qp.n_eq else 0.0,
                        float(np.max(np.abs(qp.b_ineq), initial=0.0)) if qp.n_ineq else 0.0)
    rel = (primal / scale_b, dual_res / (1.0 + float(np.max(np.abs(qp.q), initial=0.0))),
           gap / (1.0 + abs(obj)))
    return Certificate(primal_residual=primal, dual_residual=dual_res, duality_gap=gap, objective=obj,
                       dual_bounds=sb, ok=all(r <= tol for r in rel), relative=rel)


# --------------------------------------------------------------------------------------
# linear algebra: the weighted graph Laplacians of the link QP
# --------------------------------------------------------------------------------------


def _upper_pattern(rows: np.ndarray, cols: np.ndarray, n: int):
    """The CSC pattern of the upper triangle of the symmetric entries (rows, cols): each entry's slot.

    Returns (slot of every entry, indices, indptr, nnz); entries below the diagonal go to
    their mirror image.
    """
    r = np.minimum(rows, cols).astype(np.int64)
    c = np.maximum(rows, cols).astype(np.int64)
    key = c * n + r
    ukey, slot = np.unique(key, return_inverse=True)
    indices = (ukey % n).astype(np.int32)
    indptr = np.searchsorted(ukey // n, np.arange(n + 1)).astype(np.int32)
    return slot, indices, indptr, ukey.size


class _Link:
    """The link QP's operators on whole arrays: x = [z; y; s] (s the budget row's slack).

    Equality rows: conservation ``unit (in - out) - y = b`` at every row node, and the
    budget as ``a'y + s = b_ineq`` (s >= 0) when there is one, or as ``a'y = b_ineq``
    without a slack when it is pinned (``N.pinned``: the gamma = 0 tie-break's face, where
    sum y stays at its minimum). The hub has no row.
    """

    def __init__(self, N: _Net) -> None:
        self.N = N
        nr, ne, ny = N.nr, N.ne, N.yrow.size
        self.has_w = N.a is not None
        self.pinned = self.has_w and N.pinned
        self.ne, self.ny, self.nr = ne, ny, nr
        self.n = ne + ny + (1 if (self.has_w and not self.pinned) else 0)
        self.m = nr + (1 if self.has_w else 0)
        self.tr = np.where(N.tr >= 0, N.tr, nr)  # the hub as index nr (price 0)
        self.inner = np.flatnonzero(N.tr >= 0)
        self.ub = np.full(self.n, np.inf)
        self.ub[ne:ne + ny] = N.cap
        # the edges' upper bounds (the fit domain's): an edge on a face is at 0, free (in the
        # Laplacian) or saturated, its flow fixed at the bound (``sat`` of the polish)
        self.ue = np.full(ne, np.inf) if N.ue is None else N.ue
        self.has_ue = N.ue is not None
        self.ub[:ne] = self.ue
        self.fu = np.isfinite(self.ub)
        self.pd = np.zeros(self.n)
        self.pd[:ne] = N.p
        self.c = np.zeros(self.n)
        self.c[:ne] = N.qe
        self.c[ne:ne + ny] = N.qy
        self.b = np.append(N.b, N.b_ineq) if self.has_w else N.b.astype(float)
        self._pattern = None
        self._by_tail = None
        # A and A' as CSR matrices: one sparse product each instead of gathers and bincounts
        cols = np.arange(ne)
        r = [N.hr, N.tr[self.inner], N.yrow]
        c = [cols, cols[self.inner], ne + np.arange(ny)]
        v = [np.full(ne, N.unit), np.full(self.inner.size, -N.unit), -np.ones(ny)]
        if self.has_w:
            slack = 0 if self.pinned else 1
            r += [np.full(ny + slack, nr)]
            c += [np.append(ne + np.arange(ny), [self.n - 1] * slack)]
            v += [np.append(N.a, [1.0] * slack)]
        A = sp.csr_matrix((np.concatenate(v), (np.concatenate(r), np.concatenate(c))), shape=(self.m, self.n))
        self._A, self._AT = A, A.T.tocsr()

    def edges_by_tail(self) -> np.ndarray:
        """The edges ordered by tail row, the hub's (row nr) last (found once, from A's CSR rows)."""
        if self._by_tail is None:
            A = self._A
            row_of = np.repeat(np.arange(self.m), np.diff(A.indptr))
            out = (A.data < 0.0) & (A.indices < self.ne) & (row_of < self.nr)  # an edge leaving its row
            self._by_tail = np.concatenate([A.indices[out], np.flatnonzero(self.N.tr < 0)]).astype(np.int64)
        return self._by_tail

    def pattern(self):
        """The normal matrix's upper-triangle pattern: edges, the diagonal, the budget border (found once)."""
        if self._pattern is None:
            N = self.N
            rows = [N.hr[self.inner], np.arange(self.m)]
            cols = [N.tr[self.inner], np.arange(self.m)]
            if self.has_w:
                rows.append(N.yrow)
                cols.append(np.full(self.ny, self.nr))
            self._pattern = _upper_pattern(np.concatenate(rows), np.concatenate(cols), self.m)
        return self._pattern

    def A(self, x: np.ndarray) -> np.ndarray:
        return self._A @ x

    def AT(self, lam: np.ndarray) -> np.ndarray:
        return self._AT @ lam

    def normal(self, dinv: np.ndarray, reg: float) -> sp.csc_matrix:
        """Upper triangle of ``A diag(dinv) A' + reg I``: a weighted graph Laplacian grounded at the hub."""
        N, nr = self.N, self.nr
        we = N.unit ** 2 * dinv[:self.ne]
        wy = dinv[self.ne:self.ne + self.ny]
        diag = np.full(self.m, reg)
        diag[:nr] += np.bincount(N.hr, weights=we, minlength=nr) + np.bincount(self.tr, weights=we, minlength=nr + 1)[:nr]
        diag[:nr] += np.bincount(N.yrow, weights=wy, minlength=nr)
        vals = [-we[self.inner], diag]
        if self.has_w:
            diag[nr] += _dot(N.a ** 2, wy) + (0.0 if self.pinned else dinv[-1])
            vals.append(-N.a * wy)
        slot, indices, indptr, nnz = self.pattern()
        data = np.bincount(slot, weights=np.concatenate(vals), minlength=nnz)
        return sp.csc_matrix((data, indices, indptr), shape=(self.m, self.m))


# --------------------------------------------------------------------------------------
# the interior point (Mehrotra predictor-corrector, normal equations on the network)
# --------------------------------------------------------------------------------------


@dataclass
class _IPState:
    x: np.ndarray
    lam: np.ndarray
    zl: np.ndarray
    zu: np.ndarray


def _interior_point(L: _Link, polish, tol: float, max_iter: int = 100,
                    verbose: bool = False, reduced_cost_start: bool = False):
    """Primal-dual interior point on the link QP; ``polish(state)`` tried once the residuals are small.

    Every iteration factorises the normal matrix ``A D^-1 A'`` once (one numeric
    refactorisation of a Laplacian over the row nodes) and solves it twice (predictor and
    corrector). ``reduced_cost_start``: the bound multipliers start from the reduced costs
    of the starting point (the one-hub operator), else at one (the several-hub operator,
    whose scaling assumes them). Returns (state, iterations, the first certified polish or
    None).
    """
    N = L.N
    n, fu, ub = L.n, L.fu, L.ub
    # start (after Mehrotra): the least-norm flows of A x = b and least-squares prices,
    # from one solve with the unweighted Laplacian (the same pattern, so the symbolic
    # analysis is shared), flows floored at 1/sqrt(|E|) and arrivals kept inside (0.1, 0.9)
    # cap; multipliers one. 21 instead of 26 iterations on Chicago regional, 17 instead of
    # 24 on the 40k grid, than starting from uniform flows.
    fac = SPDFactor()
    reg = 1e-13 * (1.0 + float(np.median(N.unit ** 2 / N.p))) if L.ne else 1e-13
    if not fac.factor(L.normal(np.ones(n), reg)):
        return _IPState(np.ones(n), np.zeros(L.m), np.ones(n), np.zeros(n)), 0, None
    x = np.maximum(L.AT(fac.solve(L.b)), 1.0 / max(1.0, np.sqrt(L.ne)))
    x[L.ne:L.ne + L.ny] = np.clip(x[L.ne:L.ne + L.ny], 0.1 * N.cap, 0.9 * N.cap)
    eb = np.flatnonzero(fu[:L.ne])  # edges with an upper bound (the fit domain's): inside too
    if eb.size:
        # below 0.9 ub only, not lifted to 0.1 ub as the arrivals are: the fit domain's bounds
        # are far above most optimal flows, and lifting the start there cost Chicago regional's
        # bounded solve 27-30 iterations instead of 22-24 (0.28-0.29 s instead of 0.21-0.23 s)
        x[eb] = np.minimum(x[eb], 0.9 * ub[eb])
    lam = fac.solve(L.A(L.c))
    if reduced_cost_start:
        # bound multipliers from the start's reduced costs r (zl - zu = r), shifted by one
        # (Mehrotra's start, without his complementarity shift, which measured no better):
        # 4-8 fewer iterations than multipliers one on Chicago regional and the 40k grid
        # (benchmarks/bench_network_ablation.py, docs/network_solver.md)
        r = L.pd * x + L.c - L.AT(lam)
        zl = np.maximum(r, 0.0) + 1.0
        zu = np.where(fu, np.maximum(-r, 0.0) + 1.0, 0.0)
    else:
        zl = np.ones(n)
        zu = np.where(fu, 1.0, 0.0)
    bn = 1.0 + float(np.abs(L.b).max(initial=0.0))
    cn = 1.0 + float(np.abs(L.c).max(initial=0.0))
    # the upper bounds' slacks and multipliers only where there are upper bounds (the
    # arrivals: 1,790 of 39,006 variables on Chicago regional), not as full-length arrays
    ib = np.flatnonzero(fu)
    ub_b = ub[ib]
    below_ub = np.nextafter(ub_b, -np.inf)
    nc = n + ib.size
    it = 0
    found = None
    best = []  # the best merit max(primal, dual, mu) up to each iteration
    for it in range(1, max_iter + 1):
        su_b, zu_b = ub_b - x[ib], zu[ib]
        rp = L.A(x) - L.b
        rd = L.pd * x + L.c - L.AT(lam) - zl + zu
        mu = (_dot(x, zl) + _dot(su_b, zu_b)) / nc
        pres, dres = float(np.abs(rp).max(initial=0.0)) / bn, float(np.abs(rd).max(initial=0.0)) / cn
        if verbose:
            print(f"  ipm {it}: primal {pres:.1e} dual {dres:.1e} mu {mu:.1e}")
        if not np.isfinite(mu + pres + dres):
            break
        if max(pres, dres, mu / cn) <= POLISH_AT:
            found = polish(_IPState(x, lam, zl, zu))
            if found is not None:
                break
        if max(pres, dres, mu / cn) <= 1e-14:
            break  # converged as far as it goes; the best polish is returned
        best.append(min(max(pres, dres, mu / cn), best[-1] if best else np.inf))
        if it > STALL_ITERATIONS and best[-1] >= 0.1 * best[-1 - STALL_ITERATIONS]:
            break  # no tenfold progress in STALL_ITERATIONS: infeasible (or hopeless); the caller hands it on
        d = L.pd + zl / x
        d[ib] += zu_b / su_b
        dinv = 1.0 / d
        if not fac.factor(L.normal(dinv, reg)):
            break

        def step(rcl: np.ndarray, rcu_b: np.ndarray):
            rho = -rd - rcl / x
            rho[ib] += rcu_b / su_b
            dlam = fac.solve(-rp - L.A(dinv * rho))
            dx = dinv * (rho + L.AT(dlam))
            dzl = (-rcl - zl * dx) / x
            dzu_b = (-rcu_b + zu_b * dx[ib]) / su_b
            return dx, dlam, dzl, dzu_b

        def lengths(dx, dzl, dzu_b):
            dx_b = dx[ib]
            return (min(_max_step(x, dx), _max_step(su_b, -dx_b)),
                    min(_max_step(zl, dzl), _max_step(zu_b, dzu_b)))

        # predictor (affine scaling), then Mehrotra's corrector with the centring sigma
        dx, dlam, dzl, dzu_b = step(x * zl, su_b * zu_b)
        ap, ad = lengths(dx, dzl, dzu_b)
        mu_aff = (_dot(x + ap * dx, zl + ad * dzl) + _dot(su_b - ap * dx[ib], zu_b + ad * dzu_b)) / nc
        sigma = min(1.0, (mu_aff / mu) ** 3) if mu > 0 else 0.0
        dx, dlam, dzl, dzu_b = step(x * zl + dx * dzl - sigma * mu, su_b * zu_b - dx[ib] * dzu_b - sigma * mu)
        ap, ad = lengths(dx, dzl, dzu_b)
        ap, ad = min(1.0, STEP_TO_BOUNDARY * ap), min(1.0, STEP_TO_BOUNDARY * ad)
        if verbose:
            print(f"    steps primal {ap:.2f} dual {ad:.2f} sigma {sigma:.1e}")
        x = x + ap * dx
        lam = lam + ad * dlam
        zl = zl + ad * dzl
        zu = zu.copy()
        zu[ib] += ad * dzu_b
        x = np.maximum(x, 1e-300)
        if ib.size:  # (a step to within round-off of an upper bound: its slack kept above 0)
            x[ib] = np.minimum(x[ib], below_ub)
    return _IPState(x, lam, zl, zu), it, found


def _max_step(v: np.ndarray, dv: np.ndarray) -> float:
    """The largest a in [0, 1] with ``v + a dv >= 0`` (v >= 0): one division and one reduction,
    ``1 / max(-dv / v)``, instead of masks over the whole array."""
    with np.errstate(divide="ignore", invalid="ignore"):
        m = float(np.min(dv / v, initial=0.0))
    if m != m:  # (0 / 0: a v at zero that does not move) the masked form
        with np.errstate(divide="ignore", invalid="ignore"):
            return min(1.0, float(np.min(np.where(dv < 0, -v / dv, np.inf), initial=np.inf)))
    return 1.0 if m >= -1.0 else -1.0 / m


#: An edge is on the interior point's face where its flow exceeds FACE_RATIO times its
#: bound multiplier. The flows are in units of ``unit`` (1e-3..1e-1 on Chicago regional),
#: the multipliers in the objective's (10..1,000), so "slack below multiplier" (ratio 1)
#: mixes scales: at the first polish on Chicago regional it left out many of the optimum's
#: used edges (those with small flows), for the active-set steps to add. Fewer polish steps
#: and iterations with 1e-4 on Chicago regional and the 40k grid
#: (benchmarks/bench_network_ablation.py, docs/network_solver.md).
FACE_RATIO = 1e-4
#: The interior point stops where its merit (the largest of its relative residuals and mu)
#: has not fallen tenfold in this many iterations: an infeasible problem (the fit domain's
#: bounds leaving the trucks no room) wandered to max_iter, 100 iterations (11 s on the 200k
#: grid), while a feasible one falls by orders of magnitude in any such window (20-30
#: iterations in all on the measured problems).
STALL_ITERATIONS = 25
#: A neighbour's (or the bush's) edge flow counts as used on the face from this share of the
#: largest: an exact polish leaves flows of round-off size (u / p of 1e-16) on edges whose
#: reduced cost is 0 to round-off, half of the used edges of the unbounded Chicago regional
#: optimum, and as active edges of another problem's face (the bounded one's) they carried
#: circulations of 8,000 trucks/h in both directions.
FACE_FLOW_EPS = 1e-9
POLISH_AT = 1e-6          # try the exact polish once the interior point's relative residuals are below this
STEP_TO_BOUNDARY = 0.99
POLISH_HOPELESS = 0.1     # a polish whose first face has a larger relative primal residual is given up
GROUND_BELOW = 1e-5       # the undetermined nodes priced by road only below this relative primal residual
POLISH_STEPS = 8          # primal-dual active-set steps of one polish


# --------------------------------------------------------------------------------------
# the exact polish: one face of the QP, as a grounded Laplacian
# --------------------------------------------------------------------------------------


def _face_solve(L: _Link, act: np.ndarray, state: np.ndarray, binding: bool, w: float,
                pi_prev: np.ndarray | None = None, sat: np.ndarray | None = None):
    """The exact optimum of one face: the prices pi (rows), the free arrivals and w.

    On the face, the edges in ``act`` carry ``z = (unit (pi_head - pi_tail) - q) / p``
    (of any sign), arrivals with ``state`` 0 / 2 sit at 0 / cap, free ones (``state`` 1)
    have zero reduced cost, ``pi_v = -q_v - a_v w``, and a binding budget holds with
    equality. Free arrivals are therefore known prices (Dirichlet nodes) given w; with a
    binding budget they are merged into one node whose potential is ``-a w`` (a = +-1), so
    the system stays a symmetric positive definite Laplacian, grounded at the hub, over
    the nodes the active edges tie to the hub or to a free arrival. Nodes they do not tie
    get the cheapest price by road (:func:`_ground`).

    Edges in ``sat`` (the fit domain's bounds) carry their upper bound: known flows, on the
    right-hand side, and no tie between their ends (their price difference is only bounded
    below). Nodes the face leaves undetermined keep their price in ``pi_prev`` if given, else
    get the cheapest by road. Returns (pi, w, undetermined rows) or None if the system is
    singular.
    """
    N = L.N
    nr, hub = N.nr, N.nr
    s = float(N.a[0]) if (L.has_w and N.a.size) else 1.0
    free = state == 1
    fy = N.yrow[free]
    e = np.flatnonzero(act)
    t, h = L.tr[e], N.hr[e]

    def tied(to: int) -> np.ndarray:
        # the nodes the active edges tie to the hub, free arrivals tied to node ``to``
        # (the hub: Dirichlet nodes; nr + 1: the merged node, itself an unknown)
        G = sp.coo_matrix((np.ones(e.size + fy.size), (np.concatenate([t, np.full(fy.size, to)]),
                                                        np.concatenate([h, fy]))), shape=(nr + 2, nr + 2)).tocsr()
        comp = sp.csgraph.connected_components(G, directed=False)[1]
        return comp == comp[hub], comp

    merged = bool(binding and fy.size)
    if merged:
        det, comp = tied(nr + 1)
        # the merged node fixes w only through a road to the hub; without one, this step
        # keeps w and takes the free arrivals' prices as known
        merged = bool(det[nr + 1])
    if not merged:
        det, comp = tied(hub)
    det = det[:nr + 1]
    off = np.zeros(nr + 1)  # known part of each node's price
    off[fy] = -N.qy[free] - (0.0 if merged else s * w)
    y_fixed = np.where(state == 2, N.cap, 0.0)
    # what each row must pass on whatever the prices: b, the arrivals at cap, and the saturated
    # edges' flows (out - in); the right-hand side's known part, and the floating components' balance
    passed = np.zeros(nr + 1)
    passed[:nr] = N.b + np.bincount(N.yrow, weights=y_fixed, minlength=nr)
    if sat is not None and sat.any():
        es = np.flatnonzero(sat)
        fixed = N.unit * L.ue[es]
        passed += np.bincount(L.tr[es], weights=fixed, minlength=nr + 1) - np.bincount(N.hr[es], weights=fixed,
                                                                                      minlength=nr + 1)
    anchor, lab = _floating(L, sat, det, comp[:nr + 1], passed)
    tied_rows = det
    if anchor.size:  # each floating component's prices relative to one of its nodes, shifted below
        det = det | (lab >= 0)
        off[anchor] = 0.0 if pi_prev is None else pi_prev[anchor]
    unk = det.copy()
    unk[hub] = False
    unk[fy] = False
    unk[anchor] = False
    idx = np.full(nr + 1, -1, dtype=np.int64)
    nu = int(unk.sum())
    idx[unk] = np.arange(nu)
    n = nu + (1 if merged else 0)
    if merged:
        idx[fy] = nu
    g = N.unit ** 2 / N.p[e]
    kappa = N.unit * N.qe[e] / N.p[e] - g * (off[h] - off[t])  # flow = (g (x_h - x_t) - kappa) / unit
    rhs_node = passed + np.bincount(h, weights=kappa, minlength=nr + 1) - np.bincount(t, weights=kappa,
                                                                                       minlength=nr + 1)
    it_, ih = idx[t], idx[h]
    both = (it_ >= 0) & (ih >= 0) & (it_ != ih)
    diag = np.zeros(n)
    diag += np.bincount(it_[it_ >= 0], weights=g[it_ >= 0], minlength=n)
    diag += np.bincount(ih[ih >= 0], weights=g[ih >= 0], minlength=n)
    # an edge inside the merged node adds nothing (its two ends move together)
    inside = (it_ >= 0) & (it_ == ih)
    diag -= 2.0 * np.bincount(it_[inside], weights=g[inside], minlength=n)
    sel = idx >= 0
    rhs = np.bincount(idx[sel], weights=rhs_node[sel], minlength=n)
    if merged:
        rhs[nu] += N.b_ineq / s - float(y_fixed.sum())
    if n:
        rows = np.concatenate([it_[both], np.arange(n)])
        cols = np.concatenate([ih[both], np.arange(n)])
        slot, indices, indptr, nnz = _upper_pattern(rows, cols, n)
        vals = np.concatenate([-g[both], diag])
        M = sp.csc_matrix((np.bincount(slot, weights=vals, minlength=nnz), indices, indptr), shape=(n, n))
        fac = SPDFactor()
        if not fac.factor(M):
            return None
        sol = fac.solve(rhs)
        # one step of iterative refinement: the weights span many orders of magnitude
        full = M + sp.triu(M, k=1).T
        sol += fac.solve(rhs - full @ sol)
        if not np.all(np.isfinite(sol)):
            return None
    else:
        sol = np.zeros(0)
    phi = off.copy()
    phi[sel] += sol[idx[sel]]
    w_new = -s * float(sol[nu]) if merged else (w if binding else 0.0)
    if anchor.size:
        phi = _shift_floating(L, phi, lab, tied_rows, act, sat, state, s * w_new, keep=pi_prev is not None)
    pi = phi[:nr]
    und = ~det[:nr]
    if und.any():
        if pi_prev is not None:
            pi[und] = pi_prev[und]
        else:
            pi = _ground(L, pi, det[:nr])
    return pi, w_new, und


def _floating(L: _Link, sat: np.ndarray | None, det: np.ndarray, comp: np.ndarray,
              passed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The components of a face that saturated edges feed but no active edge ties to the hub.

    Their flows are fixed (what the saturated edges bring must leave by their active edges and
    arrivals), their prices only up to a constant: each gets an anchor node, whose price is
    given, and :func:`_shift_floating` then moves the constant into the range the component's
    other edges and arrivals allow. Only components whose fixed flows balance (``passed``, per
    row and the hub: the rows' b, arrivals at cap, saturated edges out and in): in one that
    does not, the face is wrong, and its nodes stay undetermined as without bounds (an anchor
    would take the imbalance and the shift would hide it from the next step). Returns (the
    anchors, each row's component index or -1).
    """
    lab = np.full(det.size, -1, dtype=np.int64)
    if sat is None or not sat.any():
        return np.zeros(0, dtype=np.int64), lab
    es = np.flatnonzero(sat)
    ends = np.concatenate([L.N.hr[es], L.tr[es]])
    ends = ends[~det[ends]]
    if ends.size == 0:
        return np.zeros(0, dtype=np.int64), lab
    labels, first = np.unique(comp[ends], return_index=True)
    pos = np.searchsorted(labels, comp)
    inside = (pos < labels.size) & (labels[np.minimum(pos, labels.size - 1)] == comp) & ~det
    k = labels.size
    bal = np.bincount(pos[inside], weights=passed[inside], minlength=k)
    size = np.bincount(pos[inside], weights=np.abs(passed[inside]), minlength=k)
    ok = np.abs(bal) <= 1e-9 * (1.0 + size)
    keep = inside & ok[np.minimum(pos, k - 1)]
    new = np.cumsum(ok) - 1  # the balanced components, renumbered
    lab[keep] = new[pos[keep]]
    return ends[first][ok], lab


def _shift_floating(L: _Link, phi: np.ndarray, lab: np.ndarray, tied_rows: np.ndarray, act: np.ndarray,
                    sat: np.ndarray, state: np.ndarray, sw: float, keep: bool) -> np.ndarray:
    """``phi`` (rows and the hub) with each floating component's prices (``lab``) shifted by one
    constant so that its boundary with the nodes tied to the hub (``tied_rows``, their prices
    final) holds: an idle edge in or out no reduced cost below 0, a
    saturated one its bound's, an arrival at cap or at 0 its reduced cost's sign (``sw`` the
    budget's ``s w``). With ``keep`` (the anchors priced as before, the undetermined nodes
    keeping their earlier prices) the shift in that range closest to 0; else the highest: the
    cheapest road into the component, as :func:`_ground` then prices the undetermined nodes
    (from these among others; lower prices here made their idle edges into tied nodes carry
    flow on Chicago regional), the lowest where no bound is above. The range's middle where
    it is empty (a wrong face, which the next polish step changes)."""
    N = L.N
    k = int(lab.max()) + 1
    lo, hi = np.full(k, -np.inf), np.full(k, np.inf)
    t, h = L.tr, N.hr
    u = N.unit * (phi[h] - phi[t]) - N.qe  # (+ unit c for a head inside, - unit c for a tail inside)
    over = N.p * L.ue - u  # (inf where an edge has no bound; only read on saturated edges)
    idle = ~act & ~sat
    lt, lh = lab[t], lab[h]
    into, out = (lh >= 0) & tied_rows[t], (lt >= 0) & tied_rows[h]
    np.minimum.at(hi, lh[into & idle], -u[into & idle] / N.unit)
    np.maximum.at(lo, lh[into & sat], over[into & sat] / N.unit)
    np.maximum.at(lo, lt[out & idle], u[out & idle] / N.unit)
    np.minimum.at(hi, lt[out & sat], -over[out & sat] / N.unit)
    ly = lab[N.yrow]
    r = N.qy + phi[N.yrow] + sw
    full, empty = (ly >= 0) & (state == 2), (ly >= 0) & (state == 0)
    np.minimum.at(hi, ly[full], -r[full])
    np.maximum.at(lo, ly[empty], -r[empty])
    inside_range = np.clip(0.0, lo, hi) if keep else np.where(np.isfinite(hi), hi, lo)
    with np.errstate(invalid="ignore"):  # (-inf + inf where a component has no bound at all: 0 below)
        c = np.where(lo <= hi, inside_range, 0.5 * (lo + hi))
    c[~np.isfinite(c)] = 0.0
    out_phi = phi.copy()
    inside = lab >= 0
    out_phi[inside] += c[lab[inside]]
    return out_phi


def _point(L: _Link, pi: np.ndarray, w: float, state: np.ndarray):
    """The exact flows of prices pi, the arrivals of the face (free ones from conservation)."""
    N = L.N
    pe = np.append(pi, 0.0)
    u = N.unit * (pe[N.hr] - pe[L.tr]) - N.qe
    z = np.maximum(u, 0.0) / N.p
    if L.has_ue:  # an edge that wants more than its bound carries the bound
        z = np.minimum(z, L.ue)
    y = np.where(state == 2, N.cap, 0.0)
    free = state == 1
    if free.any():
        net_in = N.unit * (np.bincount(N.hr, weights=z, minlength=N.nr + 1)[:N.nr]
                           - np.bincount(L.tr, weights=z, minlength=N.nr + 1)[:N.nr]) - N.b
        y[free] = net_in[N.yrow[free]]  # (each row has at most one arrival)
    return u, z, y


def _duals(L: _Link, pi: np.ndarray, w: float) -> tuple[np.ndarray, np.ndarray | None]:
    """The QP's ``(dual_eq, dual_ineq)`` of prices pi and the budget's multiplier w: ``-pi`` on
    the conservation rows, w on the budget row (an inequality, or the last equality row
    when it is pinned)."""
    if not L.has_w:
        return -pi, None
    if L.pinned:
        return np.append(-pi, w), None
    return -pi, np.array([w])


def _polish(L: _Link, qp: QP, act: np.ndarray, state: np.ndarray, binding: bool, w: float, tol: float,
            pi0: np.ndarray | None = None, verbose: bool = False, give_up: bool = True,
            sat: np.ndarray | None = None):
    """Primal-dual active-set steps from a guess of the optimal face until the certificate passes.

    Each step solves one face (:func:`_face_solve`) and moves to the face its prices and
    arrivals point to: edges with ``u >= 0`` active (derivative one at the kink, so that
    a node priced by its cheapest road is tied to the network), arrivals freed where their
    reduced cost has the wrong sign, clipped where they leave [0, cap], the budget binding
    while its multiplier is positive (a pinned one always, its multiplier of either sign);
    with edge upper bounds, edges with ``u >= p ub`` saturated (``sat``: at their bound, off
    the Laplacian). Returns (certificate, pi, w, z, y, steps) of the first certified point, or the best
    one. Nodes a face leaves undetermined keep their
    price from the step before (from ``pi0`` at first: the interior point's); if the
    certificate fails there with the face's flows nearly passing (relative primal
    residual below :data:`GROUND_BELOW`), they are priced by road
    (:func:`_ground`) instead. With ``give_up`` (a polish from the interior point, which
    can try again from its next iterate), a polish whose first face is far off (relative
    primal residual above :data:`POLISH_HOPELESS`) or whose step makes it worse stops there;
    from a neighbour's face (the alternative is a whole interior point) it goes on.
    """
    N = L.N
    has_w = L.has_w
    s = float(N.a[0]) if (has_w and N.a.size) else 1.0
    qscale = 1e-12 * (1.0 + float(np.abs(N.qe).max(initial=0.0)))
    best = None
    seen = set()
    pi = pi0
    last = np.inf  # the previous step's best relative primal residual
    for k in range(1, POLISH_STEPS + 1):
        grounded = pi is None  # then the face solve priced them by road already
        primal = np.inf
        out = _face_solve(L, act, state, binding, w, pi, sat)
        if out is None:
            break
        pi, w_f, und = out
        w_c = (w_f if L.pinned else max(w_f, 0.0)) if has_w else 0.0
        cert = None  # (set by the first attempt; the second reads it)
        for attempt in (0, 1):
            if attempt and (grounded or not und.any() or cert.relative[0] > GROUND_BELOW):
                # (priced by road only where the face's flows nearly pass: then the prices
                # of the nodes no active edge reaches are what fails; a face further off is
                # the next step's to fix, and the Dijkstra pass costs as much as a face)
                break
            if attempt:  # the undetermined nodes priced by road instead
                pi = _ground(L, pi, ~und)
            u, z, y = _point(L, pi, w_f, state)
            y_c = np.clip(y, 0.0, N.cap)
            cert = certificate(qp, np.concatenate([z, y_c]), *_duals(L, pi, w_c), tol=tol)
            if verbose:
                print(f"  polish {k}{' (ground)' if attempt else ''}: {cert.relative}")
            if best is None or max(cert.relative) < max(best[0].relative):
                best = (cert, pi, w_c, z, y_c, k)
            primal = min(primal, cert.relative[0])
            if cert.ok:
                break
        if cert.ok or (k >= 3 and cert.relative[0] > 1e-3):
            break  # certified, or diverging: active-set steps converge only close to the face
        if give_up and primal > (POLISH_HOPELESS if k == 1 else last):
            # far from the face, or a step that made it worse: on the measured problems no
            # such polish was certified later (docs/network_solver.md), so the interior
            # point's next iterate is the cheaper try
            break
        last = primal
        r = N.qy + pi[N.yrow] + (s * w_f if has_w else 0.0)
        free = state == 1
        new = state.copy()
        new[free & (y < 0.0)] = 0
        new[free & (y > N.cap)] = 2
        new[(state == 0) & (r < 0.0)] = 1
        new[(state == 2) & (r > 0.0)] = 1
        new_binding = binding
        if has_w and not L.pinned:
            if binding and w_f < 0.0:
                new_binding = False
            elif not binding and s * float(y_c.sum()) > N.b_ineq + 1e-12 * (1.0 + abs(N.b_ineq)):
                new_binding = True
        new_act = u >= -qscale
        new_sat = None
        if L.has_ue:  # an edge whose prices ask for more than its bound: saturated
            new_sat = u >= N.p * L.ue
            new_act &= ~new_sat
        key = (new_act.tobytes(), new.tobytes(), new_binding, b"" if new_sat is None else new_sat.tobytes())
        if key in seen:
            break  # cycling
        seen.add(key)
        act, state, binding, w, sat = new_act, new, new_binding, w_f, new_sat
    if best is not None:
        best = best[:5] + (k,)
    return best


def _ground(L: _Link, pi: np.ndarray, det: np.ndarray) -> np.ndarray:
    """Prices of the nodes the active edges do not tie to the hub or to a free arrival.

    ``det`` marks the rows whose price the face determines. Elsewhere the polish system
    fixes no price (only its tiny regularisation does); those nodes get the cheapest price
    by road from the determined ones (a shortest-path pass with the zero-flow costs
    q_e / unit), which keeps their inactive edges' reduced costs >= 0.
    """
    N = L.N
    nr = N.nr
    if det.all():
        return pi
    pe = np.append(pi, 0.0)
    known = np.append(det, True)
    base = float(pe[known].min())
    # a super-source (index nr + 1, the last row) to every determined node at its price,
    # then the roads into the undetermined nodes (the others keep their price), taken in
    # the tail order :meth:`_Link.edges_by_tail` keeps, so that the CSR matrix is built
    # without a sort; parallel roads stay separate entries (Dijkstra takes the cheapest)
    src = nr + 1
    e = L.edges_by_tail()
    e = e[~det[N.hr[e]]]
    kn = np.flatnonzero(known)
    rows = np.concatenate([L.tr[e], np.full(kn.size, src)])
    cols = np.concatenate([N.hr[e], kn])
    vals = np.concatenate([np.maximum(N.qe[e], 0.0) / N.unit, pe[kn] - base])
    indptr = np.zeros(nr + 3, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=nr + 2), out=indptr[1:])
    H = sp.csr_matrix((vals, cols, indptr), shape=(nr + 2, nr + 2))
    d = sp.csgraph.dijkstra(H, directed=True, indices=src)
    out = pi.copy()
    und = ~det
    fin = np.isfinite(d[:nr])
    out[und & fin] = d[:nr][und & fin] + base
    big = float(np.max(np.abs(pe), initial=0.0)) + 1.0 + float(np.maximum(N.qe, 0.0).max(initial=0.0)) / N.unit
    out[und & ~fin] = big  # no road from a priced node: dear enough that nothing flows out
    return out


def _face_of_hint(L: _Link, edge_hint: np.ndarray, layout_edges: np.ndarray):
    """The face a neighbouring solution's edge flows point to: its used edges and arrival states."""
    return _face_of_flows(L, np.asarray(edge_hint, dtype=float)[layout_edges] / L.N.unit)


def _face_of_flows(L: _Link, z: np.ndarray):
    """The face of edge flows ``z`` (the layout's unit): the used edges, the arrivals' states
    (from conservation: 0 at 0, 2 at cap, 1 between), whether the budget binds, and the edges
    at their upper bound (None without edge bounds; those are not among the used ones)."""
    N = L.N
    act = z > FACE_FLOW_EPS * float(z.max(initial=0.0))
    sat = None
    if L.has_ue:  # (a neighbour's flow above the bound: saturated here)
        fin = np.isfinite(L.ue)
        ue = np.where(fin, L.ue, 0.0)
        sat = fin & (z >= ue - 1e-9 * (1.0 + ue))
        act &= ~sat
    net_in = N.unit * (np.bincount(N.hr, weights=z, minlength=N.nr + 1)[:N.nr]
                       - np.bincount(L.tr, weights=z, minlength=N.nr + 1)[:N.nr]) - N.b
    y = net_in[N.yrow]
    tiny = 1e-9 * (1.0 + N.cap)
    state = np.where(y <= tiny, 0, np.where(y >= N.cap - tiny, 2, 1)).astype(np.int8)
    binding = False
    if L.has_w:
        s = float(N.a[0]) if N.a.size else 1.0
        binding = bool(s * float(np.clip(y, 0.0, N.cap).sum()) >= N.b_ineq - 1e-9 * (1.0 + abs(N.b_ineq)))
    return act, state, binding, sat


def _face_of_interior(L: _Link, st: _IPState):
    """The face an interior point approaches: a variable is at a bound where its slack is below its
    multiplier (an edge where its flow is below :data:`FACE_RATIO` times it; at its upper
    bound where its slack is, ``sat``, None without edge bounds)."""
    N = L.N
    ne, ny = L.ne, L.ny
    x, zl, zu = st.x, st.zl, st.zu
    act = x[:ne] > FACE_RATIO * zl[:ne]
    sat = None
    if L.has_ue:
        sat = L.ue - x[:ne] < FACE_RATIO * zu[:ne]
        act &= ~sat
    y, zly, zuy = x[ne:ne + ny], zl[ne:ne + ny], zu[ne:ne + ny]
    state = np.where(y < zly, 0, np.where(N.cap - y < zuy, 2, 1)).astype(np.int8)
    binding = bool(L.pinned or (L.has_w and x[-1] < zl[-1]))
    w = -float(st.lam[N.nr]) if L.has_w else 0.0
    return act, state, binding, w, sat


def solve_network(problem: DeliveryProblem, *, edge_hint: np.ndarray | None = None, tol: float = CERTIFICATE_TOL,
                  verbose: bool = False, warm_start: bool | None = None) -> QPSolution:
    """Solve the link QP of ``problem`` (gamma > 0) by the network solver.

    Parameters
    ----------
    edge_hint
        Edge flows (veh/h, all edges) of a neighbouring solution (a sweep): the exact
        polish is tried first on the face they point to, and the interior point runs only
        if that is not certified.
    tol
        The relative tolerance of the certificate (:data:`CERTIFICATE_TOL`).
    verbose
        Print the iterations.
    warm_start
        Without an edge hint (a cold solve), whether to polish first from the face of
        approximate flows by bush equilibration (:mod:`._warm_flows`), the interior
        point running only if that is not certified: None up to :data:`WARM_MAX_EDGES`
        edge variables, True at any size, False never; where its compiled kernels were not
        built at install, never. One-hub problems without edge bounds only.

    Returns
    -------
    QPSolution
        ``solver="network"``; status "optimal" if the certificate passes, else "inaccurate";
        residuals and gap from :func:`certificate`; ``dual_eq`` (= -pi), ``dual_ineq``
        (the budget row) and ``dual_bounds``.
    """
    if isinstance(problem.layout, HubLinkLayout):  # (no sweep hint: the interior point from its start)
        return _solve_hubs(problem, tol, verbose)
    t0 = time.perf_counter()
    N = _network_of(problem)
    qp = problem.qp
    L = _Link(N)
    setup = time.perf_counter() - t0
    if L.has_ue:
        short = _hub_cut(L)
        if short is not None:  # (no solve: the cut around the hub proves it)
            return _infeasible(short, 0, setup, time.perf_counter() - t0 - setup)
    best = None
    how = [f"edge bounds on {int(np.isfinite(L.ue).sum())} edges"] if L.has_ue else []
    if edge_hint is not None and np.asarray(edge_hint).dtype != bool and L.n:
        act, state, binding, sat = _face_of_hint(L, edge_hint, problem.layout.edges)
        # (with edge bounds the hint may be the unbounded optimum, whose face, its broken
        # bounds saturated, was far from the bounded one's on Chicago regional: given up at once)
        best = _polish(L, qp, act, state, binding, 0.0, tol, None, verbose, give_up=L.has_ue, sat=sat)
        if best is not None:
            how.append(f"polish from the neighbour's face: {best[5]} steps")
    elif edge_hint is None and L.n and not L.has_ue and (_warm_start_pays(L.ne) if warm_start is None
                                                         else warm_start and _warm_kernel() is not None):
        best, what = _polish_from_warm_flows(L, qp, tol, verbose)
        how += what
    ipm_iters = 0
    if best is None or not best[0].ok:
        best, ipm_iters, what = _cold(L, qp, best, tol, verbose)
        how += what
    sol = _solution(L, qp, best, ipm_iters, how, setup, time.perf_counter() - t0 - setup, tol)
    if sol.status != "optimal" and L.has_ue:
        short = _max_flow_short(L)
        if short is not None:  # (proved infeasible: no other solver needed)
            return _infeasible(short, sol.iterations, sol.setup_seconds, sol.solve_seconds)
    return sol


def _infeasible(why: str, iterations: int, setup_s: float, solve_s: float) -> QPSolution:
    """The network solver's answer for a problem it proved infeasible (``why``: the proof)."""
    return QPSolution(solver=NETWORK_SOLVER, status="infeasible", z=None, objective=None,
                      primal_residual=float("inf"), dual_residual=None, duality_gap=None, iterations=iterations,
                      setup_seconds=setup_s, solve_seconds=solve_s, backend_status=why)


def _hub_cut(L: _Link) -> str | None:
    """Why the edges' upper bounds leave the trucks no room, if the cut around the hub shows it.

    Every truck leaves the hub by one of its edges, so their bounds summed (times the unit)
    must reach the trucks the rows need: the rows' demand (``b``) plus, under a budget row
    that asks for at least ``y_min`` arrivals (``-sum y <= -y_min``), those (max-flow
    min-cut over the cut around the hub). None where it is no proof (the problem may still
    be infeasible elsewhere: the interior point stalls, :data:`STALL_ITERATIONS`).
    """
    N = L.N
    out = N.tr < 0
    room = N.unit * float(L.ue[out].sum())
    need = _trucks_needed(L)
    if not room < need * (1.0 - 1e-9) - 1e-12:
        return None
    return (f"the fit domain's bounds on the hub's {int(out.sum())} road edges let at most {room:.6g} trucks/h "
            f"leave it, and the plan needs {need:.6g} (the cut around the hub)")


def _trucks_needed(L: _Link) -> float:
    """Trucks/h every feasible point delivers: the rows' demand (``b``) plus, under a budget
    row that asks for at least ``y_min`` arrivals (``-sum y <= -y_min``), those."""
    N = L.N
    need = float(np.sum(N.b))
    if L.has_w and not L.pinned and N.a.size and np.all(N.a < 0):
        need += -N.b_ineq
    return need


#: The integer scale of :func:`_max_flow_short`'s capacities: the trucks needed are this many units.
MAX_FLOW_UNITS = 1e6


def _max_flow_short(L: _Link) -> str | None:
    """Why the edges' upper bounds leave the trucks no room, if a maximum flow proves it.

    The trucks go from the hub along the edges (capacity: their bound) to the rows, each
    taking at most its demand plus its arrival's cap; if the largest such flow is below
    :func:`_trucks_needed`, no point is feasible (max-flow min-cut). scipy's
    ``maximum_flow`` takes integer capacities: rounded up (times :data:`MAX_FLOW_UNITS` per
    needed truck), the largest flow found is at least the true one, so below the need it is a
    proof. For the bottlenecks :func:`_hub_cut` does not see (a road further in); run only
    where the solve was not certified. None where it proves nothing.
    """
    N = L.N
    need = _trucks_needed(L)
    if not need > 0.0 or np.any(N.b < 0.0):  # (a row that supplies trucks: no single source, no proof here)
        return None
    src, sink = N.nr, N.nr + 1
    take = N.b + np.bincount(N.yrow, weights=N.cap, minlength=N.nr)  # what each row can take in
    rows = np.flatnonzero(take > 0.0)
    cap = np.concatenate([N.unit * L.ue, take[rows]])
    tail = np.concatenate([L.tr, rows])  # (the hub is row nr: the source)
    head = np.concatenate([N.hr, np.full(rows.size, sink)])
    flow = _max_flow(N.nr + 2, tail, head, cap, src, sink, need)
    if not flow < need * (1.0 - 1e-6):
        return None
    return (f"the fit domain's bounds on the roads let at most {flow:.4g} trucks/h reach the destinations, and the "
            f"plan needs {need:.6g} (a maximum flow from the hub)")


def _max_flow(n: int, tail: np.ndarray, head: np.ndarray, cap: np.ndarray, source: int, sink: int,
              need: float) -> float:
    """An upper bound on the largest flow from ``source`` to ``sink`` (capacities ``cap``, inf for
    none): scipy's ``maximum_flow`` on the capacities in units of ``need`` / :data:`MAX_FLOW_UNITS`,
    rounded up (so that the flow it finds is at least the true one)."""
    scale = MAX_FLOW_UNITS / need
    big = np.iinfo(np.int32).max // 4
    fin = np.isfinite(cap)
    c = np.where(fin, np.where(fin, cap, 0.0) * scale, big)
    c = np.minimum(np.ceil(c), big).astype(np.int32)
    keep = (c > 0) & (tail != head)
    G = sp.csr_matrix((c[keep], (tail[keep], head[keep])), shape=(n, n), dtype=np.int32)
    return sp.csgraph.maximum_flow(G, source, sink).flow_value / scale


def _hubs_max_flow_short(problem: DeliveryProblem) -> str | None:
    """:func:`_max_flow_short` for several hubs: why the edges' bounds and the hubs' truck fleets
    leave no room, if a maximum flow proves it.

    A super-source feeds every hub (capacity: its truck fleet), the trucks go along the edges
    (their bounds) to the destinations (each at most its parcels / m); they must carry what no
    drone may: a destination's whole demand without a drone edge (or without drones), else the
    share ``1 - pi_v`` its payload limit leaves (the budget's minimum is not counted, so this
    proves less than it could). None where it proves nothing.
    """
    lay = problem.layout
    sc = problem.scenario
    net, ops = sc.network, sc.ops
    ne = lay.edges.size
    cap_v = sc.demand_parcels_h / sc.parcels_per_truck
    # the nodes trucks reach (heads of the edges with a variable; without drones the layout has
    # no arrival variables, the rows take the demand) that have parcels, hubs aside
    reach = np.zeros(net.n_nodes, dtype=bool)
    reach[net.head[lay.edges]] = True
    reach[ops.hubs.node] = False
    dest = np.flatnonzero(reach & (cap_v > 0.0))
    served = np.zeros(net.n_nodes, dtype=bool)
    if problem.drones:
        served[ops.drone_edges.node[lay.drone_edge_ids]] = True
    forced = np.where(served[dest], (1.0 - ops.payload_share[dest]) * cap_v[dest], cap_v[dest])
    need = float(forced.sum())
    if not need > 0.0:
        return None
    n = net.n_nodes
    src, sink = n, n + 1
    hubs = np.asarray(lay.hubs_with_t)
    tail = np.concatenate([np.full(hubs.size, src), net.tail[lay.edges], dest])
    head = np.concatenate([ops.hubs.node[hubs], net.head[lay.edges], np.full(dest.size, sink)])
    cap = np.concatenate([ops.hubs.truck_fleet_trucks_h[hubs], problem.qp.ub_full[:ne] * lay.x_unit_veh_h,
                          cap_v[dest]])
    flow = _max_flow(n + 2, tail, head, cap, src, sink, need)
    if not flow < need * (1.0 - 1e-6):
        return None
    return (f"the fit domain's bounds on the roads and the hubs' truck fleets let at most {flow:.4g} trucks/h reach "
            f"the destinations, and the plan needs {need:.6g} by truck (a maximum flow from the hubs)")


#: A cold one-hub solve starts from the bush flows of :mod:`._warm_flows` up to WARM_MAX_EDGES
#: edge variables: on the 1M grid the polish from the bush's face was not certified
#: (docs/network_solver.md). Its kernels are compiled at install, so a new process loads them
#: in about a millisecond (a JIT's start, Numba's, had cost 0.3-0.4 s, more than the warm
#: start saves on Chicago regional).
WARM_MAX_EDGES = 250_000
_WARM_MODULE = "bimodal.strategies._warm_flows"


def _warm_start_pays(ne: int) -> bool:
    """Whether a cold solve of ``ne`` edge variables tries the warm start (see :data:`WARM_MAX_EDGES`)."""
    return ne <= WARM_MAX_EDGES and _warm_kernel() is not None


@functools.cache
def _warm_kernel():
    """The warm start's module (:mod:`._warm_flows`) where its compiled kernels were built, else None."""
    try:
        # (by name: ``from . import`` would make this module import its package, which imports it)
        return importlib.import_module(_WARM_MODULE)
    except ImportError:  # (the kernels not built at install, no C compiler: the plain cold solve)
        return None


def _polish_from_warm_flows(L: _Link, qp: QP, tol: float, verbose: bool):
    """The exact polish from the face of the bush flows (:func:`._warm_flows.warm_flows`).

    Returns (the polished point or None, what was done); the caller runs the interior point
    if it is not certified.
    """
    W = _warm_kernel().warm_flows(L.N)
    if W is None:
        return None, []
    act, state, binding, _ = _face_of_flows(L, W.z)  # (no edge bounds here)
    binding = binding or bool(L.has_w and W.w > 0.0)  # (the bush meets a binding budget to round-off)
    best = _polish(L, qp, act, state, binding, W.w, tol, None, verbose, give_up=False)
    steps = best[5] if best is not None else 0
    return best, [f"warm start: {W.passes} passes, polish: {steps} steps"]


def _cold(L: _Link, qp: QP, best, tol: float, verbose: bool):
    """The interior point from its start, with the exact polish tried on the way (a cold solve).

    ``best`` is a polished point found before (a neighbour's face) or None. Returns (the
    certified or else best polished point or None, interior-point iterations, what was done).
    """
    N = L.N
    if L.n == 0:
        z = np.zeros(0)
        cert = certificate(qp, z, np.zeros(qp.n_eq), np.zeros(qp.n_ineq) if qp.n_ineq else None, tol=tol)
        return (cert, np.zeros(N.nr), 0.0, z, z, 0), 0, []
    tried = []

    def polish(st: _IPState):
        act, state, binding, w, sat = _face_of_interior(L, st)
        out = _polish(L, qp, act, state, binding, w, tol, st.lam[:N.nr].copy(), verbose, sat=sat)
        if out is not None:
            tried.append(out)
        return out if (out is not None and out[0].ok) else None

    _, ipm_iters, found = _interior_point(L, polish, tol, verbose=verbose, reduced_cost_start=True)
    cands = ([found] if found is not None else []) + tried + ([best] if best is not None else [])
    if not cands:
        return best, ipm_iters, []
    best = min(cands, key=lambda c: (not c[0].ok, max(c[0].relative)))
    return best, ipm_iters, [f"interior point: {ipm_iters} iterations, polish: {sum(c[5] for c in tried)} steps"]


def _solution(L: _Link, qp: QP, best, ipm_iters: int, how: list[str], setup: float, solve_s: float,
              tol: float) -> QPSolution:
    """The QPSolution of a polished point ``best`` (or of the failure, if None) of ``qp``."""
    N = L.N
    if best is None:
        # nothing certified and no polished point: report the failure with the empty duals
        z = np.zeros(qp.n)
        cert = certificate(qp, z, np.zeros(qp.n_eq), np.zeros(qp.n_ineq) if qp.n_ineq else None, tol=tol)
        best = (cert, np.zeros(N.nr), 0.0, z[:N.ne], z[N.ne:], 0)
    cert, pi, w, z, y, steps = best
    dual_eq, dual_ineq = _duals(L, pi, w)
    return QPSolution(solver=NETWORK_SOLVER, status="optimal" if cert.ok else "inaccurate",
                      z=np.concatenate([z, y]), objective=cert.objective,
                      primal_residual=cert.primal_residual, dual_residual=cert.dual_residual,
                      duality_gap=cert.duality_gap, iterations=ipm_iters + steps, setup_seconds=setup,
                      solve_seconds=solve_s, dual_eq=dual_eq, dual_ineq=dual_ineq,
                      dual_bounds=cert.dual_bounds,
                      backend_status=f"certificate {'passed' if cert.ok else 'failed'} "
                                     f"(relative {cert.relative[0]:.1e}, {cert.relative[1]:.1e}, "
                                     f"{cert.relative[2]:.1e}); " + "; ".join(how))


def solve_link_qp(qp: QP, ne: int, unit: float, n_conservation: int, *, what: str = "a link QP",
                  tol: float = CERTIFICATE_TOL, verbose: bool = False) -> QPSolution | None:
    """Solve a one-hub link-form QP given as a QP alone (no problem), by the network solver.

    The QP of a face of the link form, say (:func:`~bimodal.solvers.restrict_qp` of a link
    QP: the gamma = 0 tie-break's): its network is read from its rows
    (:func:`_network_of_qp`), then solved cold as :func:`solve_network` solves a problem
    (the interior point, the exact polish), and certified against ``qp`` itself.

    Parameters
    ----------
    qp
        ``z = [edge flows / unit; arrivals]``; equality rows: ``n_conservation`` conservation
        rows ``unit (in - out) - y = b`` (each edge column +unit at its head's row, -unit at
        its tail's unless the tail is the hub, which has no row; each arrival -1 in one
        row), then at most one pinned budget row ``a'y = b`` (``a = +-1``); at most one
        inequality row, the budget ``a'y <= b``, and not with a pinned one. P diagonal, > 0
        on the edges and 0 on the arrivals; bounds ``0 <= z``, ``y <= cap`` finite, the
        edges' upper bounds (the fit domain's) > 0 or none.
    ne
        The number of edge columns (the first ones).
    unit
        The edge columns' unit.
    n_conservation
        The number of conservation rows (the first equality rows).
    what
        What is solved, for ``backend_status``.
    tol
        The relative tolerance of the certificate (:data:`CERTIFICATE_TOL`).
    verbose
        Print the iterations.

    Returns
    -------
    QPSolution or None
        As :func:`solve_network`'s (``dual_eq`` ends with the pinned budget's multiplier
        when there is one); None if ``qp`` is not of that form.
    """
    t0 = time.perf_counter()
    N = _network_of_qp(qp, ne, unit, n_conservation)
    if N is None:
        return None
    L = _Link(N)
    setup = time.perf_counter() - t0
    best, ipm_iters, how = _cold(L, qp, None, tol, verbose)
    return _solution(L, qp, best, ipm_iters, [what] + how, setup, time.perf_counter() - t0 - setup, tol)


def _network_of_qp(qp: QP, ne: int, unit: float, n_conservation: int) -> _Net | None:
    """The network of a one-hub link QP from its rows and columns (see :func:`solve_link_qp`), or
    None where the QP is not of that form."""
    nc, ny = n_conservation, qp.n - ne
    n_budget = qp.n_eq - nc + qp.n_ineq
    if (ne < 0 or ny < 0 or nc < 0 or nc > qp.n_eq or n_budget > 1 or qp.has_cones
            or np.any(qp.lb_full != 0.0) or np.any(qp.ub_full[:ne] <= 0.0)
            or not np.all(np.isfinite(qp.ub_full[ne:]))):
        return None
    P = qp.P.tocoo()
    d = qp.P.diagonal()
    if np.any((P.row != P.col) & (P.data != 0.0)) or np.any(d[:ne] <= 0.0) or np.any(d[ne:] != 0.0):
        return None
    C = qp.A_eq[:nc].tocoo() if nc else sp.coo_matrix((0, qp.n))
    C.sum_duplicates()
    C.eliminate_zeros()
    col, row, val = C.col, C.row, C.data
    e, y = col < ne, col >= ne
    head, tail = e & (val == unit), e & (val == -unit)
    hr = np.full(ne, -1, dtype=np.int64)
    tr = np.full(ne, -1, dtype=np.int64)
    hr[col[head]] = row[head]
    tr[col[tail]] = row[tail]
    yrow = np.full(ny, -1, dtype=np.int64)
    yrow[col[y] - ne] = row[y]
    ok = (np.all(head | tail | y) and np.all(val[y] == -1.0)
          and np.array_equal(np.bincount(col[head], minlength=ne), np.ones(ne, dtype=np.int64))
          and np.all(np.bincount(col[tail], minlength=ne) <= 1)
          and np.array_equal(np.bincount(col[y] - ne, minlength=ny), np.ones(ny, dtype=np.int64))
          and np.all(np.bincount(yrow, minlength=nc) <= 1))  # (at most one arrival per row)
    if not ok:
        return None
    a, b_w, pinned = None, 0.0, False
    if n_budget:
        pinned = qp.n_eq > nc
        B, rhs = (qp.A_eq[nc:], qp.b_eq[nc:]) if pinned else (qp.A_ineq, qp.b_ineq)
        row_b = np.asarray(B.toarray()).ravel()
        a, b_w = row_b[ne:], float(rhs[0])
        if a.size == 0 or np.any(row_b[:ne] != 0.0) or not (np.all(a == 1.0) or np.all(a == -1.0)):
            return None
    return _Net(ne=ne, nr=nc, tr=tr, hr=hr, p=d[:ne].copy(), qe=np.asarray(qp.q[:ne]), yrow=yrow,
                qy=np.asarray(qp.q[ne:]), cap=np.asarray(qp.ub_full[ne:]),
                b=np.asarray(qp.b_eq[:nc]) if nc else np.zeros(0), unit=float(unit), a=a, b_ineq=b_w, pinned=pinned,
                ue=_edge_bounds(qp.ub_full[:ne]))


# --------------------------------------------------------------------------------------
# several hubs (SPEC section 8): a super-source, drone edges and the limit rows
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _HubNet:
    """What :func:`_interior_point` reads of a several-hub problem's network (as ``_Net``)."""

    unit: float
    p: np.ndarray       # P_ee of the edges (> 0)
    cap: np.ndarray     # upper bounds of the bounded block (x[ne:ne + ny])


class _HubLink:
    """The several-hub link QP's operators on whole arrays (:class:`~bimodal.layouts.hubs.HubLinkLayout`).

    Its z is ``[x_E / unit; t_H; y_V; a_D]``: a single-commodity flow from a super-source
    that has no row (its edge into hub h is t_h), truck arrivals, drone parcels. All rows
    become equalities ``A x = b`` over ``x = [z; s]`` with a slack ``s >= 0`` for every
    payload, drone-fleet and budget row. The columns are reordered so that the edges come
    first, then every variable with a finite upper bound (t_h under a truck fleet, y_v,
    a_hv), then the rest (``perm``): the order :func:`_interior_point` expects. The
    variables other than the edges are measured in the edges' unit (``x = z / unit``
    there) and every row is divided by its largest coefficient, so that the conservation,
    demand and limit rows all read in shares of the total truck rate, and the objective is
    divided by its largest linear coefficient (unscaled, the budget's dollars and the
    arrivals' trucks/h put the start, whose multipliers are 1, far from the central path).

    The normal matrix ``A D^-1 A'``: over the conservation rows the edges' weighted graph
    Laplacian, grounded at the super-source by the t_h (hub rows' diagonal), the arrivals
    joining each node's row to its demand row, and the drone edges joining a demand row to
    its payload, fleet and budget rows: the fleet and budget rows are the few dense rows and
    columns (the fill-reducing ordering puts them last). Its pattern is found once, from
    every column's pairs of rows, and its values are one ``bincount`` per iteration.
    """

    def __init__(self, qp: QP, ne: int, unit: float) -> None:
        nz, ni = qp.n, qp.n_ineq
        self.nz, self.n_eq, self.n_ineq = nz, qp.n_eq, ni
        self.col = np.where(np.arange(nz) < ne, 1.0, unit)  # z = col * x
        ub_z = qp.ub_full / self.col
        bounded = np.flatnonzero(np.isfinite(ub_z[ne:])) + ne
        free = np.flatnonzero(~np.isfinite(ub_z[ne:])) + ne
        self.perm = np.concatenate([np.arange(ne), bounded, free, nz + np.arange(ni)])
        self.ne, self.ny = ne, bounded.size
        self.n = nz + ni
        self.m = qp.n_eq + ni
        Az = sp.vstack([M for M in (qp.A_eq, qp.A_ineq) if M is not None], format="csr") @ sp.diags(self.col)
        big = np.maximum.reduceat(np.abs(Az.data), Az.indptr[:-1]) if Az.nnz else np.zeros(0)
        self.row = 1.0 / np.where(np.diff(Az.indptr) > 0, big, 1.0)  # (reduceat of an empty row: masked)
        slack = sp.vstack([sp.csr_matrix((qp.n_eq, ni)), sp.identity(ni, format="csr")])
        A = sp.hstack([sp.diags(self.row) @ Az, slack], format="csc")[:, self.perm]
        A.sort_indices()
        self._A, self._AT = A.tocsr(), A.T.tocsr()
        self.b = self.row * np.concatenate([qp.b_eq if qp.n_eq else np.zeros(0), qp.b_ineq if ni else np.zeros(0)])
        # the objective in units of its largest linear coefficient (the start's multipliers are 1)
        self.obj = 1.0 / max(float(np.abs(qp.q * self.col).max(initial=0.0)), 1e-300)
        self.c = np.append(qp.q * self.col * self.obj, np.zeros(ni))[self.perm]
        self.pd = np.append(qp.P.diagonal() * self.col ** 2 * self.obj, np.zeros(ni))[self.perm]
        self.ub = np.append(ub_z, np.full(ni, np.inf))[self.perm]
        self.fu = np.isfinite(self.ub)
        self.N = _HubNet(unit=unit * float(self.row[0]) if self.m else 1.0, p=self.pd[:ne].copy(),
                         cap=self.ub[ne:ne + self.ny].copy())
        # the normal matrix's pattern: every pair of rows that a column joins (columns grouped
        # by their number of entries: 2 for an edge, up to 4 for a drone edge)
        counts = np.diff(A.indptr)
        rows, cols, prod, var = [np.arange(self.m)], [np.arange(self.m)], [np.zeros(self.m)], [np.zeros(self.m, int)]
        for k in np.unique(counts[counts > 0]):
            js = np.flatnonzero(counts == k)
            at = A.indptr[js][:, None] + np.arange(k)
            R, V = A.indices[at], A.data[at]
            ia, ib = np.triu_indices(k)
            rows.append(R[:, ia].ravel())
            cols.append(R[:, ib].ravel())
            prod.append((V[:, ia] * V[:, ib]).ravel())
            var.append(np.repeat(js, ia.size))
        self._slot, self._indices, self._indptr, self._nnz = _upper_pattern(
            np.concatenate(rows), np.concatenate(cols), self.m)
        self.diag_slot = self._slot[:self.m]
        self._prod = np.concatenate(prod)
        self._var = np.concatenate(var)

    def A(self, x: np.ndarray) -> np.ndarray:
        return self._A @ x

    def AT(self, lam: np.ndarray) -> np.ndarray:
        return self._AT @ lam

    def normal(self, dinv: np.ndarray, reg: float) -> sp.csc_matrix:
        """Upper triangle of ``A diag(dinv) A' + reg I`` (the same pattern whatever ``dinv``)."""
        data = np.bincount(self._slot, weights=self._prod * dinv[self._var], minlength=self._nnz)
        data[self.diag_slot] += reg
        return sp.csc_matrix((data, self._indices, self._indptr), shape=(self.m, self.m))

    def to_z(self, x: np.ndarray) -> np.ndarray:
        """z (the QP's order and units) of x (this operator's order and units, slacks last)."""
        out = np.empty(self.n)
        out[self.perm] = x
        return out[:self.nz] * self.col

    def duals(self, nu: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The QP's ``dual_eq`` and ``dual_ineq`` of this operator's row prices ``nu``."""
        d = nu * self.row / self.obj
        return (d[:self.n_eq] if self.n_eq else None), (d[self.n_eq:] if self.n_ineq else None)


#: Steps of iterative refinement of one face solve, and the face KKT matrix's regularisation
#: (relative to the objective's scale, 1 after :class:`_HubLink`'s scaling).
HUB_REFINE_STEPS = 12
HUB_FACE_REG = 1e-10
#: The regularisations tried in turn, as multiples of HUB_FACE_REG's, before SuperLU: where
#: QDLDL meets a zero pivot at the first (round-off: entries from 1e-10 to 1e15), 100 times it.
#: With the fit domain's bounds on Chicago regional's several-hub operation every face at
#: 1e-10 went to SuperLU (0.39-0.51 s a face against QDLDL's tens of milliseconds); the
#: refinement's proximal steps take the larger regularisation back out.
HUB_FACE_REG_RETRY = (1.0, 100.0)


class _FaceKKT:
    """The KKT matrix of a face, ``[[D, A'], [A, -dd I]]``, factorised as quasi-definite.

    ``D`` is ``P_jj + dp`` on the face's free variables and a large number on the fixed ones
    (:data:`HUB_FIXED_DIAG`: their column then nearly drops out of the factorisation; their
    values are reset to the bound after every step), so the pattern is the same on every face: QDLDL (the
    ``network`` extra) orders and analyses it once and refactorises the numbers; without it
    SuperLU (partial pivoting) factorises each face. Quasi-definite, the matrix has an
    LDL' factorisation in any symmetric order whatever the conditioning, which the normal
    matrix of a face with linear free variables (their weights 1 / dp) would not keep.
    """

    def __init__(self, H: _HubLink) -> None:
        self.H = H
        self._solver = None
        try:
            import qdldl
        except ImportError:  # pragma: no cover - depends on the extra
            qdldl = None
        self._qdldl = qdldl
        self._lu = None
        self._retry = 0  # the first of HUB_FACE_REG_RETRY to try: where a face needed a larger one, the next faces start there

    def factor(self, free: np.ndarray, reg: float) -> bool:
        """Factorise the face's matrix: ``P_jj + r`` on the free variables (``free``), a huge number
        on the fixed ones, ``-r`` on the rows, r = ``reg`` times each of
        :data:`HUB_FACE_REG_RETRY` in turn where QDLDL meets a zero pivot, then SuperLU at ``reg``."""
        H = self.H
        big = 1e14 * (1.0 + float(H.pd.max(initial=0.0)))
        self._lu = None

        def matrix(r: float):
            return sp.bmat([[sp.diags(np.where(free, H.pd + r, big)), H._AT], [None, sp.diags(np.full(H.m, -r))]],
                           format="csc")

        K = None
        for i in range(self._retry, len(HUB_FACE_REG_RETRY)) if self._qdldl is not None else ():
            K = matrix(reg * HUB_FACE_REG_RETRY[i])
            try:
                if self._solver is None:
                    self._solver = self._qdldl.Solver(K, upper=True)
                else:
                    self._solver.update(K, upper=True)
                self._retry = i
                return True
            except Exception:  # noqa: BLE001 - a zero pivot: the next regularisation, then SuperLU below
                self._solver = None
        import scipy.sparse.linalg as spla

        K = matrix(reg)
        full = (K + sp.triu(K, k=1).T).tocsc()
        try:
            self._lu = spla.splu(full)
        except RuntimeError:
            return False
        return True

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        return self._lu.solve(rhs) if self._lu is not None else self._solver.solve(rhs)


def _hub_face_solve(H: _HubLink, kkt: _FaceKKT, free: np.ndarray, at_ub: np.ndarray, x0: np.ndarray,
                    nu0: np.ndarray):
    """The exact optimum of one face: free variables and the row prices ``nu``.

    The face's KKT system ``[diag(pd_F), A_F'; A_F, 0] [x_F; nu] = [-c_F; b - A x_fixed]``
    is solved by iterative refinement with its slightly regularised quasi-definite matrix
    (:class:`_FaceKKT`) as the approximate inverse, from the interior point's values: a
    proximal-point iteration, exact where the face determines a value and keeping the start
    where it does not (a row no free variable touches keeps its price). Returns (x, nu) or
    None.
    """
    reg = HUB_FACE_REG * (1.0 + float(np.median(H.pd[:H.ne])) if H.ne else 1.0)
    if not kkt.factor(free, reg):
        return None
    fixed_x = np.where(at_ub, H.ub, 0.0)
    x = np.where(free, x0, fixed_x)
    nu = nu0.copy()
    bscale = 1.0 + float(np.abs(H.b).max(initial=0.0))
    cscale = 1.0 + float(np.abs(H.c).max(initial=0.0))
    last, prev = np.inf, (x, nu)
    n = H.n
    for _ in range(HUB_REFINE_STEPS):
        r1 = np.where(free, -(H.c + H.pd * x + H.AT(nu)), 0.0)
        r2 = H.b - H.A(x)
        res = max(float(np.abs(r1).max(initial=0.0)) / cscale, float(np.abs(r2).max(initial=0.0)) / bscale)
        if res >= last:
            x, nu = prev  # (a nearly singular face: the step made it worse)
            break
        if res <= 1e-15:
            break
        last, prev = res, (x, nu)
        step = kkt.solve(np.concatenate([r1, r2]))
        x = np.where(free, x + step[:n], fixed_x)
        nu = nu + step[n:]
        if not np.all(np.isfinite(nu)):
            return None
    return x, nu


def _hub_polish(H: _HubLink, qp: QP, st: _IPState, tol: float, verbose: bool = False):
    """Primal-dual active-set steps from the face an interior point approaches until certified.

    A variable is at a bound where its slack is below its multiplier; each step solves that
    face exactly (:func:`_hub_face_solve`) and moves to the face its point and reduced costs
    point to (a variable at a bound whose reduced cost has the wrong sign is freed, a free
    one that leaves its bounds is fixed there). Returns (certificate, x, nu, steps) of the
    first certified point, or of the best one; None if no face could be solved.
    """
    x0, nu = st.x, -st.lam
    at_lb = x0 < st.zl
    at_ub = H.fu & ~at_lb & (H.ub - x0 < st.zu)
    quad = H.pd > 0
    gtol = 1e-12 * (1.0 + float(np.abs(H.c).max(initial=0.0)))
    # the interior point's own point on that face first: far enough in (nearly linear
    # problems, small gamma, whose faces are nearly singular) it may pass as it is
    x = np.where(at_lb, 0.0, np.where(at_ub, H.ub, np.clip(x0, 0.0, H.ub)))
    cert = certificate(qp, H.to_z(x), *H.duals(nu), tol=tol)
    if cert.ok and _hub_violation(H, x) <= tol:
        return cert, x, nu, 0
    kkt = _FaceKKT(H)
    best, seen = None, set()
    for k in range(1, POLISH_STEPS + 1):
        free = ~at_lb & ~at_ub
        out = _hub_face_solve(H, kkt, free, at_ub, x0, nu)
        if out is None:
            break
        x, nu = out
        z = H.to_z(x)
        cert = certificate(qp, z, *H.duals(nu), tol=tol)
        if cert.ok and _hub_violation(H, x) > tol:
            # the certificate scales all rows by the largest right-hand side (a loose budget's,
            # say): every row and bound is held to its own scale here
            cert = dataclasses.replace(cert, ok=False)
        if verbose:
            print(f"  hub polish {k}: {cert.relative}")
        if best is None or max(cert.relative) < max(best[0].relative):
            best = (cert, x, nu, k)
        if cert.ok or (k >= 3 and cert.relative[0] > 1e-3):
            break  # certified, or diverging
        g = H.pd * x + H.c + H.AT(nu)  # reduced costs
        new_lb = (at_lb & ~np.where(quad, g <= gtol, g < -gtol)) | (free & (x < 0.0))
        new_ub = H.fu & ~new_lb & ((at_ub & ~(g > gtol)) | (free & (x > H.ub)))
        key = (new_lb.tobytes(), new_ub.tobytes())
        if key in seen:
            break  # cycling
        seen.add(key)
        at_lb, at_ub, x0 = new_lb, new_ub, x
    return best


def _hub_violation(H: _HubLink, x: np.ndarray) -> float:
    """Largest violation of a row or bound, each relative to ``1 +`` its own right-hand side or bound."""
    rows = np.abs(H.A(x) - H.b) / (1.0 + np.abs(H.b))
    lo = np.maximum(-x, 0.0)
    up = np.where(H.fu, np.maximum(x - H.ub, 0.0) / (1.0 + np.abs(np.where(H.fu, H.ub, 0.0))), 0.0)
    return max(float(rows.max(initial=0.0)), float(lo.max(initial=0.0)), float(up.max(initial=0.0)))


def _solve_hubs(problem: DeliveryProblem, tol: float, verbose: bool) -> QPSolution:
    """Solve a several-hub link QP (gamma > 0) by the interior point and the exact polish of
    :class:`_HubLink` (a one-hub one too, which ``benchmarks/bench_fit_domain_network.py``
    times as the peer of the one-hub operator)."""
    t0 = time.perf_counter()
    qp = problem.qp
    lay = problem.layout
    H = _HubLink(qp, lay.edges.size, lay.x_unit_veh_h)
    what = "several hubs" if isinstance(lay, HubLinkLayout) else "edge bounds (the several-hub operator)"
    setup = time.perf_counter() - t0
    tried = []

    def polish(st: _IPState):
        out = _hub_polish(H, qp, st, tol, verbose)
        if out is not None:
            tried.append(out)
        return out if (out is not None and out[0].ok) else None

    with np.errstate(divide="ignore", invalid="ignore"):  # (an infeasible problem ends in inf / nan)
        st, ipm_iters, found = _interior_point(H, polish, tol, verbose=verbose)
    cands = ([found] if found is not None else []) + tried
    if cands:
        cert, x, nu, _ = min(cands, key=lambda c: (not c[0].ok, max(c[0].relative)))
        steps = sum(c[3] for c in tried)
    else:  # no face solved: the interior point's own point, which the certificate judges
        x, nu, steps = np.clip(st.x, 0.0, H.ub), -st.lam, 0
        cert = certificate(qp, H.to_z(x), *H.duals(nu), tol=tol)
    dual_eq, dual_ineq = H.duals(nu)
    if dual_ineq is not None and np.any(dual_ineq < 0.0):
        # round-off below zero on rows that do not bind (a limit's value is >= 0): cut, and
        # the certificate taken again on what is reported
        dual_ineq = np.maximum(dual_ineq, 0.0)
        ok = cert.ok
        cert = certificate(qp, H.to_z(x), dual_eq, dual_ineq, tol=tol)
        cert = dataclasses.replace(cert, ok=cert.ok and ok)
    solve_s = time.perf_counter() - t0 - setup
    if not cert.ok and isinstance(lay, HubLinkLayout):
        short = _hubs_max_flow_short(problem)
        if short is not None:  # (proved infeasible: no other solver needed)
            return _infeasible(short, ipm_iters + steps, setup, solve_s)
    return QPSolution(solver=NETWORK_SOLVER, status="optimal" if cert.ok else "inaccurate",
                      z=H.to_z(x), objective=cert.objective,
                      primal_residual=cert.primal_residual, dual_residual=cert.dual_residual,
                      duality_gap=cert.duality_gap, iterations=ipm_iters + steps, setup_seconds=setup,
                      solve_seconds=solve_s, dual_eq=dual_eq, dual_ineq=dual_ineq, dual_bounds=cert.dual_bounds,
                      backend_status=f"certificate {'passed' if cert.ok else 'failed'} "
                                     f"(relative {cert.relative[0]:.1e}, {cert.relative[1]:.1e}, "
                                     f"{cert.relative[2]:.1e}; each row and bound to its own scale "
                                     f"{_hub_violation(H, x):.1e}); {what}: interior point: {ipm_iters} "
                                     f"iterations, polish: {steps} steps")


def _handles_hubs(problem: DeliveryProblem) -> bool:
    """A several-hub link QP at gamma > 0 in the form :class:`_HubLink` takes: P diagonal and positive on the edges, every lower bound 0, the edges' upper bounds
    (the fit domain's) > 0 (the interior point starts strictly inside them)."""
    qp, ne = problem.qp, problem.layout.edges.size
    if problem.gamma <= 0.0 or qp.has_cones or np.any(qp.lb_full != 0.0) or np.any(qp.ub_full[:ne] <= 0.0):
        return False
    P = qp.P.tocoo()
    on_diag = P.row == P.col
    return bool(np.all(on_diag | (P.data == 0.0)) and np.all(P.diagonal()[:ne] > 0.0))
