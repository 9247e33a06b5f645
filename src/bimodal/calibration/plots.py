"""Figures of a calibration (matplotlib, Agg backend, PNG).

Per road class:

* ``sumo_latency_<class>.png``: latency vs total flow, one line per truck ratio, for all
  vehicles, cars only and trucks only (paper Fig. sumo_latency);
* ``sumo_3d_<class>.png``: the fitted plane over the fit-domain points, points coloured by
  residual (paper Fig. sumo_3d), with the plane's and the piecewise model's R^2;
* ``residuals_<class>.png``: plane residuals vs total flow, per ratio; points outside the
  fit domain shown hollow against the plane's extrapolation.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..fileio import atomic_output

__all__ = ["plot_all", "plot_latency", "plot_plane", "plot_residuals"]


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically."""
    with atomic_output(path, parameter="plots_dir") as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    return path


def plot_latency(road: str, records: Sequence[Mapping[str, Any]], path: Path) -> Path:
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), sharex=True)
    ratios = sorted({r["ratio"] for r in records})
    cmap = plt.get_cmap("viridis")
    for ax, key, title in zip(axes, ("latency_s", "car_latency_s", "truck_latency_s"), ("all vehicles", "cars only", "trucks only")):
        for i, ratio in enumerate(ratios):
            rs = sorted((r for r in records if r["ratio"] == ratio and r.get(key) is not None), key=lambda r: r["total_flow_veh_h"])
            if not rs:
                continue
            color = cmap(i / max(1, len(ratios) - 1))
            # the line joins measured points; a point stopped early is only a lower bound
            full = [r for r in rs if r.get("stopped_early_s") is None]
            if full:
                ax.plot([r["total_flow_veh_h"] for r in full], [r[key] for r in full], "-", lw=1.2, color=color,
                        label=f"{ratio:.3g}")
            early = [(r["total_flow_veh_h"], r[key]) for r in rs if r.get("stopped_early_s") is not None]
            if early:
                ax.plot(*zip(*early), "^", color=color, ms=3, mfc="none", mew=0.8)
            lb = [(r["total_flow_veh_h"], r[key]) for r in full if r.get("latency_lower_bound") or r.get("distorted")]
            if lb:
                ax.plot(*zip(*lb), "x", color="red", ms=4)
        ax.set_yscale("log")
        ax.set_xlabel("total flow (veh/h)")
        ax.set_title(f"{road}: {title}")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean latency (s)")
    axes[-1].legend(title="truck ratio", fontsize=7, ncol=2)
    fig.text(0.01, -0.02, "x: point distorted by teleports/collisions or latency a lower bound (vehicles left at the cap); "
             "open triangles: stopped early once the latency was proven outside the fit domain (a lower bound)", fontsize=8)
    out = _save(fig, path)
    plt.close(fig)
    return out


def plot_plane(fit, path: Path) -> Path:
    plt = _plt()
    fig = plt.figure(figsize=(8, 6))
    ax = fig.add_subplot(projection="3d")
    m = fit.in_domain
    x, z, y = fit.truck_flow_veh_h[m], fit.total_flow_veh_h[m], fit.latency_h[m] * 3600
    res = fit.plane.residuals_h * 3600
    lim = max(float(np.abs(res).max()), 1e-9)
    sc = ax.scatter(x, z, y, c=res, cmap="coolwarm", vmin=-lim, vmax=lim, s=12, depthshade=False)
    gx, gz = np.meshgrid(np.linspace(0, x.max(), 20), np.linspace(0, z.max(), 20))
    gy = fit.plane.predict(gx, gz) * 3600
    ax.plot_surface(gx, gz, gy, alpha=0.25, color="grey")
    ax.set_xlabel("truck flow (veh/h)")
    ax.set_ylabel("total flow (veh/h)")
    ax.set_zlabel("latency (s)")
    w = fit.plane.w * 3600
    ax.set_title(
        f"{fit.road}: plane w0={w[0]:.1f} s, w1={w[1]:.3g}, w2={w[2]:.3g} s/(veh/h)\n"
        f"plane R$^2$={fit.plane.r2:.3f} (RMSE {fit.plane.rmse_h * 3600:.1f} s), "
        f"piecewise ({len(fit.piecewise.planes)} planes) R$^2$={fit.piecewise.r2:.3f}; "
        f"{int(m.sum())} of {len(m)} points in the fit domain",
        fontsize=9,
    )
    fig.colorbar(sc, ax=ax, shrink=0.6, label="residual (s)")
    out = _save(fig, path)
    plt.close(fig)
    return out


def plot_residuals(fit, path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    pred = fit.plane.predict(fit.truck_flow_veh_h, fit.total_flow_veh_h)
    res = (fit.latency_h - pred) * 3600
    ratios = np.unique(fit.ratio)
    cmap = plt.get_cmap("viridis")
    for i, r in enumerate(ratios):
        c = cmap(i / max(1, len(ratios) - 1))
        sel = fit.ratio == r
        d, o = sel & fit.in_domain, sel & ~fit.in_domain
        ax.scatter(fit.total_flow_veh_h[d], res[d], s=10, color=c, label=f"{r:.3g}")
        ax.scatter(fit.total_flow_veh_h[o], res[o], s=10, facecolors="none", edgecolors=c)
    ax.axhline(0, color="k", lw=0.8)
    inr = res[fit.in_domain]
    pad = 3 * max(float(np.abs(inr).max()), 1e-9)
    ax.set_ylim(-pad, pad)
    ax.set_xlabel("total flow (veh/h)")
    ax.set_ylabel("observed - plane (s)")
    ax.set_title(f"{fit.road}: plane residuals (filled: fit domain, R$^2$={fit.plane.r2:.3f}; hollow: outside, clipped); "
                 f"piecewise R$^2$={fit.piecewise.r2:.3f}", fontsize=9)
    ax.legend(title="truck ratio", fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    out = _save(fig, path)
    plt.close(fig)
    return out


def plot_all(fits: Mapping[str, Any], records: Mapping[str, Sequence[Mapping[str, Any]]], plots_dir: str | Path) -> list[Path]:
    """Write the three figures per class into ``plots_dir``; return their paths."""
    d = Path(plots_dir)
    out = []
    for road, fit in fits.items():
        out.append(plot_latency(road, records[road], d / f"sumo_latency_{road}.png"))
        out.append(plot_plane(fit, d / f"sumo_3d_{road}.png"))
        out.append(plot_residuals(fit, d / f"residuals_{road}.png"))
    return out
