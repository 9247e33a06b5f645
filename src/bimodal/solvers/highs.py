"""The HiGHS backend: :class:`HiGHSSession` and :data:`BACKEND`.

HiGHS minimises ``c'x + 1/2 x'Qx`` subject to row and column bounds, with Q given as its
lower triangle in CSC (``HessianFormat.kTriangular``); a :class:`QP` becomes the rows
``[A_eq; A_ineq]`` and column bounds. Every solve builds a fresh model (no data updates,
no warm start). The banner HiGHS's C++ constructor prints once per process is hidden
unless ``verbose``.

Its tolerances are absolute, so network flows are given in 1 veh/h
(:attr:`Backend.relative_tolerances` is False).
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import InputError, SolverError
from ._convert import Backend, Session, _import_backend, _make_solution, _stacked_rows
from .qp import QP, QPSolution

__all__ = ["HiGHSSession", "BACKEND"]

_HIGHS_BANNER_SHOWN = False


class HiGHSSession(Session):
    """HiGHS: an LP with rows [A_eq; A_ineq] and a lower-triangular column-wise Hessian.

    HiGHS minimises ``c'x + 1/2 x'Qx`` with Q given as its lower triangle in CSC
    (``HessianFormat.kTriangular``). Every solve builds a fresh model (no data updates).
    """

    name = "highs"

    def _setup(self) -> None:
        self._highspy = _import_backend("highspy", "highspy")
        # Data are built per solve from self.qp; nothing to keep.

    def update(self, qp: QP, P_values: np.ndarray | None, q_changed: bool) -> None:
        self.qp = qp

    def _new_highs(self) -> Any:
        global _HIGHS_BANNER_SHOWN
        highspy = self._highspy
        if self.verbose or _HIGHS_BANNER_SHOWN:
            return highspy.Highs()
        # The C++ constructor prints a banner to stdout once per process, before any
        # option can be set; hide it at the file-descriptor level.
        _HIGHS_BANNER_SHOWN = True
        try:
            sys.stdout.flush()
            saved = os.dup(1)
        except (OSError, ValueError, AttributeError):
            return highspy.Highs()
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(devnull, 1)
                return highspy.Highs()
            finally:
                os.dup2(saved, 1)
                os.close(devnull)
        finally:
            os.close(saved)

    def _build(self) -> tuple[Any, float]:
        highspy = self._highspy
        qp = self.qp
        n = qp.n
        t0 = time.perf_counter()
        h = self._new_highs()
        h.setOptionValue("output_flag", self.verbose)
        for key, value in self.settings.items():
            status = h.setOptionValue(key, value)
            if status != highspy.HighsStatus.kOk:
                raise InputError(f"settings: unknown HiGHS option or bad value: {key} = {value!r}")
        inf = highspy.kHighsInf
        lp = highspy.HighsLp()
        lp.num_col_ = n
        lp.col_cost_ = np.array(qp.q)
        lp.col_lower_ = np.where(np.isfinite(qp.lb_full), qp.lb_full, -inf)
        lp.col_upper_ = np.where(np.isfinite(qp.ub_full), qp.ub_full, inf)
        lp.offset_ = qp.constant
        m = qp.n_eq + qp.n_ineq
        lp.num_row_ = m
        if m:
            A, row_lower, row_upper = _stacked_rows(qp, inf=inf)
            lp.row_lower_ = row_lower
            lp.row_upper_ = row_upper
            lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
            lp.a_matrix_.num_col_ = n
            lp.a_matrix_.num_row_ = m
            lp.a_matrix_.start_ = A.indptr.astype(np.int32)
            lp.a_matrix_.index_ = A.indices.astype(np.int32)
            lp.a_matrix_.value_ = A.data
        else:
            lp.a_matrix_.num_col_ = n
            lp.a_matrix_.start_ = np.zeros(n + 1, dtype=np.int32)
        model = highspy.HighsModel()
        model.lp_ = lp
        # Lower triangle, column-wise; explicit zeros dropped (HiGHS wants true nonzeros).
        L = sp.tril(qp.P, format="csc")
        L.eliminate_zeros()
        L.sort_indices()
        if L.nnz:
            hess = highspy.HighsHessian()
            hess.dim_ = n
            hess.format_ = highspy.HessianFormat.kTriangular
            hess.start_ = L.indptr.astype(np.int32)
            hess.index_ = L.indices.astype(np.int32)
            hess.value_ = L.data
            model.hessian_ = hess
        status = h.passModel(model)
        if status == highspy.HighsStatus.kError:
            raise SolverError("HiGHS rejected the model (passModel returned kError)")
        return h, time.perf_counter() - t0

    def solve(self, warm_start: np.ndarray | QPSolution | None = None) -> QPSolution:
        # warm_start is ignored: HiGHS's QP solver takes no primal start here.
        highspy = self._highspy
        qp = self.qp
        h, setup_s = self._build()
        t0 = time.perf_counter()
        try:
            h.run()
            model_status = h.getModelStatus()
            MS = highspy.HighsModelStatus
            if model_status == MS.kUnboundedOrInfeasible:
                # presolve cannot tell which; the solver proper can
                h.setOptionValue("presolve", "off")
                h.run()
                model_status = h.getModelStatus()
        except Exception as err:
            raise SolverError(f"HiGHS solve failed: {err}") from err
        solve_s = time.perf_counter() - t0
        info = h.getInfo()
        status = {
            MS.kOptimal: "optimal",
            MS.kInfeasible: "infeasible",
            MS.kUnbounded: "unbounded",
            MS.kIterationLimit: "max_iterations",
            MS.kTimeLimit: "time_limit",
        }.get(model_status, "error")
        sol = h.getSolution()
        z = np.asarray(sol.col_value, dtype=np.float64) if sol.value_valid else None
        duals = None
        if z is not None and sol.dual_valid:
            # HiGHS: Qx + c - A'row_dual - col_dual = 0  ->  our duals are the negatives
            row_dual = -np.asarray(sol.row_dual, dtype=np.float64)
            dual_eq = row_dual[: qp.n_eq] if qp.n_eq else None
            dual_ineq = row_dual[qp.n_eq :] if qp.n_ineq else None
            duals = (dual_eq, dual_ineq, -np.asarray(sol.col_dual, dtype=np.float64))
        iterations = int(
            max(info.simplex_iteration_count, 0)
            + max(info.ipm_iteration_count, 0)
            + max(info.qp_iteration_count, 0)
            + max(info.pdlp_iteration_count, 0)
        )
        return _make_solution(
            qp,
            self.name,
            status,
            z,
            duals=duals,
            iterations=iterations,
            setup_seconds=setup_s,
            solve_seconds=solve_s,
            raw=h,
            backend_status=h.modelStatusToString(model_status),
            reported_dual_residual=float(info.max_dual_infeasibility),
        )


BACKEND = Backend(
    "highs",
    "highspy",
    "highspy",
    HiGHSSession,
    network_flow_settings={},
    relative_tolerances=False,
    warm_starts=False,
)
