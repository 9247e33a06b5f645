"""The OSQP backend (ADMM): :class:`OSQPSession` and :data:`BACKEND`.

OSQP 1.x solves ``min 1/2 x'Px + q'x  s.t.  l <= Ax <= u``; a :class:`QP` becomes the rows
``[A_eq; A_ineq; I_bounded]``. Its defaults here are tighter than OSQP's own (1e-7
instead of 1e-3, with polishing) so that its answers match Clarabel's. P's values and q
are updated in place (the factorisation pattern is kept) and rho is reset after an update.

Its tolerances are absolute, so network flows are given in 1 veh/h
(:attr:`Backend.relative_tolerances` is False); it warm-starts from a primal vector or
from a previous :class:`QPSolution` (primal and dual).
"""

from __future__ import annotations

import time
from typing import Any, Mapping

import numpy as np

from ..errors import InputError, SolverError
from ._convert import Backend, Session, _import_backend, _make_solution, _stacked_rows
from .qp import QP, QPSolution

__all__ = ["OSQPSession", "BACKEND"]


class OSQPSession(Session):
    """OSQP 1.x: ``l <= [A_eq; A_ineq; I_bounded] z <= u``, tight tolerances, polishing."""

    name = "osqp"

    #: Defaults tighter than OSQP's own (1e-3) so that its answers match Clarabel's.
    DEFAULTS: Mapping[str, Any] = {
        "eps_abs": 1e-7,
        "eps_rel": 1e-7,
        "polishing": True,
        "max_iter": 100_000,
    }

    def _setup(self) -> None:
        osqp = _import_backend("osqp", "osqp")
        self._osqp = osqp
        qp = self.qp
        self._bounded = np.isfinite(qp.lb_full) | np.isfinite(qp.ub_full)
        A, lo_v, up_v = _stacked_rows(qp, self._bounded)
        opts = {**self.DEFAULTS, "verbose": self.verbose, **self.settings}
        solver = osqp.OSQP()
        try:
            solver.setup(P=self.U, q=np.array(qp.q), A=A, l=lo_v, u=up_v, **opts)
        except ValueError as err:
            if "settings" in str(err).lower():
                raise InputError(f"settings: {err} for OSQP") from err
            raise SolverError(f"OSQP setup failed: {err}") from err
        except Exception as err:
            raise SolverError(f"OSQP setup failed: {err}") from err
        self._solver = solver
        self._m = A.shape[0]
        self._rho0 = float(solver.settings.rho)

    def update(self, qp: QP, P_values: np.ndarray | None, q_changed: bool) -> None:
        self.qp = qp
        kw: dict[str, Any] = {}
        if P_values is not None:
            kw["Px"] = P_values
        if q_changed:
            kw["q"] = np.array(qp.q)
        if kw:
            try:
                self._solver.update(**kw)
                # rho adapted to the old data slows the new solve down: start afresh
                self._solver.update_settings(rho=self._rho0)
            except Exception as err:
                raise SolverError(f"OSQP data update failed: {err}") from err

    def reset_warm_start(self) -> None:
        """Start the next solve from zero instead of the previous solution."""
        self._solver.warm_start(x=np.zeros(self.qp.n), y=np.zeros(self._m))

    def _warm_vectors(self, warm_start: Any) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Primal (and, from a QPSolution with duals, dual) start vectors for OSQP."""
        qp = self.qp
        if warm_start is None:
            return None, None
        sol = warm_start if isinstance(warm_start, QPSolution) else None
        if sol is not None:
            if sol.z is None:
                return None, None
            warm_start = sol.z
        x0 = np.asarray(warm_start, dtype=np.float64)
        if x0.shape != (qp.n,):
            raise InputError(f"warm_start: expected shape ({qp.n},), got {x0.shape}")
        y0 = None
        if sol is not None and sol.dual_bounds is not None:
            parts = []
            if qp.n_eq:
                parts.append(sol.dual_eq if sol.dual_eq is not None else np.zeros(qp.n_eq))
            if qp.n_ineq:
                parts.append(sol.dual_ineq if sol.dual_ineq is not None else np.zeros(qp.n_ineq))
            parts.append(np.asarray(sol.dual_bounds)[self._bounded])
            y0 = np.concatenate(parts)
            if y0.shape != (self._m,):
                y0 = None
        return x0, y0

    def solve(self, warm_start: np.ndarray | QPSolution | None = None) -> QPSolution:
        qp = self.qp
        x0, y0 = self._warm_vectors(warm_start)
        t0 = time.perf_counter()
        try:
            if x0 is not None:
                self._solver.warm_start(x=x0, y=y0)
            res = self._solver.solve(raise_error=False)
        except InputError:
            raise
        except Exception as err:
            raise SolverError(f"OSQP solve failed: {err}") from err
        solve_s = time.perf_counter() - t0
        S = self._osqp.SolverStatus
        code = res.info.status_val
        if code == S.OSQP_SOLVED:
            status = "optimal"
        elif code == S.OSQP_SOLVED_INACCURATE:
            status = "inaccurate"
        elif code in (S.OSQP_PRIMAL_INFEASIBLE, S.OSQP_PRIMAL_INFEASIBLE_INACCURATE):
            status = "infeasible"
        elif code in (S.OSQP_DUAL_INFEASIBLE, S.OSQP_DUAL_INFEASIBLE_INACCURATE):
            status = "unbounded"
        elif code == S.OSQP_MAX_ITER_REACHED:
            status = "max_iterations"
        elif code == S.OSQP_TIME_LIMIT_REACHED:
            status = "time_limit"
        else:
            status = "error"
        y = np.asarray(res.y, dtype=np.float64)
        duals = None
        if y.size == self._m:
            k = 0
            dual_eq = y[: qp.n_eq] if qp.n_eq else None
            k += qp.n_eq
            dual_ineq = y[k : k + qp.n_ineq] if qp.n_ineq else None
            k += qp.n_ineq
            bounds = np.zeros(qp.n)
            bounds[self._bounded] = y[k:]
            duals = (dual_eq, dual_ineq, bounds)
        return _make_solution(
            qp,
            self.name,
            status,
            res.x,
            duals=duals,
            iterations=int(res.info.iter),
            setup_seconds=self.setup_seconds,
            solve_seconds=solve_s,
            raw=res,
            backend_status=str(res.info.status),
            reported_dual_residual=float(res.info.dual_res),
            reported_gap=float(res.info.duality_gap),
        )


BACKEND = Backend(
    "osqp",
    "osqp",
    "osqp",
    OSQPSession,
    network_flow_settings={},
    relative_tolerances=False,
    warm_starts=True,
)
