"""From a QP solution z to verified flows: check, snap round-off, decompose into paths.

Every strategy's z goes through :func:`verified_flows` before it becomes a plan (and the
link relaxation of a path form reads its certificate off the same paths).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .decomposition import PathFlows
from .errors import SolverError
from .layouts import LinkLayout
from .layouts.hubs import HubLinkLayout, OperationsLayout
from .lazy_paths import Decompose, DeferredPathFlows
from .problem import DeliveryProblem
from .verification import Verification, verifier

__all__ = ["VerifiedFlows", "verified_flows", "Decompose", "DeferredPathFlows"]


@dataclass(frozen=True, eq=False)
class VerifiedFlows:
    """Edge flows x (veh/h), arrivals y (trucks/h) and the truck paths that carry them."""

    x_veh_h: np.ndarray
    y_trucks_h: np.ndarray
    path_flows: PathFlows
    verification: Verification
    #: Parcels/h on every drone edge of ``scenario.ops`` (several hubs or drone limits), else None.
    drone_parcels_h: np.ndarray | None = None


def verified_flows(problem: DeliveryProblem, z: np.ndarray, *, what: str, solver: str,
                   decompose: Decompose | str = Decompose.ALL) -> VerifiedFlows:
    """The flows of z, verified against every constraint, with their truck paths.

    Round-off below the verification tolerance is clipped (reports never show -1e-12
    trucks). Where the layout decomposes z into paths, x and y are then re-derived from
    the paths: they differ from the solver's only by its round-off (conservation holds to
    its tolerance, tiny cycles may be left), and then paths, x and y agree exactly.
    ``decompose`` LAZY or NONE (link layouts only): no decomposition now, the paths are a
    :class:`DeferredPathFlows` of the verified x.

    Raises
    ------
    SolverError
        The solution, or its decomposition, fails verification.
    """
    sc = problem.scenario
    x, y = problem.split(z)
    layout = problem.layout
    a = layout.drone_flows(z) if isinstance(layout, OperationsLayout) else None
    verify = verifier(sc)  # (the solver's flows, then the paths')
    check = verify(problem.drones, x, y, a)
    if not check.ok:
        raise SolverError(f"{what}: solver {solver} returned a solution that fails verification: {check.worst()}",
                          solver=solver)
    snap = check.tolerance * 1e-3
    x = np.where(x <= snap, 0.0, x)
    y = np.where(y <= snap, 0.0, np.minimum(y, sc.demand_parcels_h / sc.parcels_per_truck))
    if a is not None:
        a = np.where(a <= snap * sc.parcels_per_truck, 0.0, a)
    mode = Decompose(decompose)
    if mode is not Decompose.ALL and isinstance(layout, (LinkLayout, HubLinkLayout)):  # paths from x alone
        deferred = DeferredPathFlows(mode, lambda: layout.path_flows(sc.network, sc.hub, z, x, check.tolerance))
        return VerifiedFlows(x_veh_h=x, y_trucks_h=y, path_flows=deferred, verification=check,  # type: ignore[arg-type]
                             drone_parcels_h=a)
    path_flows = layout.path_flows(sc.network, sc.hub, z, x, check.tolerance)
    if layout.decomposes:
        x = path_flows.edge_flow_veh_h()
        y = path_flows.end_flow()
        y[sc.hub] = 0.0
        check = verify(problem.drones, x, y, a)
        if not check.ok:
            raise SolverError(f"{what}: the decomposed flows fail verification: {check.worst()}", solver=solver)
        path_flows = path_flows.exact()
    return VerifiedFlows(x_veh_h=x, y_trucks_h=y, path_flows=path_flows, verification=check, drone_parcels_h=a)
