"""Factorisations of symmetric positive definite sparse matrices that keep their pattern.

The network solver (:mod:`bimodal.strategies.network`) factorises a weighted graph Laplacian
of the same sparsity pattern in every interior-point iteration: the ordering and symbolic
analysis are done once, only the numbers are refactorised.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

__all__ = ["SPDFactor"]


class SPDFactor:
    """Factorise and solve symmetric positive definite systems given by their upper triangle.

    QDLDL (the ``network`` extra: ``pip install bimodal[network]``) does its AMD ordering
    and symbolic analysis on the first matrix and only refactorises the numbers of later
    ones of the same pattern (the interior point's normal matrices); without it, or if it
    meets a zero pivot, SuperLU (symmetric mode) factorises the full matrix.
    """

    def __init__(self) -> None:
        self.solver = None
        self.lu = None
        try:
            import qdldl
        except ImportError:  # pragma: no cover - depends on the extra
            qdldl = None
        self.qdldl = qdldl

    def factor(self, M_upper: sp.csc_matrix) -> bool:
        """Factorise ``M`` (its upper triangle, CSC); False if it is singular."""
        self.lu = None
        if self.qdldl is not None:
            try:
                if self.solver is None:
                    self.solver = self.qdldl.Solver(M_upper, upper=True)
                else:
                    self.solver.update(M_upper, upper=True)
                return True
            except Exception:  # noqa: BLE001 - a zero pivot: SuperLU with pivoting below
                self.solver = None
        full = (M_upper + M_upper.T - sp.diags(M_upper.diagonal())).tocsc()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                self.lu = spla.splu(full, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                                    options=dict(SymmetricMode=True))
            except RuntimeError:
                return False
        return True

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return self.lu.solve(rhs) if self.lu is not None else self.solver.solve(rhs)
