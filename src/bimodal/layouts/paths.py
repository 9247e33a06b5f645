"""The path form with explicit path-flow variables (SPEC section 5).

Lifted: ``z = [f (n_paths); x (n_edges)]`` with ``x = A f`` as equality rows and the
diagonal Hessian on x. Explicit: ``z = f`` with the Hessian ``A' diag(p_x) A`` written out
(dense wherever paths share edges). Both are the exact path formulation; the lifted one is
much faster to solve.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import scipy.sparse as sp

from ..decomposition import PathFlows
from ..network import RoadNetwork
from ..paths import PathSet
from .base import Layout, QPRows, freeze

__all__ = ["PathLayout", "LiftedPathLayout", "ExplicitPathLayout", "build_path_layout", "used_path_flows"]


def used_path_flows(paths: PathSet, f: np.ndarray, x: np.ndarray, tolerance: float) -> PathFlows:
    """The paths with flow above round-off (``tolerance * 1e-3`` trucks/h) and that flow."""
    f = np.maximum(f, 0.0)
    used = f > tolerance * 1e-3
    sub = paths.subset(np.flatnonzero(used))
    fu = f[used]
    resid = float(np.abs(sub.edge_incidence() @ fu - x).max(initial=0.0))
    return PathFlows(paths=sub, flow_veh_h=fu, cycle_flow_cancelled_veh_h=0.0, residual_max=resid)


@dataclass(frozen=True, eq=False)
class PathLayout(Layout):
    """Variables with one flow per path of ``paths`` (trucks/h); ``f = f_of_z @ z``.

    ``budget_row`` is the budget's row among the layout's inequality rows (None: no budget
    row, without drones); rows a problem adds (a cone program's, the fit domain's) follow
    the layout's, so it is also the row in the problem's ``A_ineq``.
    """

    formulation: ClassVar[str] = "path"
    decomposes: ClassVar[bool] = False

    paths: PathSet
    f_of_z: sp.csr_matrix
    budget_row: int | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        freeze(self.f_of_z)

    @property
    def n_paths(self) -> int:
        return self.paths.n_paths

    def path_flows(self, network: RoadNetwork, hub: int, z: np.ndarray, x: np.ndarray,
                   tolerance: float) -> PathFlows:
        return used_path_flows(self.paths, self.f_of_z @ z, x, tolerance)


@dataclass(frozen=True, eq=False)
class LiftedPathLayout(PathLayout):
    """``z = [f; x]`` with ``x = A f``: a diagonal Hessian on x."""

    diagonal_hessian: ClassVar[bool] = True


@dataclass(frozen=True, eq=False)
class ExplicitPathLayout(PathLayout):
    """``z = f``: the Hessian ``A' diag(p_x) A`` over path flows."""

    diagonal_hessian: ClassVar[bool] = False


def build_path_layout(paths: PathSet, n_nodes: int, n_edges: int, drones: bool, reachable: np.ndarray,
                      cap: np.ndarray, budget_coef: float, budget_rhs: float, *,
                      lifted: bool) -> tuple[PathLayout, QPRows]:
    """The layout and rows of the path form over ``paths``.

    Demand rows ``y_v <= d_v / m`` (``=`` without drones) at the ``reachable`` nodes, and
    with drones the budget row ``budget_coef * sum(y) <= budget_rhs``.
    """
    n, m_e = n_nodes, n_edges
    n_p = paths.n_paths
    A = paths.edge_incidence().tocsr()
    B = paths.end_incidence().tocsr()
    dest = np.flatnonzero(reachable)
    if not lifted:
        n_z = n_p
        f_of_z = sp.eye(n_p, format="csr")
        x_of_z, y_of_z = A, B
        link_rows = link_rhs = None
    else:
        n_z = n_p + m_e
        f_of_z = sp.eye(n_p, n_z, format="csr")
        x_of_z = sp.eye(m_e, n_z, k=n_p, format="csr")
        y_of_z = sp.hstack([B, sp.csr_matrix((n, m_e))], format="csr")
        # x = A f
        link_rows, link_rhs = sp.hstack([A, -sp.eye(m_e, format="csr")], format="csr"), np.zeros(m_e)
    lb, ub = np.zeros(n_z), np.full(n_z, np.inf)
    ends = y_of_z[dest]
    eq = [(link_rows, link_rhs)] if link_rows is not None else []
    ineq = []
    if drones:
        ineq.append((ends, cap[dest]))
        row = sp.csr_matrix(budget_coef * np.asarray(y_of_z.sum(axis=0)).ravel())
        ineq.append((row, np.array([budget_rhs])))
    else:
        eq.append((ends, cap[dest]))
    rows = QPRows(
        A_eq=sp.vstack([r for r, _ in eq], format="csr") if eq else None,
        b_eq=np.concatenate([b for _, b in eq]) if eq else None,
        A_ineq=sp.vstack([r for r, _ in ineq], format="csr") if ineq else None,
        b_ineq=np.concatenate([b for _, b in ineq]) if ineq else None,
    )
    cls = LiftedPathLayout if lifted else ExplicitPathLayout
    return cls(x_of_z=x_of_z, y_of_z=y_of_z, y_offset=None, lb=lb, ub=ub, paths=paths, f_of_z=f_of_z,
               budget_row=rows.A_ineq.shape[0] - 1 if drones else None), rows
