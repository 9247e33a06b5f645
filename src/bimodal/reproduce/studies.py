"""The paper's two studies, solved: the example network (Table III) and Sioux Falls (Table IV).

:func:`run_studies` solves every :class:`Study` (SPEC section 7) with a latency model over
a gamma sweep that contains the tables' gammas 0, 1/2 and 1, without and with drones;
Sioux Falls is solved under both edge-length readings (great-circle distances, the main
result, and the TNTP length column as miles).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from ..errors import InputError
from ..latency import LatencyModel
from ..report import grid_cells
from ..results import Plan

__all__ = [
    "PAPER_TABLE_III",
    "PAPER_TABLE_IV",
    "TABLE_GAMMAS",
    "METRICS",
    "STUDIES",
    "Study",
    "StudyResult",
    "sweep_gammas",
    "run_studies",
]

#: Paper Table III (example network): (gamma, drones) -> (societal, parcel) latency, min.
PAPER_TABLE_III: dict[tuple[float, bool], tuple[float, float]] = {
    (0.0, False): (1.98, 2.29),
    (0.0, True): (1.86, 2.02),
    (0.5, False): (1.98, 1.81),
    (0.5, True): (1.89, 1.70),
    (1.0, False): (1.98, 1.63),
    (1.0, True): (1.93, 1.38),
}

#: Paper Table IV (Sioux Falls): (gamma, drones) -> (societal, parcel) latency, min.
PAPER_TABLE_IV: dict[tuple[float, bool], tuple[float, float]] = {
    (0.0, False): (9.33, 10.97),
    (0.0, True): (8.70, 7.79),
    (0.5, False): (9.39, 8.94),
    (0.5, True): (8.82, 7.33),
    (1.0, False): (9.51, 8.29),
    (1.0, True): (9.00, 7.20),
}

TABLE_GAMMAS: tuple[float, ...] = (0.0, 0.5, 1.0)

METRICS = ("societal", "parcel")


@dataclass(frozen=True)
class Study:
    """One of the paper's studies: a built-in scenario and the paper table it reproduces."""

    id: str
    scenario: str
    table: str                      # "III" or "IV"
    paper: Mapping[tuple[float, bool], tuple[float, float]]
    edge_length_reading: str
    main: bool                      # the main result for its table
    title: str


STUDIES: tuple[Study, ...] = (
    Study("example", "example", "III", PAPER_TABLE_III, "stated lengths (2 km three-lane, 0.5 km two-lane)",
          True, "Example network (paper Table III)"),
    Study("sioux-falls", "sioux-falls", "IV", PAPER_TABLE_IV, "great-circle distance between node coordinates",
          True, "Sioux Falls, great-circle edge lengths (paper Table IV, main reading)"),
    Study("sioux-falls-length-column", "sioux-falls-length-column", "IV", PAPER_TABLE_IV,
          "TNTP length column taken as miles", False,
          "Sioux Falls, TNTP length column as miles (paper Table IV, second reading)"),
)


@dataclass(frozen=True, eq=False)
class StudyResult:
    """The solved plans of one study: every gamma of the sweep, without and with drones."""

    study: Study
    plans: tuple[Plan, ...]
    seconds: float = 0.0

    @property
    def scenario(self):
        return self.plans[0].scenario

    @property
    def gammas(self) -> tuple[float, ...]:
        return tuple(sorted({p.gamma for p in self.plans}))

    def plan(self, gamma: float, drones: bool) -> Plan:
        """The plan at ``gamma`` (to 1e-12) with or without drones."""
        for p in self.plans:
            if p.drones == drones and abs(p.gamma - gamma) <= 1e-12:
                return p
        raise KeyError(f"study {self.study.id!r}: no plan at gamma={gamma:g}, drones={drones}")

    def table_plans(self) -> list[Plan]:
        return [self.plan(g, d) for g in TABLE_GAMMAS for d in (False, True)]

    def cells(self) -> dict[tuple[float, bool], tuple[float, float]]:
        """(gamma, drones) -> (societal, parcel) latency in minutes at the table gammas."""
        return grid_cells(self.table_plans())


def sweep_gammas(points: int) -> tuple[float, ...]:
    """``points`` gammas evenly spaced over [0, 1], plus the tables' 0, 1/2 and 1."""
    if not isinstance(points, int) or isinstance(points, bool) or points < 2:
        raise InputError(f"sweep_points is {points!r}, expected an integer >= 2")
    gs = {i / (points - 1) for i in range(points)} | set(TABLE_GAMMAS)
    return tuple(sorted(gs))


def run_studies(
    latency_model: LatencyModel,
    *,
    data_dir: str | Path | None = None,
    solver: str = "clarabel",
    sweep_points: int = 11,
    progress: Callable[[str], Any] | None = None,
    studies: Sequence[Study] = STUDIES,
) -> dict[str, StudyResult]:
    """Solve every study over the gamma sweep, without and with drones.

    Parameters
    ----------
    latency_model
        The edge latency weights.
    data_dir
        Folder laid out like the TransportationNetworks repository (default: ``BIMODAL_DATA``,
        the cache, download).
    solver
        QP backend.
    sweep_points
        Gammas evenly spaced over [0, 1] for the trade-off curves (0, 1/2, 1 always added).
    progress
        Called with one line per study.
    """
    from ..planner import run_grid
    from ..scenario import load_scenario

    gammas = sweep_gammas(sweep_points)
    out: dict[str, StudyResult] = {}
    for st in studies:
        t0 = time.perf_counter()
        sc = load_scenario(st.scenario, data_dir=data_dir)
        plans = run_grid(sc, latency_model, gammas=gammas, drones=(False, True), solver=solver)
        res = StudyResult(study=st, plans=tuple(plans), seconds=time.perf_counter() - t0)
        out[st.id] = res
        if progress is not None:
            n_paths = plans[0].n_paths
            progress(
                f"{st.id}: solved {len(plans)} plans ({len(gammas)} gammas x without/with drones"
                + (f", {n_paths:,} paths" if n_paths is not None else "")
                + f") in {res.seconds:.1f} s"
            )
    return out
