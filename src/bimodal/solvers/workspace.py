"""A backend set up once for sweeps in which only P's values and q change.

:class:`QPWorkspace` keeps a backend's :class:`~bimodal.solvers._convert.Session` between
solves, e.g. over gamma: backends that update their data in place keep their symbolic
factorisation. It knows backends only through the :class:`~bimodal.solvers._convert.Backend`
registry entry and the session protocol (``U``, ``update``, ``solve``,
``reset_warm_start``, and the capability :attr:`Backend.warm_starts`), never by class.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import numpy as np
import scipy.sparse as sp

from ._convert import _values_on_pattern
from .qp import QP, QPSolution, _check_qp
from .registry import backend

__all__ = ["QPWorkspace"]


class QPWorkspace:
    """A backend set up once for a sweep in which only P's values and q change.

    OSQP and Clarabel update their data in place (``update(Px=..., q=...)``,
    ``DefaultSolver.update(P=..., q=...)``) and keep their symbolic factorisation; HiGHS
    solves afresh. A new P must have its nonzeros inside the pattern the workspace was
    built on (the union of ``qp.P``'s pattern, explicit zeros included, and
    ``P_pattern``); otherwise the backend is set up again on the wider pattern.

    Parameters
    ----------
    qp : QP
    solver : str
    settings : mapping, optional
    verbose : bool
    P_pattern : sparse matrix, optional
        Extra entries to reserve in P's pattern, e.g. the pattern of P at gamma > 0 when
        starting a sweep at gamma = 0 where P = 0.

    Examples
    --------
    >>> ws = QPWorkspace(qp, "osqp")                          # doctest: +SKIP
    >>> sols = [ws.solve(P=P_of(g), q=q_of(g)) for g in gammas]  # doctest: +SKIP
    """

    def __init__(
        self,
        qp: QP,
        solver: str = "clarabel",
        settings: Mapping[str, Any] | None = None,
        *,
        verbose: bool = False,
        P_pattern: sp.spmatrix | None = None,
    ) -> None:
        self.backend = backend(solver)
        self.qp = _check_qp(qp)
        self._session = self.backend.open(qp, settings=settings, verbose=verbose, P_pattern=P_pattern)
        self.last: QPSolution | None = None
        self.rebuilds = 0

    @property
    def solver(self) -> str:
        """The backend's name."""
        return self.backend.name

    def solve(
        self,
        P: sp.spmatrix | None = None,
        q: np.ndarray | None = None,
        warm_start: bool | np.ndarray | QPSolution = True,
    ) -> QPSolution:
        """Solve with new P (full symmetric, same pattern) and/or q, else the current data.

        Parameters
        ----------
        P, q : optional
            New objective data; the constraints, bounds and constant are kept.
        warm_start : bool, array or QPSolution
            True: start from the previous solution (primal and dual) where the backend
            can (OSQP); False: start cold; an array or solution: start from it. Only
            OSQP uses it, and it pays only when the data change little between solves
            (measured on a 10-step sweep of an n = 2000 QP scaling P and q by up to 2x:
            9,500 iterations warm vs 7,900 cold). After a data update OSQP's rho is
            reset either way.

        Returns
        -------
        QPSolution
            For the updated QP (``self.qp``).
        """
        changes: dict[str, Any] = {}
        if P is not None:
            changes["P"] = P
        if q is not None:
            changes["q"] = q
        session = self._session
        if changes:
            new_qp = dataclasses.replace(self.qp, **changes)
            P_values = None
            if P is not None:
                P_values = _values_on_pattern(session.U, new_qp.P)
                if P_values is None:
                    # new entries outside the pattern: set up again on the union
                    session = self.backend.open(
                        new_qp, settings=session.settings, verbose=session.verbose, P_pattern=session.U
                    )
                    self._session = session
                    self.rebuilds += 1
            if session.qp is not new_qp:
                session.update(new_qp, P_values, q is not None)
            self.qp = new_qp
        x0: np.ndarray | QPSolution | None = None
        if isinstance(warm_start, (np.ndarray, QPSolution)):
            x0 = warm_start
        elif warm_start is True:
            if self.last is not None and self.last.found:
                x0 = self.last
        elif self.backend.warm_starts:
            session.reset_warm_start()
        sol = session.solve(x0)
        self.last = sol
        return sol
