"""The Clarabel backend (interior point): :class:`ClarabelSession` and :data:`BACKEND`.

Clarabel solves ``min 1/2 x'Px + q'x  s.t.  Ax + s = b, s in K``; a :class:`QP` becomes
the cones ``[ZeroCone(eq + fixed); NonnegativeCone(ineq + finite bounds); SecondOrderCone
per block of its cone rows]`` (the one backend that takes cone programs). Data updates
keep the factorisation pattern (presolve is off, explicit zeros of P kept). When a solve
stalls (max iterations, insufficient progress, numerical error) it is retried once
without Ruiz equilibration; ``backend_status`` then says so.

Its tolerances are relative, so network flows are best given in O(1) units
(:attr:`Backend.relative_tolerances`); interior point takes no warm start.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .._sparse import rows_to_csc
from ..errors import InputError, SolverError
from ._convert import Backend, Session, _bound_masks, _import_backend, _make_solution, _triu_pattern
from .qp import QP, QPSolution

__all__ = ["ClarabelSession", "BACKEND"]


class ClarabelSession(Session):
    """Clarabel: cones [ZeroCone(eq + fixed); NonnegativeCone(ineq + finite bounds)]."""

    name = "clarabel"

    _STATUS = {
        "Solved": "optimal",
        "AlmostSolved": "inaccurate",
        "PrimalInfeasible": "infeasible",
        "AlmostPrimalInfeasible": "infeasible",
        "DualInfeasible": "unbounded",
        "AlmostDualInfeasible": "unbounded",
        "MaxIterations": "max_iterations",
        "MaxTime": "time_limit",
    }

    def _setup(self) -> None:
        clarabel = _import_backend("clarabel", "clarabel")
        self._clarabel = clarabel
        qp = self.qp
        n = qp.n
        lb, ub, fixed, has_lb, has_ub = _bound_masks(qp)
        self._fixed, self._has_lb, self._has_ub = fixed, has_lb, has_ub
        i_fixed, i_ub, i_lb = np.flatnonzero(fixed), np.flatnonzero(has_ub), np.flatnonzero(has_lb)
        self._n_bounds = (i_fixed.size, i_ub.size, i_lb.size)
        zero_blocks: list = []
        zero_b = []
        if qp.n_eq:
            zero_blocks.append(qp.A_eq)
            zero_b.append(qp.b_eq)
        if i_fixed.size:
            zero_blocks.append((i_fixed, 1.0))
            zero_b.append(lb[i_fixed])
        nn_blocks: list = []
        nn_b = []
        if qp.n_ineq:
            nn_blocks.append(qp.A_ineq)
            nn_b.append(qp.b_ineq)
        if i_ub.size:
            nn_blocks.append((i_ub, 1.0))
            nn_b.append(ub[i_ub])
        if i_lb.size:
            nn_blocks.append((i_lb, -1.0))
            nn_b.append(-lb[i_lb])
        self._n_zero = sum(b.size for b in zero_b)
        self._n_nn = sum(b.size for b in nn_b)
        soc_blocks, soc_b = ([qp.soc.A], [qp.soc.b]) if qp.soc is not None else ([], [])
        blocks = zero_blocks + nn_blocks + soc_blocks
        A = rows_to_csc(n, blocks)
        b = np.concatenate(zero_b + nn_b + soc_b) if blocks else np.zeros(0)
        cones = []
        if self._n_zero:
            cones.append(clarabel.ZeroConeT(self._n_zero))
        if self._n_nn:
            cones.append(clarabel.NonnegativeConeT(self._n_nn))
        if qp.soc is not None:
            cones.extend(clarabel.SecondOrderConeT(d) for d in qp.soc.dims)
        s = self._clarabel_settings()
        self._A, self._b, self._cones, self._s = A, b, cones, s
        try:
            self._solver = clarabel.DefaultSolver(self.U, np.array(qp.q), A, b, cones, s)
        except Exception as err:  # the Rust side raises plain Python exceptions
            raise SolverError(f"Clarabel setup failed: {err}") from err

    def _clarabel_settings(self, **overrides: Any) -> Any:
        """Clarabel's settings object: our defaults, then the caller's, then ``overrides``."""
        s = self._clarabel.DefaultSettings()
        s.verbose = self.verbose
        # Presolve only drops rows with huge b (we never build those) and forbids updates.
        s.presolve_enable = False
        s.input_sparse_dropzeros = False
        for key, value in self.settings.items():
            if not hasattr(s, key):
                raise InputError(f"settings: unknown Clarabel setting '{key}'")
            try:
                setattr(s, key, value)
            except (TypeError, ValueError) as err:
                raise InputError(f"settings: bad value for Clarabel setting '{key}': {value!r}") from err
        for key, value in overrides.items():
            setattr(s, key, value)
        return s

    def update(self, qp: QP, P_values: np.ndarray | None, q_changed: bool) -> None:
        self.qp = qp
        kw: dict[str, Any] = {}
        if P_values is not None:
            kw["P"] = P_values
        if q_changed:
            kw["q"] = np.array(qp.q)
        if not kw:
            return
        if not self._solver.is_data_update_allowed():
            self.U = _triu_pattern(qp.P, self.U)
            t0 = time.perf_counter()
            self._setup()
            self.setup_seconds = time.perf_counter() - t0
            return
        try:
            self._solver.update(**kw)
        except Exception as err:
            raise SolverError(f"Clarabel data update failed: {err}") from err

    #: Clarabel statuses after which one retry without equilibration is made.
    _RETRY = ("MaxIterations", "InsufficientProgress", "NumericalError")

    def solve(self, warm_start: np.ndarray | QPSolution | None = None) -> QPSolution:
        # Interior point: no warm start.
        t0 = time.perf_counter()
        try:
            sol = self._solver.solve()
        except Exception as err:
            raise SolverError(f"Clarabel solve failed: {err}") from err
        final = backend_status = str(sol.status)
        iterations = int(sol.iterations)
        if final in self._RETRY and self._s.equilibrate_enable and "equilibrate_enable" not in self.settings:
            # Measured: on some small problems with purely linear variables (zero P
            # diagonal) Clarabel's Ruiz equilibration stalls the iterations (200 without
            # progress), while the same problem without it solves in about 10. Retry once.
            again = self._solve_unequilibrated()
            if again is not None:
                iterations += int(again.iterations)
                if str(again.status) in ("Solved", "AlmostSolved"):
                    sol, final = again, str(again.status)
                    backend_status = f"{backend_status}, then {final} without equilibration"
        solve_s = time.perf_counter() - t0
        status = self._STATUS.get(final, "error")
        qp = self.qp
        zdual = np.asarray(sol.z, dtype=np.float64)
        duals = None
        if zdual.size == self._n_zero + self._n_nn + (0 if qp.soc is None else qp.soc.A.shape[0]):
            k = 0
            dual_eq = zdual[k : k + qp.n_eq] if qp.n_eq else None
            k += qp.n_eq
            bounds = np.zeros(qp.n)
            nf, nu, nl = self._n_bounds
            bounds[self._fixed] = zdual[k : k + nf]
            k += nf
            dual_ineq = zdual[k : k + qp.n_ineq] if qp.n_ineq else None
            k += qp.n_ineq
            bounds[self._has_ub] += zdual[k : k + nu]
            k += nu
            bounds[self._has_lb] -= zdual[k : k + nl]
            duals = (dual_eq, dual_ineq, bounds)
        return _make_solution(
            qp,
            self.name,
            status,
            sol.x,
            duals=duals,
            iterations=iterations,
            setup_seconds=self.setup_seconds,
            solve_seconds=solve_s,
            raw=sol,
            backend_status=backend_status,
            reported_dual_residual=float(sol.r_dual),
        )

    def _solve_unequilibrated(self) -> Any:
        """The current data solved again with equilibration off (None if that fails to run)."""
        U = _triu_pattern(self.qp.P, self.U)  # self.qp is the current data (see update)
        s = self._clarabel_settings(equilibrate_enable=False)
        try:
            return self._clarabel.DefaultSolver(U, np.array(self.qp.q), self._A, self._b, self._cones, s).solve()
        except Exception:  # the caller reports the first solve's status
            return None


BACKEND = Backend(
    "clarabel",
    "clarabel",
    "clarabel",
    ClarabelSession,
    # Clarabel's iterative refinement of every KKT solve costs about a third of its time on
    # the city networks and changes neither the iteration count nor the verified solution
    # there (the tolerances stay the defaults). The path form keeps it: its fixed-flow
    # problems need the refinement.
    network_flow_settings={"iterative_refinement_enable": False},
    relative_tolerances=True,
    warm_starts=False,
    cones=True,
)
