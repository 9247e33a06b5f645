"""A QP restricted to some of its variables, the others fixed and eliminated.

:func:`restrict_qp` fixes the variables outside a mask ``free`` at given values and
eliminates them: with ``f`` the free and ``c`` the fixed indices and ``v`` the fixed
values, the restricted QP in ``z_f`` has

    P_ff,   q_f + P_fc v,   constant + q_c'v + 1/2 v'P_cc v,
    A_f z_f = b - A_c v  (for the equality and the inequality rows),

with the rows left without a free variable dropped (they hold, or fail, at the fixed
values alone) and the bounds of the free variables. :meth:`RestrictedQP.lift` puts a
restricted solution back into the full ``z``. The planner uses it to solve the link form
over a subset of edges and to break ties on an optimal face.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from .._arrays import dot
from ..errors import InputError
from .qp import QP, _readonly

__all__ = ["RestrictedQP", "restrict_qp"]


@dataclass(frozen=True, eq=False)
class RestrictedQP:
    """A QP over the free variables of another, the rest fixed (see :func:`restrict_qp`).

    Attributes
    ----------
    qp : QP
        The restricted problem, in the variables ``z[free]`` (in their order). Its
        equality rows are the kept equality rows of the original, in order, followed by
        the kept rows of ``extra_eq``; its inequality rows the kept inequality rows.
    free : array of bool, shape (n,)
        The mask of free variables over the original ``z`` (read-only).
    kept_eq_rows : array of bool, shape (n_eq,)
        Which equality rows of the original QP were kept (they have a free variable).
    """

    qp: QP
    free: np.ndarray
    kept_eq_rows: np.ndarray

    @property
    def n_full(self) -> int:
        """Number of variables of the original QP."""
        return int(self.free.shape[0])

    def lift(self, z_sub: Any, values: Any) -> np.ndarray:
        """The full ``z``: ``values`` with the free part replaced by ``z_sub``.

        Parameters
        ----------
        z_sub : array, shape (n_free,)
            A point of the restricted QP, e.g. its solution's ``z``.
        values : array, shape (n,)
            The full vector the fixed variables were taken from (its free entries are
            overwritten); not modified.

        Returns
        -------
        array, shape (n,)
            A new float64 array.

        Raises
        ------
        InputError
            On a shape mismatch.
        """
        z = np.array(values, dtype=float)
        if z.shape != (self.n_full,):
            raise InputError(f"values: expected shape ({self.n_full},), got {z.shape}")
        z_sub = np.asarray(z_sub, dtype=float)
        if z_sub.shape != (self.qp.n,):
            raise InputError(f"z_sub: expected shape ({self.qp.n},), got {z_sub.shape}")
        z[self.free] = z_sub
        return z


def restrict_qp(
    qp: QP,
    free: Any,
    values: Any,
    extra_eq: tuple[sp.spmatrix, np.ndarray] | None = None,
) -> RestrictedQP:
    """``qp`` with the variables outside ``free`` fixed at ``values`` and eliminated.

    Rows left without a free variable are dropped (they hold at the fixed values).

    Parameters
    ----------
    qp : QP
    free : array of bool, shape (n,)
        The variables that stay free.
    values : array, shape (n,)
        Values of the fixed variables (the free entries are ignored).
    extra_eq : (sparse matrix (k, n), array (k,)), optional
        ``(row, rhs)``: equality rows over the full ``z`` to add, restricted the same way
        and placed after ``qp``'s kept equality rows.

    Returns
    -------
    RestrictedQP

    Raises
    ------
    InputError
        If ``qp`` is not a QP, or on a wrong type or shape of ``free``, ``values`` or
        ``extra_eq`` (or invalid restricted data, as the :class:`QP` constructor finds it).
    """
    if not isinstance(qp, QP):
        raise InputError(f"qp: expected a bimodal.solvers.QP, got {type(qp).__name__}")
    if qp.soc is not None:  # its cone rows would be dropped, not restricted
        raise InputError("qp: restrict_qp restricts quadratic programs, and this one has second-order cone rows",
                         parameter="qp")
    free = np.asarray(free)
    if free.dtype != np.bool_ or free.shape != (qp.n,):
        raise InputError(f"free: expected a boolean mask of shape ({qp.n},), got {free.dtype} {free.shape}")
    values = np.asarray(values, dtype=np.float64)
    if values.shape != (qp.n,):
        raise InputError(f"values: expected shape ({qp.n},), got {values.shape}")
    if extra_eq is not None:
        if (not isinstance(extra_eq, (tuple, list)) or len(extra_eq) != 2 or not sp.issparse(extra_eq[0])
                or extra_eq[0].shape[1] != qp.n):
            raise InputError(f"extra_eq: expected (a sparse matrix with {qp.n} columns, its right-hand side)")
        if np.shape(extra_eq[1]) != (extra_eq[0].shape[0],):
            raise InputError(f"extra_eq: expected a right-hand side of length {extra_eq[0].shape[0]}")

    f, c = np.flatnonzero(free), np.flatnonzero(~free)
    v = values[c]
    P = qp.P.tocsc()
    Pf = P[:, f].tocsr()
    P_ff = Pf[f]
    q = qp.q[f] + P[:, c].tocsr()[f] @ v
    const = qp.constant + dot(qp.q[c], v) + 0.5 * dot(v, P[:, c].tocsr()[c] @ v)

    def rows(A: Any, b: Any) -> tuple[Any, Any, np.ndarray]:
        """The rows of A z = b (or <=) over z_f, those with a free variable, and their mask."""
        Ac = A.tocsc()
        Af = Ac[:, f].tocsr()
        bf = b - Ac[:, c] @ v
        keep = np.diff(Af.indptr) > 0
        return (Af[keep], bf[keep], keep) if keep.any() else (None, None, keep)

    A_eq = b_eq = None
    kept_eq = np.zeros(0, bool)
    if qp.A_eq is not None:
        A_eq, b_eq, kept_eq = rows(qp.A_eq, qp.b_eq)
    if extra_eq is not None:
        Ae, be, _ = rows(extra_eq[0], extra_eq[1])
        if Ae is not None:
            A_eq = Ae if A_eq is None else sp.vstack([A_eq, Ae], format="csr")
            b_eq = be if b_eq is None else np.concatenate([b_eq, be])
    A_ineq = b_ineq = None
    if qp.A_ineq is not None:
        A_ineq, b_ineq, _ = rows(qp.A_ineq, qp.b_ineq)
    sub = QP(P=P_ff, q=q, constant=const, A_eq=A_eq, b_eq=b_eq, A_ineq=A_ineq, b_ineq=b_ineq,
             lb=None if qp.lb is None else qp.lb[f], ub=None if qp.ub is None else qp.ub[f])
    return RestrictedQP(qp=sub, free=_readonly(free.copy()), kept_eq_rows=_readonly(kept_eq))
