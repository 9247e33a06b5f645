"""What every variable layout owns: the maps from the QP's z back to flows, and its rows.

A layout is the variable vector ``z`` of one formulation's QP: its index maps to edge truck
flows x (veh/h) and truck arrivals y (trucks/h), its bounds, and how a solution z becomes
hub-rooted truck paths (its decomposition). Its constraint rows are returned beside it
(:class:`QPRows`) by the layout's builder; the objective is the problem's
(:mod:`bimodal.problem`), mapped through ``x_of_z`` and ``y_of_z``.

To add a variable kind (SPEC section 8's per-hub arrivals or drone-edge flows): a new
layout module in this package with its builder, maps and decomposition, and one branch
in :func:`bimodal.problem.layout_for`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import scipy.sparse as sp

from .._arrays import dot
from ..decomposition import PathFlows
from ..network import RoadNetwork

__all__ = ["Layout", "QPRows", "freeze"]


def freeze(*arrays: np.ndarray | sp.spmatrix | None) -> None:
    """Make numpy arrays and the arrays inside scipy sparse matrices read-only."""
    for a in arrays:
        if a is None:
            continue
        if sp.issparse(a):
            for part in ("data", "indices", "indptr"):
                if hasattr(a, part):
                    getattr(a, part).flags.writeable = False
        else:
            a.flags.writeable = False


@dataclass(frozen=True, eq=False)
class QPRows:
    """The constraint rows of a layout: ``A_eq z = b_eq``, ``A_ineq z <= b_ineq``."""

    A_eq: sp.csr_matrix | None
    b_eq: np.ndarray | None
    A_ineq: sp.csr_matrix | None
    b_ineq: np.ndarray | None


@dataclass(frozen=True, eq=False)
class Layout(ABC):
    """The variables ``z`` of one QP and their meaning.

    Attributes
    ----------
    x_of_z, y_of_z
        Sparse maps from z to edge truck flows (veh/h, over *all* edges) and truck arrivals
        (trucks/h, over all nodes).
    y_offset
        The constant part of y: ``y = y_of_z @ z + y_offset`` (None means 0).
    lb, ub
        Bounds on z.
    """

    #: "link" or "path": the formulation of SPEC section 3 or 5 this layout writes.
    formulation: ClassVar[str]
    #: Whether the Hessian over z is diagonal (x is a scaled block of z).
    diagonal_hessian: ClassVar[bool]

    x_of_z: sp.csr_matrix
    y_of_z: sp.csr_matrix
    y_offset: np.ndarray | None
    lb: np.ndarray
    ub: np.ndarray

    def __post_init__(self) -> None:
        freeze(self.x_of_z, self.y_of_z, self.y_offset, self.lb, self.ub)

    @property
    def n_z(self) -> int:
        """Number of QP variables."""
        return int(self.x_of_z.shape[1])

    @property
    def n_paths(self) -> int | None:
        """Size of the path set the QP is over (None for the link form)."""
        return None

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Edge truck flows x (veh/h) and truck arrivals y (trucks/h) of a solution z."""
        y = self.y_of_z @ z
        return self.x_of_z @ z, y if self.y_offset is None else y + self.y_offset

    @abstractmethod
    def path_flows(self, network: RoadNetwork, hub: int, z: np.ndarray, x: np.ndarray,
                   tolerance: float) -> PathFlows:
        """Hub-rooted truck paths carrying z (decomposed, or read off path variables).

        ``x`` is the (snapped) edge flow of z; ``tolerance`` (trucks/h) the verification
        tolerance below which a path flow is round-off.
        """

    def hessian_diagonal(self, p_x: np.ndarray) -> np.ndarray:
        """The diagonal of ``X' diag(p_x) X`` over z, ``X = x_of_z``: the QP's Hessian where it is
        diagonal (:attr:`diagonal_hessian`: x is a scaled block of z)."""
        from .._sparse import transpose_times

        return transpose_times(self.x_of_z, p_x, squared=True)

    def linear_and_constant(self, T, scale: float) -> tuple[np.ndarray, float]:
        """The QP's linear term over z and its constant, in units of ``scale`` per hour of J:
        ``X' q_x + Y' q_y`` and J's constant (plus the fixed arrivals' term). ``T`` is the
        problem's :class:`~bimodal.problem.ObjectiveTerms`."""
        from .._sparse import transpose_times

        q = transpose_times(self.x_of_z, T.q_x * scale) + transpose_times(self.y_of_z, T.q_y * scale)
        constant = T.constant * scale
        if self.y_offset is not None:
            constant += dot(T.q_y, self.y_offset) * scale  # fixed arrivals: their term is a constant
        return np.asarray(q, dtype=float), constant

    #: Whether :meth:`path_flows` re-derives x and y from the paths (decompositions do;
    #: path variables carry the paths themselves).
    decomposes: ClassVar[bool] = True
