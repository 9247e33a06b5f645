"""Reports over several plans: the paper's table layout and the ``--json`` document.

Data flows one way, scenario -> problem -> solver -> plan (:mod:`bimodal.results`) ->
report / plotting: this module reads plans and is read by :mod:`bimodal.plotting` (for
:func:`gamma_label`); it imports no other module of the package at run time, and neither
:mod:`bimodal.results` nor anything below it imports this one.
"""

from __future__ import annotations

from fractions import Fraction
from typing import TYPE_CHECKING, Any, Sequence

if TYPE_CHECKING:  # pragma: no cover - annotations only
    from .latency import LatencyModel
    from .results import Plan

__all__ = ["gamma_label", "grid_cells", "paper_table", "runs_document", "latency_model_summary", "budget_table",
           "budget_document"]


def gamma_label(gamma: float) -> str:
    """``0``, ``1/2``, ``1``: gammas as the paper writes them."""
    fr = Fraction(gamma).limit_denominator(12)
    return str(fr) if abs(float(fr) - gamma) < 1e-12 else f"{gamma:g}"


def grid_cells(plans: Sequence[Plan]) -> dict[tuple[float, bool], tuple[float, float]]:
    """(gamma, drones) -> (societal, parcel) latency in minutes."""
    return {
        (p.gamma, p.drones): (p.metrics.societal_latency_min, p.metrics.parcel_latency_min) for p in plans
    }


def paper_table(
    plans: Sequence[Plan],
    *,
    reference: dict[tuple[float, bool], tuple[float, float]] | None = None,
    title: str = "",
) -> str:
    """The layout of the paper's Tables III/IV: one row per gamma, one column per drone
    setting, each cell "societal, parcel" latency in minutes; with ``reference``, the paper's
    values in brackets."""
    cells = grid_cells(plans)
    gammas = sorted({g for g, _ in cells})
    cols = [d for d in (False, True) if any((g, d) in cells for g in gammas)]
    head = {False: "without drones", True: "with drones"}
    rows = []
    for g in gammas:
        row = [f"gamma = {gamma_label(g)}"]
        for d in cols:
            if (g, d) not in cells:
                row.append("-")
                continue
            s, p = cells[(g, d)]
            txt = f"{s:.2f}, {p:.2f}"
            if reference and (g, d) in reference:
                rs, rp = reference[(g, d)]
                txt += f"  (paper {rs:.2f}, {rp:.2f})"
            row.append(txt)
        rows.append(row)
    header = ["(societal, parcel) min"] + [head[d] for d in cols]
    widths = [max(len(r[i]) for r in rows + [header]) for i in range(len(header))]
    line = lambda r: "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip()  # noqa: E731
    out = ([title] if title else []) + [line(header), line(["-" * w for w in widths])] + [line(r) for r in rows]
    return "\n".join(out)


def latency_model_summary(model: LatencyModel) -> dict[str, Any]:
    """``{"<class>": {"length_km": .., "w": [w0, w1, w2]}}`` (hours, hours per veh/h)."""
    return {name: {"length_km": c.length_km, "w": list(c.w)} for name, c in model.classes.items()}


def runs_document(scenario_name: str, model: LatencyModel, plans: Sequence[Plan]) -> dict[str, Any]:
    """The ``bimodal solve --json`` document."""
    return {
        "scenario": scenario_name,
        "latency_model": latency_model_summary(model),
        "runs": [p.to_dict() for p in plans],
    }


def _binding(p: "Plan") -> str:
    return ", ".join(lv.label for lv in p.limits if lv.binding)


def budget_document(plans: Sequence["Plan"]) -> dict[str, Any]:
    """One budget sweep (same gamma): per budget the cost, both latencies, the drone share and
    every limit's marginal value (minutes of J per unit; see :mod:`bimodal.limits`)."""
    return {
        "gamma": plans[0].gamma if plans else None,
        "runs": [
            {
                "gamma": p.gamma,
                "budget_usd_h": p.scenario.budget_usd_h,
                "operational_cost_usd_h": p.metrics.operational_cost_usd_h,
                "societal_latency_min": p.metrics.societal_latency_min,
                "parcel_latency_min": p.metrics.parcel_latency_min,
                "drone_share": p.metrics.drone_share,
                "binding_limits": _binding(p),
                "budget_value_min_per_usd_h": next((lv.value_min_per_unit for lv in p.limits if lv.kind == "budget"),
                                                   0.0),
            }
            for p in plans
        ],
    }


def budget_table(plans: Sequence["Plan"]) -> str:
    """A budget sweep as a text table: budget, cost, latencies, drone share, binding limits."""
    if not plans:
        return ""
    head = ["budget $/h", "cost $/h", "societal min", "parcel min", "drone %", "binding limits"]
    rows = [[f"{p.scenario.budget_usd_h:,.0f}", f"{p.metrics.operational_cost_usd_h:,.0f}",
             f"{p.metrics.societal_latency_min:.3f}", f"{p.metrics.parcel_latency_min:.3f}",
             f"{max(0.0, 100 * p.metrics.drone_share):.1f}", _binding(p) or "-"] for p in plans]
    widths = [max(len(r[i]) for r in rows + [head]) for i in range(len(head))]
    line = lambda r: "  ".join(c.rjust(w) if i < 5 else c for i, (c, w) in enumerate(zip(r, widths))).rstrip()  # noqa: E731
    title = f"budget sweep at gamma = {gamma_label(plans[0].gamma)} ({plans[0].scenario.name})"
    return "\n".join([title, line(head), line(["-" * w for w in widths])] + [line(r) for r in rows])
