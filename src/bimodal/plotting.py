"""Matplotlib figures of networks and plans (Agg backend; nothing is shown on screen)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .results import Plan
    from .scenario import Scenario

__all__ = ["plot_plan", "plot_network", "save_figure", "new_figure"]


def new_figure(figsize=(7.0, 6.0)):
    """A figure and axes on the Agg canvas (no display needed)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=100)
    return fig, fig.add_subplot(1, 1, 1)


def save_figure(fig, path: str | Path) -> Path:
    """Save a figure as PNG atomically."""
    import os
    import tempfile

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.stem}.", suffix=".png", dir=p.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, format="png", bbox_inches="tight")
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return p


def _segments(xy: np.ndarray, tail: np.ndarray, head: np.ndarray, offset: float) -> np.ndarray:
    """Edge segments shifted sideways so that the two directions of a road do not overlap."""
    a, b = xy[tail], xy[head]
    d = b - a
    norm = np.hypot(d[:, 0], d[:, 1])[:, None]
    nrm = np.divide(np.stack([d[:, 1], -d[:, 0]], axis=1), norm, out=np.zeros_like(d), where=norm > 0)
    return np.stack([a + offset * nrm, b + offset * nrm], axis=1)


def plot_network(
    scenario: "Scenario",
    ax=None,
    *,
    edge_values: np.ndarray | None = None,
    edge_label: str = "",
    node_values: np.ndarray | None = None,
    node_label: str = "",
    edge_text: Sequence[str] | None = None,
    node_text: Sequence[str] | None = None,
    cmap: str = "viridis",
    node_cmap: str = "coolwarm_r",
    title: str | None = None,
    width_by_class: bool = True,
):
    """Draw the road network: edges coloured by ``edge_values``, nodes by ``node_values``.

    Edge line width shows the road class (wider = more lanes); the hub is a black square.
    """
    from matplotlib.collections import LineCollection

    if ax is None:
        fig, ax = new_figure()
    net = scenario.network
    xy = net.xy if net.xy is not None else np.c_[np.arange(net.n_nodes), np.zeros(net.n_nodes)]
    span = float(np.ptp(xy, axis=0).max()) or 1.0
    segs = _segments(xy, net.tail, net.head, offset=0.008 * span)
    widths = (1.0 + 1.5 * net.edge_class) if width_by_class else np.ones(net.n_edges)
    if net.n_edges > 3000:
        widths = widths * 0.3
    lc = LineCollection(segs, linewidths=widths, cmap=cmap if edge_values is not None else None,
                        colors=None if edge_values is not None else "0.6")
    if edge_values is not None:
        lc.set_array(np.asarray(edge_values, dtype=float))
    ax.add_collection(lc)
    if edge_values is not None:
        ax.figure.colorbar(lc, ax=ax, label=edge_label, shrink=0.8)
    size = 30 if net.n_nodes < 200 else 4
    if node_values is not None:
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=node_values, s=size, cmap=node_cmap, zorder=3, edgecolors="k",
                        linewidths=0.3)
        ax.figure.colorbar(sc, ax=ax, label=node_label, shrink=0.8)
    else:
        ax.scatter(xy[:, 0], xy[:, 1], s=size, color="0.2", zorder=3)
    h = scenario.hub
    ax.scatter([xy[h, 0]], [xy[h, 1]], marker="s", s=size * 3, color="k", zorder=4, label="hub")
    if node_text is not None:
        for v, t in enumerate(node_text):
            if t:
                ax.annotate(t, xy[v], textcoords="offset points", xytext=(5, 5), fontsize=8, zorder=5)
    if edge_text is not None:
        mid = segs.mean(axis=1)
        for e, t in enumerate(edge_text):
            if t:
                ax.annotate(t, mid[e], fontsize=7, color="C3", ha="center", va="center", zorder=5)
    ax.autoscale_view()
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    return ax


def plot_plan(plan: "Plan", ax=None, *, title: str | None = None):
    """A plan on its network: edge colour = truck flow (veh/h), node colour = share by truck."""
    sc = plan.scenario
    d = sc.demand_parcels_h
    share = np.divide(plan.truck_parcels_h, d, out=np.full_like(d, np.nan), where=d > 0)
    small = sc.network.n_nodes <= 30
    node_text = None
    if small:
        node_text = [
            f"{int(sc.network.node_ids[v])}" + (f"\ndrone {plan.drone_parcels_h[v]:,.0f}" if plan.drone_parcels_h[v] > 0.5 else "")
            for v in range(sc.network.n_nodes)
        ]
    edge_text = [f"{x:.1f}" if x > 1e-6 else "" for x in plan.x_veh_h] if sc.network.n_edges <= 30 else None
    return plot_network(
        sc, ax,
        edge_values=plan.x_veh_h, edge_label="truck flow (veh/h)",
        node_values=share, node_label="share delivered by truck",
        node_text=node_text, edge_text=edge_text,
        title=title or f"{sc.name}: gamma={plan.gamma:g}, drones {'on' if plan.drones else 'off'}",
    )
