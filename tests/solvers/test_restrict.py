"""Tests of bimodal.solvers.restrict: restrict_qp and RestrictedQP.lift."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp

from bimodal.errors import InputError
from bimodal.solvers import QP, RestrictedQP, available_solvers, restrict_qp, solve_qp
from reference_problems import REFERENCE_PROBLEMS, random_sparse_qp, ref_mixed

BACKENDS = available_solvers()
# every reference problem with a variable to fix and one to keep free
MULTIVARIATE = sorted(name for name, make in REFERENCE_PROBLEMS.items() if make()[0].n >= 2)


def _chain_qp() -> QP:
    """Four variables; equality rows over {0, 1}, {2, 3} and {3}; inequality rows over {0} and {1, 2}."""
    P = sp.csc_matrix(np.diag([1.0, 2.0, 3.0, 4.0]) + np.diag([0.5, 0.0, 0.5], 1) + np.diag([0.5, 0.0, 0.5], -1))
    return QP(
        P=P,
        q=np.array([1.0, -2.0, 3.0, -4.0]),
        constant=0.75,
        A_eq=sp.csr_matrix([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 2.0, 1.0], [0.0, 0.0, 0.0, 3.0]]),
        b_eq=np.array([1.0, 2.0, 3.0]),
        A_ineq=sp.csr_matrix([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, -1.0, 0.0]]),
        b_ineq=np.array([4.0, 5.0]),
        lb=np.array([-1.0, -2.0, -3.0, -4.0]),
        ub=np.array([1.0, 2.0, 3.0, np.inf]),
    )


@pytest.mark.parametrize("problem", MULTIVARIATE)
@pytest.mark.parametrize("solver", BACKENDS)
def test_fixing_variables_at_the_optimum_keeps_the_optimum(solver: str, problem: str) -> None:
    qp, z_star, obj_star = REFERENCE_PROBLEMS[problem]()
    free = np.ones(qp.n, dtype=bool)
    free[0] = False
    r = restrict_qp(qp, free, z_star)
    assert r.qp.n == qp.n - 1
    # the optimum's free part is feasible for the restriction, with the same objective
    assert r.qp.primal_residual(z_star[free]) <= 1e-12
    assert r.qp.objective(z_star[free]) == pytest.approx(obj_star, abs=1e-12)
    sol = solve_qp(r.qp, solver)
    assert sol.status == "optimal", sol.backend_status
    assert sol.objective == pytest.approx(obj_star, abs=1e-5)
    z = r.lift(sol.z, z_star)
    assert np.max(np.abs(z - z_star)) <= 1e-5
    assert z[0] == z_star[0]


def test_restricted_optimum_of_a_random_qp_equals_the_full_one() -> None:
    qp = random_sparse_qp(n=400, seed=11)
    full = solve_qp(qp, "clarabel", settings={"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10})
    assert full.status == "optimal"
    free = np.random.default_rng(0).random(qp.n) < 0.5
    r = restrict_qp(qp, free, full.z)
    sol = solve_qp(r.qp, "clarabel")
    assert sol.status == "optimal"
    assert sol.objective == pytest.approx(full.objective, rel=1e-6)
    assert qp.objective(r.lift(sol.z, full.z)) == pytest.approx(full.objective, rel=1e-6)
    assert qp.primal_residual(r.lift(sol.z, full.z)) <= 1e-6


def test_objective_and_residuals_agree_with_the_full_qp() -> None:
    qp = _chain_qp()
    rng = np.random.default_rng(3)
    for _ in range(20):
        free = rng.random(qp.n) < 0.5
        values = rng.normal(size=qp.n)
        r = restrict_qp(qp, free, values)
        z_sub = rng.normal(size=int(free.sum()))
        z = r.lift(z_sub, values)
        assert r.qp.objective(z_sub) == pytest.approx(qp.objective(z), rel=1e-12, abs=1e-12)
        eq_full = (qp.A_eq @ z - qp.b_eq)[r.kept_eq_rows]
        eq_sub = r.qp.A_eq @ z_sub - r.qp.b_eq if r.qp.n_eq else np.zeros(0)
        np.testing.assert_allclose(eq_sub, eq_full, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(r.qp.lb, qp.lb[free])
        np.testing.assert_array_equal(r.qp.ub, qp.ub[free])


def test_rows_without_a_free_variable_are_dropped() -> None:
    qp = _chain_qp()
    free = np.array([True, True, False, False])  # rows 1 and 2 of A_eq, 0 and 1 of A_ineq touch these
    values = np.array([9.0, 9.0, 0.5, 1.0])
    r = restrict_qp(qp, free, values)
    np.testing.assert_array_equal(r.kept_eq_rows, [True, False, False])
    assert r.qp.n_eq == 1
    np.testing.assert_array_equal(r.qp.A_eq.toarray(), [[1.0, 1.0]])
    np.testing.assert_array_equal(r.qp.b_eq, [1.0])
    # both inequality rows have a free variable; the second moves the fixed part across
    assert r.qp.n_ineq == 2
    np.testing.assert_array_equal(r.qp.A_ineq.toarray(), [[1.0, 0.0], [0.0, 1.0]])
    np.testing.assert_array_equal(r.qp.b_ineq, [4.0, 5.0 + 0.5])
    # only variable 3 free: the rows over {2, 3} and {3} stay, the others go
    r3 = restrict_qp(qp, np.array([False, False, False, True]), values)
    np.testing.assert_array_equal(r3.kept_eq_rows, [False, True, True])
    np.testing.assert_array_equal(r3.qp.b_eq, [2.0 - 2.0 * 0.5, 3.0])
    assert r3.qp.A_ineq is None and r3.qp.n_ineq == 0


def test_no_equality_row_left() -> None:
    qp = _chain_qp()
    r = restrict_qp(qp, np.array([False, False, True, False]), np.zeros(4))
    np.testing.assert_array_equal(r.kept_eq_rows, [False, True, False])
    r0 = restrict_qp(dataclasses.replace(qp, A_eq=None, b_eq=None), np.ones(4, bool), np.zeros(4))
    assert r0.qp.A_eq is None and r0.kept_eq_rows.shape == (0,)


def test_extra_equality_row_is_honoured() -> None:
    # ref_mixed with z3 fixed at its optimum 1/2: z1 + z2 = 5/2; the extra row z1 = z2 moves
    # the optimum from (4/3, 7/6) to (5/4, 5/4)
    qp, z_star, _ = ref_mixed()
    free = np.array([True, True, False])
    extra = (sp.csr_matrix([[1.0, -1.0, 0.0]]), np.array([0.0]))
    r = restrict_qp(qp, free, z_star, extra_eq=extra)
    assert r.qp.n_eq == 2
    np.testing.assert_array_equal(r.kept_eq_rows, [True])  # only the original rows
    np.testing.assert_array_equal(r.qp.A_eq.toarray(), [[1.0, 1.0], [1.0, -1.0]])
    sol = solve_qp(r.qp, "clarabel")
    assert sol.status == "optimal"
    np.testing.assert_allclose(r.lift(sol.z, z_star), [1.25, 1.25, 0.5], atol=1e-7)
    # an extra row over fixed variables only is dropped like any other
    r2 = restrict_qp(qp, free, z_star, extra_eq=(sp.csr_matrix([[0.0, 0.0, 1.0]]), np.array([0.5])))
    assert r2.qp.n_eq == 1
    # and one with a right-hand side moved by the fixed part: z2 + z3 = 1 -> z2 = 1/2
    r3 = restrict_qp(qp, free, z_star, extra_eq=(sp.csr_matrix([[0.0, 1.0, 1.0]]), np.array([1.0])))
    np.testing.assert_array_equal(r3.qp.b_eq, [2.5, 0.5])


def test_lift_round_trips() -> None:
    qp = _chain_qp()
    free = np.array([True, False, True, False])
    values = np.array([1.0, 2.0, 3.0, 4.0])
    r = restrict_qp(qp, free, values)
    z = np.array([-1.0, 2.0, -3.0, 4.0])
    np.testing.assert_array_equal(r.lift(z[free], z), z)
    lifted = r.lift(np.array([7.0, 8.0]), values)
    np.testing.assert_array_equal(lifted, [7.0, 2.0, 8.0, 4.0])
    np.testing.assert_array_equal(values, [1.0, 2.0, 3.0, 4.0])  # not modified
    assert lifted is not values
    with pytest.raises(InputError, match="z_sub: expected shape"):
        r.lift(np.zeros(3), values)
    with pytest.raises(InputError, match="values: expected shape"):
        r.lift(np.zeros(2), np.zeros(3))


def test_restricted_qp_is_frozen_and_read_only() -> None:
    qp = _chain_qp()
    free = np.array([True, False, True, True])
    r = restrict_qp(qp, free, np.zeros(4))
    assert isinstance(r, RestrictedQP) and r.n_full == 4
    free[1] = True  # the caller's mask is copied
    assert not r.free[1]
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.qp = qp  # type: ignore[misc]
    with pytest.raises(ValueError):
        r.free[0] = False
    with pytest.raises(ValueError):
        r.kept_eq_rows[0] = False


@pytest.mark.parametrize(
    "free, values, extra, match",
    [
        (np.array([1, 0, 1, 1]), np.zeros(4), None, "free: expected a boolean mask"),
        (np.ones(3, bool), np.zeros(4), None, "free: expected a boolean mask"),
        (np.ones(4, bool), np.zeros(3), None, "values: expected shape"),
        (np.ones(4, bool), np.zeros(4), (np.ones((1, 4)), np.zeros(1)), "extra_eq"),
        (np.ones(4, bool), np.zeros(4), (sp.csr_matrix(np.ones((1, 3))), np.zeros(1)), "extra_eq"),
        (np.ones(4, bool), np.zeros(4), (sp.csr_matrix(np.ones((1, 4))), np.zeros(2)), "extra_eq"),
    ],
)
def test_bad_input_is_an_input_error(free, values, extra, match: str) -> None:
    with pytest.raises(InputError, match=match):
        restrict_qp(_chain_qp(), free, values, extra_eq=extra)
    with pytest.raises(InputError, match="qp: expected a bimodal.solvers.QP"):
        restrict_qp("qp", np.ones(4, bool), np.zeros(4))  # type: ignore[arg-type]
