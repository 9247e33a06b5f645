"""Tests of bimodal.solvers.highs: the Hessian HiGHS receives and its hidden banner."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import scipy.sparse as sp

from bimodal.solvers import QP, backend
from bimodal.solvers.highs import BACKEND, HiGHSSession


def test_backend_declares_its_session_and_capabilities() -> None:
    assert backend("highs") is BACKEND and BACKEND.session is HiGHSSession
    assert BACKEND.module == "highspy" and BACKEND.pip == "highspy"
    assert BACKEND.relative_tolerances is False
    assert BACKEND.warm_starts is False
    assert dict(BACKEND.network_flow_settings) == {}


def test_highs_holds_the_lower_triangle_of_p() -> None:
    P = sp.csc_matrix(np.array([[2.0, 1.0, 0.0], [1.0, 2.0, 3.0], [0.0, 3.0, 5.0]]))
    session = BACKEND.open(QP(P=P, q=np.ones(3)))
    highs, _ = session._build()
    H = highs.getModel().hessian_
    L = sp.csc_matrix((np.array(H.value_), np.array(H.index_), np.array(H.start_)), shape=(3, 3)).toarray()
    np.testing.assert_array_equal(L, np.tril(P.toarray()))


def test_highs_rows_are_equalities_then_inequalities() -> None:
    qp = QP(P=sp.identity(2, format="csc"), q=np.zeros(2), A_eq=sp.csr_matrix([[1.0, 2.0]]), b_eq=np.array([3.0]),
            A_ineq=sp.csr_matrix([[0.0, 4.0]]), b_ineq=np.array([5.0]), lb=np.zeros(2))
    highs, _ = BACKEND.open(qp)._build()
    lp = highs.getLp()
    A = sp.csc_matrix((np.array(lp.a_matrix_.value_), np.array(lp.a_matrix_.index_),
                       np.array(lp.a_matrix_.start_)), shape=(2, 2)).toarray()
    np.testing.assert_array_equal(A, [[1.0, 2.0], [0.0, 4.0]])
    np.testing.assert_array_equal(lp.row_lower_, [3.0, -np.inf])
    np.testing.assert_array_equal(lp.row_upper_, [3.0, 5.0])
    np.testing.assert_array_equal(lp.col_lower_, [0.0, 0.0])
    np.testing.assert_array_equal(lp.col_upper_, [np.inf, np.inf])


def test_highs_banner_is_hidden_in_a_fresh_process() -> None:
    code = (
        "import numpy as np, scipy.sparse as sp\n"
        "from bimodal.solvers import QP, solve_qp\n"
        "s = solve_qp(QP(P=sp.identity(2, format='csc'), q=-np.ones(2)), 'highs')\n"
        "assert s.status == 'optimal'\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout == ""
