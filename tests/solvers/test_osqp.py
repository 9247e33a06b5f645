"""Tests of bimodal.solvers.osqp: warm starts and OSQP's declared capabilities."""

from __future__ import annotations

import numpy as np
import pytest

from bimodal.errors import InputError
from bimodal.solvers import backend, solve_qp
from bimodal.solvers.osqp import BACKEND, OSQPSession
from reference_problems import random_sparse_qp, ref_mixed


def test_backend_declares_its_session_and_capabilities() -> None:
    assert backend("osqp") is BACKEND and BACKEND.session is OSQPSession
    assert BACKEND.relative_tolerances is False
    assert BACKEND.warm_starts is True
    assert dict(BACKEND.network_flow_settings) == {}


def test_osqp_bad_warm_start_shape() -> None:
    qp, _, _ = ref_mixed()
    with pytest.raises(InputError, match="warm_start"):
        solve_qp(qp, "osqp", warm_start=np.zeros(5))


def test_osqp_warm_start_from_a_solution_converges_at_once() -> None:
    qp = random_sparse_qp(n=300, seed=3)
    cold = solve_qp(qp, "osqp")
    warm = solve_qp(qp, "osqp", warm_start=cold)
    assert warm.status == "optimal"
    assert warm.iterations < cold.iterations
    assert warm.objective == pytest.approx(cold.objective, rel=1e-7)
    primal_only = solve_qp(qp, "osqp", warm_start=cold.z)
    assert primal_only.objective == pytest.approx(cold.objective, rel=1e-7)


def test_osqp_defaults_are_tighter_than_osqps_own() -> None:
    qp = random_sparse_qp(n=200, seed=4)
    session = BACKEND.open(qp)
    assert session._solver.settings.eps_abs == 1e-7 and session._solver.settings.eps_rel == 1e-7
    # the caller's settings win over ours
    assert BACKEND.open(qp, settings={"eps_abs": 1e-4})._solver.settings.eps_abs == 1e-4
