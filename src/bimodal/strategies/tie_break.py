"""The gamma = 0 tie-break of SPEC section 5, with a constraint on societal latency.

At gamma = 0 the optimum can be a face on which parcel latency varies; the tie-break
returns the least parcel latency among the solutions whose societal latency is optimal to
a relative :data:`TIE_BREAK_RTOL`. The link form has an exact, cheaper route to the same
end (:mod:`.exact_societal`); this one works for every layout.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..errors import InfeasibleError, SolverError
from ..problem import DeliveryProblem
from ..solvers import QP, QPSolution, solve_qp
from .base import SolveContext, checked

__all__ = ["TIE_BREAK_RTOL", "RETRY_RTOLS", "constrained_tie_break"]

TIE_BREAK_RTOL = 1e-9  # SPEC section 5: societal latency optimal to a relative 1e-9
#: The LS row's relative slack, tried in order while the tie-break QP is infeasible.
RETRY_RTOLS = (TIE_BREAK_RTOL, 1e-8, 1e-7)


def constrained_tie_break(problem: DeliveryProblem, z: np.ndarray,
                          ctx: SolveContext) -> tuple[np.ndarray, QPSolution | None]:
    """Least parcel latency subject to societal latency <= (1 + rtol) * optimum (gamma = 0).

    Returns ``(z, solution)``, or ``(z, None)`` when the refinement fails and the first
    optimum stands.
    """
    s = problem.objective_scale
    # LS(z) = ls_row z + ls_const (hours)
    if problem.qp.has_cones:
        # a cone program's LS lives in its cars' epigraph variables; at gamma = 0 its
        # objective (P = 0) is exactly LS, in the objective's scaled units: that is the row
        ls_row = sp.csr_matrix(np.asarray(problem.qp.q, dtype=float).reshape(1, -1) / s)
        ls_const = float(problem.qp.constant) / s
    else:
        T = problem.terms
        ls_row = sp.csr_matrix(np.asarray(problem.layout.x_of_z.T @ T.ls_x).reshape(1, -1))
        ls_const = T.ls_const

    def ls_of(z2: np.ndarray) -> float:
        return float((ls_row @ z2)[0]) + ls_const

    ls_opt = ls_of(z)
    # the parcel-latency objective is J at gamma = 1; reuse the assembly (a cone program's
    # epigraph columns are the same at every gamma)
    qp = problem.with_gamma(1.0).qp
    A_ineq = ls_row * s if qp.A_ineq is None else sp.vstack([qp.A_ineq, ls_row * s], format="csr")
    sol2 = None
    # The first optimum holds its rows only to the solver's tolerance, so LS* may sit a hair
    # below the true optimum and the LS row at SPEC's relative 1e-9 can be infeasible; the
    # row is then widened step by step, never past the 1e-6 at which a result is refused.
    for rtol in RETRY_RTOLS:
        rhs = ls_opt * (1.0 + rtol) - ls_const
        b_ineq = np.array([rhs * s]) if qp.b_ineq is None else np.concatenate([qp.b_ineq, [rhs * s]])
        qp2 = QP(P=qp.P, q=qp.q, constant=qp.constant, A_eq=qp.A_eq, b_eq=qp.b_eq,
                 A_ineq=A_ineq, b_ineq=b_ineq, lb=qp.lb, ub=qp.ub, soc=qp.soc)
        try:
            sol2 = checked(solve_qp(qp2, solver=ctx.solver, settings=ctx.settings_for(problem)), ctx.solver,
                           ctx.describe(problem) + " (tie-break)")
            break
        except InfeasibleError:
            continue
        except SolverError:
            return z, None  # the first optimum stands; the tie-break is a refinement only
    if sol2 is None:
        return z, None
    if ls_of(sol2.z) > ls_opt * (1.0 + 1e-6):  # numerically drifted off the optimal face: keep the first
        return z, None
    return sol2.z, sol2
