"""Small QPs whose optima are known in closed form, for testing every solver backend.

Each ``ref_*`` function returns ``(qp, z_star, obj_star)``; the derivation of the optimum
is in its docstring. :data:`REFERENCE_PROBLEMS` lists them all (importable by other tests),
:func:`infeasible_qp` gives a problem with no feasible point and :func:`random_sparse_qp`
a seeded, feasible, strictly convex sparse QP with no known optimum (for cross-checks).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import scipy.sparse as sp

from bimodal.solvers import QP

Reference = tuple[QP, np.ndarray, float]

INF = np.inf


def ref_bound_active_1d() -> Reference:
    """min (z - 3)^2 = z^2 - 6z + 9, 0 <= z <= 1.

    The unconstrained minimiser 3 is above ub = 1, so z* = 1 and f* = (1 - 3)^2 = 4.
    As ``1/2 z'Pz + q'z + c``: P = 2, q = -6, c = 9.
    """
    qp = QP(P=sp.csc_matrix([[2.0]]), q=np.array([-6.0]), constant=9.0, lb=np.array([0.0]), ub=np.array([1.0]))
    return qp, np.array([1.0]), 4.0


def ref_equality_2d() -> Reference:
    """min z1^2 + 2 z2^2 - 2 z1 s.t. z1 + z2 = 2 (no bounds).

    KKT with multiplier y: 2 z1 - 2 + y = 0 and 4 z2 + y = 0, so z1 = 1 - y/2, z2 = -y/4;
    z1 + z2 = 1 - 3y/4 = 2 gives y = -4/3, z* = (5/3, 1/3), f* = 25/9 + 2/9 - 10/3 = -1/3.
    """
    P = sp.csc_matrix(np.diag([2.0, 4.0]))
    qp = QP(P=P, q=np.array([-2.0, 0.0]), A_eq=sp.csr_matrix([[1.0, 1.0]]), b_eq=np.array([2.0]))
    return qp, np.array([5.0 / 3.0, 1.0 / 3.0]), -1.0 / 3.0


def ref_lp_vertex() -> Reference:
    """LP (P = 0): min -z1 - 2 z2 s.t. z1 + z2 <= 4, z1 + 3 z2 <= 6, z >= 0.

    Vertices: (0,0) -> 0, (4,0) -> -4, (0,2) -> -4, and the intersection of the two rows
    (3,1) -> -5, the unique optimum (the objective's gradient lies strictly inside the
    cone of the two active rows' normals: (1,2) = 1/2 (1,1) + 1/2 (1,3)).
    """
    P = sp.csc_matrix((2, 2))
    A = sp.csr_matrix([[1.0, 1.0], [1.0, 3.0]])
    qp = QP(P=P, q=np.array([-1.0, -2.0]), A_ineq=A, b_ineq=np.array([4.0, 6.0]), lb=np.zeros(2))
    return qp, np.array([3.0, 1.0]), -5.0


def ref_active_inequality() -> Reference:
    """min 1/2 ||z - (2, 2)||^2 s.t. z1 + z2 <= 2, -1 <= z <= 5.

    Projection of (2, 2) onto the half-plane z1 + z2 <= 2: z* = (1, 1) (bounds inactive),
    f* = 1/2 (1 + 1) = 1. As data: P = I, q = -(2, 2), c = 4.
    """
    qp = QP(
        P=sp.identity(2, format="csc"),
        q=np.array([-2.0, -2.0]),
        constant=4.0,
        A_ineq=sp.csr_matrix([[1.0, 1.0]]),
        b_ineq=np.array([2.0]),
        lb=np.full(2, -1.0),
        ub=np.full(2, 5.0),
    )
    return qp, np.array([1.0, 1.0]), 1.0


def ref_degenerate_psd() -> Reference:
    """min 1/2 (z1 + z2)^2 - 2 z1 + z3 s.t. z1 - z2 = 0, 0 <= z3 <= 1 (P singular).

    P = [[1,1,0],[1,1,0],[0,0,0]] is PSD of rank 1. With z1 = z2 = t the objective is
    2 t^2 - 2 t + z3, minimised at t = 1/2 and z3 = 0 (lower bound): z* = (1/2, 1/2, 0),
    f* = 1/2 - 1 = -1/2. Unique: t is fixed by the strictly convex 2 t^2 - 2t, z3 by its
    positive cost.
    """
    P = sp.csc_matrix(np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 0.0]]))
    qp = QP(
        P=P,
        q=np.array([-2.0, 0.0, 1.0]),
        A_eq=sp.csr_matrix([[1.0, -1.0, 0.0]]),
        b_eq=np.array([0.0]),
        lb=np.array([-INF, -INF, 0.0]),
        ub=np.array([INF, INF, 1.0]),
    )
    return qp, np.array([0.5, 0.5, 0.0]), -0.5


def ref_fixed_variable() -> Reference:
    """min z1^2 + z2^2 + z1 z2 - 3 z2 with z1 fixed by lb = ub = 2, z2 >= 0.

    With z1 = 2: f = 4 + z2^2 + 2 z2 - 3 z2 = z2^2 - z2 + 4, minimised at z2 = 1/2,
    f* = 1/4 - 1/2 + 4 = 15/4. P = [[2,1],[1,2]], q = (0, -3).
    """
    P = sp.csc_matrix(np.array([[2.0, 1.0], [1.0, 2.0]]))
    qp = QP(P=P, q=np.array([0.0, -3.0]), lb=np.array([2.0, 0.0]), ub=np.array([2.0, INF]))
    return qp, np.array([2.0, 0.5]), 3.75


def ref_mixed() -> Reference:
    """Link-formulation-like: min sum_i (a_i/2) z_i^2 + c_i z_i s.t. z1 + z2 + z3 = 3,
    z >= 0, z3 <= 1/2, with a = (1, 2, 4), c = (1, 0, -3).

    KKT with multiplier y on the sum: z_i = (-c_i - y) / a_i where no bound is active.
    With z3 at its upper bound 1/2 and z1, z2 interior: z1 = -1 - y, z2 = -y/2 and
    z1 + z2 = 5/2 give y = -7/3, z1 = 4/3, z2 = 7/6 (both > 0). The bound is indeed active:
    unconstrained z3 would be (3 - y)/4 = 4/3 > 1/2, and its multiplier
    s3 = -(a3 z3 + c3 + y) = -(2 - 3 - 7/3) = 10/3 >= 0. See :data:`MIXED_DUALS`.
    """
    a = np.array([1.0, 2.0, 4.0])
    c = np.array([1.0, 0.0, -3.0])
    z = np.array([4.0 / 3.0, 7.0 / 6.0, 0.5])
    obj = float(0.5 * a @ z**2 + c @ z)
    qp = QP(
        P=sp.diags(a, format="csc"),
        q=c,
        A_eq=sp.csr_matrix(np.ones((1, 3))),
        b_eq=np.array([3.0]),
        lb=np.zeros(3),
        ub=np.array([INF, INF, 0.5]),
    )
    return qp, z, obj


def ref_unconstrained() -> Reference:
    """min 1/2 z'Pz + q'z with P = [[2, 1], [1, 2]], q = (-1, -1): no constraints at all.

    Stationarity P z = -q gives z* = (1/3, 1/3) and f* = 1/2 q'z* = -1/3.
    """
    P = sp.csc_matrix(np.array([[2.0, 1.0], [1.0, 2.0]]))
    qp = QP(P=P, q=np.array([-1.0, -1.0]))
    return qp, np.array([1.0, 1.0]) / 3.0, -1.0 / 3.0


#: Known multipliers of :func:`ref_mixed` in the qpsolvers sign convention.
MIXED_DUALS = {"dual_eq": np.array([-7.0 / 3.0]), "dual_bounds": np.array([0.0, 0.0, 10.0 / 3.0])}

#: name -> builder of (qp, z_star, obj_star)
REFERENCE_PROBLEMS: dict[str, Callable[[], Reference]] = {
    "bound_active_1d": ref_bound_active_1d,
    "equality_2d": ref_equality_2d,
    "lp_vertex": ref_lp_vertex,
    "active_inequality": ref_active_inequality,
    "degenerate_psd": ref_degenerate_psd,
    "fixed_variable": ref_fixed_variable,
    "mixed": ref_mixed,
    "unconstrained": ref_unconstrained,
}


def infeasible_qp() -> QP:
    """z1 + z2 >= 3 (as -z1 - z2 <= -3) with 0 <= z <= 1: infeasible by 1."""
    return QP(
        P=sp.identity(2, format="csc"),
        q=np.zeros(2),
        A_ineq=sp.csr_matrix([[-1.0, -1.0]]),
        b_ineq=np.array([-3.0]),
        lb=np.zeros(2),
        ub=np.ones(2),
    )


def unbounded_qp() -> QP:
    """LP min -z1 + z2 with z >= 0: unbounded below along z1."""
    return QP(P=sp.csc_matrix((2, 2)), q=np.array([-1.0, 1.0]), lb=np.zeros(2))


def random_sparse_qp(n: int = 2000, seed: int = 0) -> QP:
    """A seeded feasible, strictly convex sparse QP with equalities, inequalities and bounds.

    P = diag(d) + R'R with d in [0.1, 1] and R sparse (n/10 x n); constraints are built
    around a point z0 inside the bounds so that the problem is feasible, and q is random
    so that many bounds and some inequalities are active at the optimum.
    """
    rng = np.random.default_rng(seed)
    R = sp.random(n // 10, n, density=5.0 / n, random_state=rng, format="csr")
    P = (sp.diags(rng.uniform(0.1, 1.0, n)) + R.T @ R).tocsc()
    P = ((P + P.T) * 0.5).tocsc()
    q = rng.normal(size=n)
    lb = np.zeros(n)
    ub = np.where(rng.random(n) < 0.5, rng.uniform(0.5, 2.0, n), np.inf)
    z0 = rng.uniform(0.0, 0.4, n)
    n_eq, n_ineq = n // 100, n // 20
    A_eq = sp.random(n_eq, n, density=10.0 / n, random_state=rng, format="csr")
    A_ineq = sp.random(n_ineq, n, density=10.0 / n, random_state=rng, format="csr")
    A_ineq.data -= 0.5
    b_eq = A_eq @ z0
    b_ineq = A_ineq @ z0 + rng.uniform(0.0, 0.1, n_ineq)
    return QP(P=P, q=q, A_eq=A_eq, b_eq=b_eq, A_ineq=A_ineq, b_ineq=b_ineq, lb=lb, ub=ub)
