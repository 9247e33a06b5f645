"""Variable layouts: one module per way of writing the QP's variables.

=====================  ==========================================================
:mod:`.link`           the link form over its free variables (edges, arrivals)
:mod:`.hops`           the path form P_K on the hop-expanded network
:mod:`.paths`          the path form with explicit path flows (lifted, explicit)
=====================  ==========================================================

Each layout owns its index maps back to edge, node and path flows, its bounds and its
decomposition into truck paths (:class:`~bimodal.layouts.base.Layout`); its builder
returns the constraint rows beside it.
"""

from .base import Layout, QPRows
from .hops import HopLayout, build_hop_layout
from .link import BudgetRow, LinkLayout, build_link_layout
from .paths import ExplicitPathLayout, LiftedPathLayout, PathLayout, build_path_layout

__all__ = [
    "Layout",
    "QPRows",
    "LinkLayout",
    "BudgetRow",
    "HopLayout",
    "PathLayout",
    "LiftedPathLayout",
    "ExplicitPathLayout",
    "build_link_layout",
    "build_hop_layout",
    "build_path_layout",
]
