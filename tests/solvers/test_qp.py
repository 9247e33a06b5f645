"""Tests of bimodal.solvers.qp: QP validation, objective and residuals, and QPSolution."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp

from bimodal.errors import InputError
from bimodal.solvers import FOUND_STATUSES, QP, STATUSES, QPSolution, solve_qp
from reference_problems import ref_mixed


def _base() -> dict:
    return dict(
        P=sp.identity(2, format="csc"),
        q=np.zeros(2),
        A_eq=sp.csr_matrix([[1.0, 1.0]]),
        b_eq=np.array([1.0]),
        A_ineq=sp.csr_matrix([[1.0, -1.0]]),
        b_ineq=np.array([0.5]),
        lb=np.zeros(2),
        ub=np.ones(2),
    )


def test_valid_qp_is_normalised_and_frozen() -> None:
    qp = QP(**{**_base(), "P": np.eye(2), "A_eq": [[1.0, 1.0]]})
    assert isinstance(qp.P, sp.csc_matrix) and isinstance(qp.A_eq, sp.csr_matrix)
    assert (qp.n, qp.n_eq, qp.n_ineq) == (2, 1, 1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        qp.q = np.ones(2)  # type: ignore[misc]
    with pytest.raises(ValueError):
        qp.q[0] = 1.0


@pytest.mark.parametrize(
    "change, match",
    [
        ({"q": np.zeros(3)}, "QP.q: expected length 2"),
        ({"P": sp.csc_matrix(np.ones((2, 3)))}, "square"),
        ({"P": sp.csc_matrix(np.array([[1.0, 0.5], [0.0, 1.0]]))}, "symmetric"),
        ({"A_eq": sp.csr_matrix(np.ones((1, 3)))}, "QP.A_eq: expected 2 columns"),
        ({"b_eq": np.ones(2)}, "QP.b_eq: expected length 1"),
        ({"b_ineq": None}, "give both or neither"),
        ({"lb": np.array([0.0, 2.0])}, r"lb\[1\] = 2.0 > ub\[1\] = 1.0"),
        ({"ub": np.ones(3)}, "QP.ub: expected length 2"),
        ({"q": np.array([np.nan, 0.0])}, "QP.q"),
        ({"b_ineq": np.array([np.inf])}, "QP.b_ineq"),
        ({"lb": np.array([np.nan, 0.0])}, "NaN"),
        ({"lb": np.array([np.inf, 0.0]), "ub": None}, r"\+inf"),
        ({"constant": np.inf}, "QP.constant"),
        ({"P": "not a matrix"}, "QP.P"),
    ],
)
def test_invalid_qp_raises_input_error(change: dict, match: str) -> None:
    with pytest.raises(InputError, match=match):
        QP(**{**_base(), **change})


def test_explicit_zeros_in_p_are_kept() -> None:
    P = sp.csc_matrix((np.array([1.0, 0.0, 0.0, 1.0]), np.array([0, 1, 0, 1]), np.array([0, 2, 4])), shape=(2, 2))
    assert QP(P=P, q=np.zeros(2)).P.nnz == 4


def test_residuals_and_objective() -> None:
    qp = QP(**{**_base(), "constant": 2.0})
    z = np.array([1.5, -0.25])
    # A_eq z - b = 0.25; A_ineq z - b = 1.75 - 0.5 = 1.25; bounds: 1.5 - 1 = 0.5, 0 - (-0.25)
    eq, ineq, bound = qp.residuals(z)
    assert eq == pytest.approx(0.25)
    assert ineq == pytest.approx(1.25)
    assert bound == pytest.approx(0.5)
    assert qp.primal_residual(z) == pytest.approx(1.25)
    assert qp.objective(z) == pytest.approx(0.5 * (2.25 + 0.0625) + 2.0)
    # a feasible point: inequality slack is not a violation
    assert qp.residuals(np.array([0.5, 0.5])) == (0.0, 0.0, 0.0)
    # equality violations count in both directions
    assert qp.residuals(np.array([0.25, 0.25]))[0] == pytest.approx(0.5)
    with pytest.raises(InputError, match="z: expected shape"):
        qp.residuals(np.zeros(3))


def test_residuals_without_constraints_are_zero() -> None:
    qp = QP(P=sp.csc_matrix((3, 3)), q=np.ones(3))
    assert qp.residuals(np.array([5.0, -7.0, 1e9])) == (0.0, 0.0, 0.0)


def test_non_qp_argument_is_rejected() -> None:
    with pytest.raises(InputError, match="expected a bimodal.solvers.QP"):
        solve_qp({"P": None}, "clarabel")  # type: ignore[arg-type]


def test_solution_is_frozen_and_read_only() -> None:
    qp, _, _ = ref_mixed()
    sol = solve_qp(qp)
    assert isinstance(sol, QPSolution) and sol.solver == "clarabel"
    with pytest.raises(dataclasses.FrozenInstanceError):
        sol.status = "error"  # type: ignore[misc]
    with pytest.raises(ValueError):
        sol.z[0] = 1.0


def test_found_means_optimal_or_inaccurate() -> None:
    assert FOUND_STATUSES == {"optimal", "inaccurate"} and FOUND_STATUSES <= set(STATUSES)
    found = {
        s: QPSolution(solver="x", status=s, z=None, objective=None, primal_residual=0.0, dual_residual=None,
                      duality_gap=None, iterations=None, setup_seconds=0.0, solve_seconds=0.0).found
        for s in STATUSES
    }
    assert [s for s, f in found.items() if f] == ["optimal", "inaccurate"]


# ------------------------------------------------------------------------------ second-order cone rows
def _socp() -> QP:
    """min t  s.t.  z1 + z2 = 0,  ||(z1 - 1, z2 - 2)|| <= t: the distance of (1, 2) to the line, 3 / sqrt(2)."""
    from bimodal.solvers import SOCRows

    A = -sp.csr_matrix(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    return QP(P=sp.csc_matrix((3, 3)), q=np.array([0.0, 0.0, 1.0]), A_eq=sp.csr_matrix([[1.0, 1.0, 0.0]]),
              b_eq=np.zeros(1), soc=SOCRows(A=A, b=np.array([0.0, -1.0, -2.0]), dims=(3,)))


def test_cone_rows_are_checked_and_count_in_the_primal_residual() -> None:
    from bimodal.solvers import SOCRows

    qp = _socp()
    assert qp.has_cones and not QP(P=sp.eye(2, format="csc"), q=np.zeros(2)).has_cones
    # at (1, 2, 0) the cone is violated by ||(0, 0)|| - 0 = 0 but the row by 3; at (0, 0, 1) by sqrt(5) - 1
    assert qp.soc.violation(np.array([0.0, 0.0, 1.0])) == pytest.approx(np.sqrt(5) - 1)
    assert qp.primal_residual(np.array([0.0, 0.0, 1.0])) == pytest.approx(np.sqrt(5) - 1)
    assert qp.primal_residual(np.array([-0.5, 0.5, 3 / np.sqrt(2)])) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(InputError, match=r"QP.soc.dims: expected block sizes >= 2 summing to the 3 rows"):
        SOCRows(A=qp.soc.A, b=qp.soc.b, dims=(2,))
    with pytest.raises(InputError, match=r"QP.soc.A: expected 4 columns"):
        QP(P=sp.csc_matrix((4, 4)), q=np.zeros(4), soc=qp.soc)


def test_only_backends_with_cones_solve_cone_programs() -> None:
    from bimodal.solvers import restrict_qp, solve_qp

    qp = _socp()
    sol = solve_qp(qp, "clarabel")
    assert sol.status == "optimal"
    np.testing.assert_allclose(sol.z, [-0.5, 0.5, 3 / np.sqrt(2)], atol=1e-7)
    assert sol.objective == pytest.approx(3 / np.sqrt(2), rel=1e-8)
    for name in ("osqp", "highs"):
        with pytest.raises(InputError, match=rf"solver: {name} solves quadratic programs only") as info:
            solve_qp(qp, name)
        assert info.value.parameter == "solver"
    with pytest.raises(InputError, match="restrict_qp restricts quadratic programs"):
        restrict_qp(qp, np.ones(3, dtype=bool), np.zeros(3))


def test_with_upper_bounds_and_rows_check_only_what_is_new_and_share_the_rest() -> None:
    qp = QP(**_base())
    tight = qp.with_upper_bounds(np.full(qp.n, 0.5))
    assert tight.P is qp.P and tight.A_eq is qp.A_eq and qp.ub is not tight.ub
    assert tight.ub.tolist() == [0.5] * qp.n and not tight.ub.flags.writeable
    assert qp.ub_full.tolist() != tight.ub.tolist()  # the original unchanged
    with pytest.raises(InputError, match="lb <= ub"):
        qp.with_upper_bounds(np.full(qp.n, -1.0))
    with pytest.raises(InputError, match=r"QP.ub: expected length 2, got 3"):
        qp.with_upper_bounds(np.ones(qp.n + 1))
    row = sp.csr_matrix(np.ones((1, qp.n)))
    more = qp.with_rows(row, [2.0])
    assert more.n_ineq == qp.n_ineq + 1 and more.b_ineq[-1] == 2.0 and not more.b_ineq.flags.writeable
    np.testing.assert_array_equal(more.A_ineq[-1].toarray(), row.toarray())
    assert more.P is qp.P and qp.n_ineq == QP(**_base()).n_ineq
    with pytest.raises(InputError, match=r"expected \d+ columns"):
        qp.with_rows(sp.csr_matrix(np.ones((1, qp.n + 1))), [1.0])
