"""Tests of bimodal.solvers.clarabel: error wrapping, the retry without equilibration and
Clarabel's declared defaults."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from bimodal.errors import SolverError
from bimodal.solvers import QP, QPWorkspace, backend, network_flow_settings, solve_qp
from bimodal.solvers.clarabel import BACKEND, ClarabelSession
from reference_problems import random_sparse_qp, ref_mixed

DATA = Path(__file__).resolve().parents[1] / "data"


def test_backend_exception_is_wrapped(monkeypatch: pytest.MonkeyPatch) -> None:
    import clarabel

    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(clarabel, "DefaultSolver", broken)
    qp, _, _ = ref_mixed()
    with pytest.raises(SolverError, match="Clarabel setup failed: boom") as info:
        solve_qp(qp, "clarabel")
    assert isinstance(info.value.__cause__, RuntimeError)


def test_backend_declares_its_session_and_capabilities() -> None:
    assert backend("clarabel") is BACKEND and BACKEND.session is ClarabelSession
    assert BACKEND.relative_tolerances is True
    assert BACKEND.warm_starts is False


def test_network_flow_settings_turn_iterative_refinement_off_and_reach_clarabel() -> None:
    assert dict(BACKEND.network_flow_settings) == {"iterative_refinement_enable": False}
    qp = random_sparse_qp(n=200, seed=5)
    session = BACKEND.open(qp, settings=network_flow_settings("clarabel"))
    assert session._s.iterative_refinement_enable is False
    # the default is on: the setting is not a no-op
    assert BACKEND.open(qp)._s.iterative_refinement_enable is True
    sol = session.solve()
    ref = solve_qp(qp, "clarabel")
    assert sol.status == "optimal"
    assert sol.objective == pytest.approx(ref.objective, rel=1e-7)


# ------------------------------------------------------------------ a Clarabel stall
def _stall_qp() -> QP:
    doc = json.loads((DATA / "qp" / "clarabel_equilibration_stall.json").read_text())

    def mat(m):
        return None if m is None else sp.coo_matrix((m["data"], (m["row"], m["col"])), shape=m["shape"])

    def vec(v):
        return None if v is None else np.asarray(v, dtype=float)

    return QP(P=mat(doc["P"]).tocsc(), q=vec(doc["q"]), constant=doc["constant"], A_eq=mat(doc["A_eq"]),
              b_eq=vec(doc["b_eq"]), A_ineq=mat(doc["A_ineq"]), b_ineq=vec(doc["b_ineq"]), lb=vec(doc["lb"]), ub=vec(doc["ub"]))


def test_clarabel_retries_without_equilibration_when_it_stalls():
    qp = _stall_qp()
    # the stall itself, with the retry turned off by asking for equilibration explicitly
    stalled = solve_qp(qp, "clarabel", settings={"equilibrate_enable": True})
    assert stalled.status == "max_iterations"
    sol = solve_qp(qp, "clarabel")
    assert sol.status == "optimal" and "without equilibration" in sol.backend_status
    ref = solve_qp(qp, "highs")
    assert sol.objective == pytest.approx(ref.objective, rel=1e-7)
    # a workspace retries on its current data too
    ws = QPWorkspace(qp, "clarabel")
    assert ws.solve().status == "optimal"
    assert ws.solve(P=qp.P, q=qp.q * 1.0).status == "optimal"
