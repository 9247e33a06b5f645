"""The reproduction's figures: the paper's network and solution figures, the trade-off
curves, and the calibration figures (copied for the package's model, else redrawn from
the fit points the model stores)."""

from __future__ import annotations

import shutil
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from ..latency import LatencyModel
from .studies import StudyResult

__all__ = ["FIGURE_SIZES_PX", "draw_figures", "calibration_figures"]

#: Pixel size (width, height) of each figure this module draws (copied calibration
#: figures keep their own size).
FIGURE_SIZES_PX: dict[str, tuple[int, int]] = {
    "example_setup": (640, 840),
    "example_solution": (640, 840),
    "sioux_network": (640, 720),
    "sioux_solutions": (1200, 1120),
    "tradeoff": (640, 480),
    "calibration": (640, 480),
}


def _package_figures() -> list[Any]:
    """The calibration figures shipped next to the default model (``bimodal/data/figures``)."""
    ref = resources.files("bimodal") / "data" / "figures"
    if not ref.is_dir():
        return []
    return sorted((f for f in ref.iterdir() if f.name.endswith(".png")), key=lambda f: f.name)


def calibration_figures(model: LatencyModel, is_default: bool, out: Path) -> tuple[list[dict[str, Any]], str]:
    """Copy the shipped calibration figures (default model) or redraw them from the model's
    stored fit points; returns the figure entries and how they were made."""
    from ..plotting import figure_size_px, plot_calibration_points, save_figure_exact

    entries: list[dict[str, Any]] = []
    shipped = _package_figures() if is_default else []
    if shipped:
        for ref in shipped:
            dest = out / "calibration" / ref.name
            dest.parent.mkdir(parents=True, exist_ok=True)
            with resources.as_file(ref) as src:
                shutil.copyfile(src, dest)
            entries.append({"file": f"calibration/{ref.name}", "kind": "calibration",
                            "caption": f"SUMO calibration of the default model: {ref.name[:-4].replace('_', ' ')}",
                            "width_px": None, "height_px": None})
        return entries, "copied from bimodal/data/figures (made by the calibration run)"
    doc = model.to_dict().get("classes", {})
    redrawn = False
    for name, c in doc.items():
        res = (c.get("fit") or {}).get("residuals") if isinstance(c, Mapping) else None
        if not (isinstance(res, Mapping) and res.get("residual_h")):
            continue
        for kind, cap in (("latency", "SUMO latency vs total flow per truck ratio, with the fitted plane"),
                          ("residuals", "residuals of the fitted plane")):
            fig = plot_calibration_points(name, c, kind=kind)
            fn = f"calibration_{kind}_{name}.png"
            save_figure_exact(fig, out / fn)
            w, h = figure_size_px(fig)
            entries.append({"file": fn, "kind": "calibration", "caption": f"{name}: {cap}", "width_px": w,
                            "height_px": h})
            redrawn = True
    if redrawn:
        return entries, "redrawn from the fit points stored in the latency model"
    return entries, "none: the latency model carries no calibration figures or fit points"


def draw_figures(results: Mapping[str, StudyResult], out: Path) -> list[dict[str, Any]]:
    """Draw the paper's figures of the studies in ``results`` into ``out``; returns one entry
    (file, kind, caption, pixel size) per figure."""
    from .. import plotting as pl

    entries: list[dict[str, Any]] = []

    def save(fig, name: str, caption: str, kind: str) -> None:
        pl.save_figure_exact(fig, out / name)
        w, h = pl.figure_size_px(fig)
        entries.append({"file": name, "kind": kind, "caption": caption, "width_px": w, "height_px": h})

    if "example" in results:
        r = results["example"]
        save(pl.plot_example_setup(r.scenario), "example_setup.png",
             "Example network set-up (paper Fig. toy_setup): demands on the aerial edges, nominal flows on the "
             "road edges, road class by line width", "example_setup")
        for g in (0.0, 1.0):
            save(pl.plot_example_solution(r.plan(g, True)), f"example_solution_gamma{g:g}.png",
                 f"Example network solution at gamma = {g:g}, with drones (paper Fig. toy_sol): drone flows on "
                 "the aerial edges, truck flows on the road edges", "example_solution")
    for sid in ("sioux-falls", "sioux-falls-length-column"):
        if sid not in results:
            continue
        r = results[sid]
        if sid == "sioux-falls":
            save(pl.plot_hub_network(r.scenario), "sioux_falls_network.png",
                 "The Sioux Falls network with its hub, node 10 (paper Fig. sioux)", "sioux_network")
        plans = [r.plan(g, d) for g in (0.0, 1.0) for d in (False, True)]
        save(pl.plot_plan_grid(plans, title=r.study.title), f"{sid}_solutions.png",
             f"{r.study.title}: solutions without and with drones at gamma = 0 and 1 (edge colour: % latency "
             "increase over no trucks; node colour: share delivered by truck)", "sioux_solutions")
    for sid, r in results.items():
        save(pl.plot_tradeoff(r.plans, title=r.study.title),
             f"tradeoff_{sid}.png", f"{r.study.title}: trade-off curve over gamma, without and with drones",
             "tradeoff")
    return entries
