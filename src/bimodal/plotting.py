"""Matplotlib figures of networks and plans (Agg backend; nothing is shown on screen)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from .fileio import atomic_output

if TYPE_CHECKING:  # pragma: no cover
    from .results import Plan
    from .scenario import Scenario

__all__ = [
    "plot_plan", "plot_network", "save_figure", "new_figure",
    "figure_grid", "figure_size_px", "save_figure_exact", "plot_example_setup", "plot_example_solution",
    "plot_hub_network", "plot_latency_increase", "plot_plan_grid", "plot_tradeoff", "plot_calibration_points",
]


def new_figure(figsize=(7.0, 6.0)):
    """A figure and axes on the Agg canvas (no display needed)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=100)
    return fig, fig.add_subplot(1, 1, 1)


def save_figure(fig, path: str | Path) -> Path:
    """Save a figure as PNG atomically."""
    with atomic_output(path) as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight")
    return Path(path)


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


# ---------------------------------------------------------------------------------------
# Figures of the paper's reproduction (``bimodal reproduce``). Each function returns a
# Figure of a fixed size; :func:`save_figure_exact` writes it at exactly that many pixels.

FIGURE_DPI = 100


def figure_grid(nrows: int = 1, ncols: int = 1, figsize=(7.0, 6.0), **kwargs):
    """A fixed-size figure (constrained layout, Agg canvas) and its array of axes."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=FIGURE_DPI, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False, **kwargs)
    return fig, axes


def figure_size_px(fig) -> tuple[int, int]:
    """(width, height) in pixels that :func:`save_figure_exact` writes for ``fig``."""
    w, h = fig.get_size_inches()
    return int(round(w * FIGURE_DPI)), int(round(h * FIGURE_DPI))


def save_figure_exact(fig, path: str | Path) -> Path:
    """Save a figure as PNG atomically at exactly :func:`figure_size_px` pixels (no tight crop)."""
    with atomic_output(path) as tmp:
        fig.savefig(tmp, format="png", dpi=FIGURE_DPI)
    return Path(path)


def _node_xy(scenario: "Scenario") -> np.ndarray:
    net = scenario.network
    return net.xy if net.xy is not None else np.c_[np.arange(net.n_nodes), np.zeros(net.n_nodes)].astype(float)


def _node_name(scenario: "Scenario", v: int) -> str:
    return f"v{int(scenario.network.node_ids[v])}"


def _draw_arrows(ax, xy, tail, head, *, widths, labels, color="0.35", label_color="C3", offset=0.0, shrink=14):
    """Directed edges as arrows with a label beside each midpoint (small networks only)."""
    segs = _segments(xy, tail, head, offset)
    span = float(np.ptp(xy, axis=0).max()) or 1.0
    for e in range(len(tail)):
        a, b = segs[e]
        ax.annotate("", xy=b, xytext=a, zorder=2,
                    arrowprops=dict(arrowstyle="-|>", lw=widths[e], color=color, shrinkA=shrink, shrinkB=shrink,
                                    mutation_scale=8 + 2 * widths[e]))
        if labels is not None and labels[e]:
            d = b - a
            n = np.array([-d[1], d[0]]) / (np.hypot(*d) or 1.0)
            mid = (a + b) / 2 + 0.045 * span * n
            ax.text(mid[0], mid[1], labels[e], fontsize=8, color=label_color, ha="center", va="center", zorder=5,
                    bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.85))


def _draw_nodes(ax, scenario: "Scenario", xy: np.ndarray, *, hub_color="tab:green", labels=None, size=380):
    ax.scatter(xy[:, 0], xy[:, 1], s=size, color="white", edgecolors="k", zorder=3)
    h = scenario.hub
    ax.scatter([xy[h, 0]], [xy[h, 1]], s=size, color=hub_color, edgecolors="k", zorder=4)
    for v in range(len(xy)):
        text = _node_name(scenario, v) if labels is None else labels[v]
        ax.text(xy[v, 0], xy[v, 1], text, ha="center", va="center", fontsize=8, zorder=6)


def _frame(ax, xy: np.ndarray, title: str):
    span = float(np.ptp(xy, axis=0).max()) or 1.0
    lo, hi = xy.min(axis=0) - 0.15 * span, xy.max(axis=0) + 0.15 * span
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title, fontsize=10)


def _two_graph_figure(scenario: "Scenario", aerial_labels, road_labels, *, aerial_title, road_title, suptitle):
    """The paper's toy-network layout: aerial star G^A on top, road graph G^R below."""
    net = scenario.network
    xy = _node_xy(scenario)
    fig, axes = figure_grid(2, 1, figsize=(6.4, 8.4))
    ax_a, ax_r = axes[0, 0], axes[1, 0]
    dests = np.array([v for v in range(net.n_nodes) if v != scenario.hub], dtype=np.int64)
    hub = np.full(dests.size, scenario.hub, dtype=np.int64)
    # the star drawn schematically (hub above, destinations in a row), as in the paper:
    # drawn at the coordinates, a destination can sit on another's flight line
    star = np.zeros_like(xy)
    star[scenario.hub] = ((dests.size - 1) / 2.0, 1.0)
    star[dests, 0] = np.arange(dests.size, dtype=float)
    star[dests, 1] = 0.0
    _draw_arrows(ax_a, star, hub, dests, widths=np.full(dests.size, 1.0),
                 labels=[aerial_labels[v] for v in dests], color="tab:blue", label_color="tab:blue")
    _draw_nodes(ax_a, scenario, star)
    _frame(ax_a, star, aerial_title)
    ax_a.set_aspect("auto")
    span = float(np.ptp(xy, axis=0).max()) or 1.0
    widths = 1.2 + 2.4 * net.edge_class  # wider = more lanes
    _draw_arrows(ax_r, xy, net.tail, net.head, widths=widths, labels=road_labels, offset=0.02 * span)
    _draw_nodes(ax_r, scenario, xy)
    _frame(ax_r, xy, road_title)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color="0.35", lw=1.2 + 2.4 * c,
                      label=f"{name}" + (f" ({_class_length(net, c)})" if _class_length(net, c) else ""))
               for c, name in enumerate(net.class_names) if np.any(net.edge_class == c)]
    ax_r.legend(handles=handles, loc="upper left", fontsize=8)
    fig.suptitle(suptitle, fontsize=11)
    return fig


def _class_length(net, c: int) -> str:
    lens = np.unique(np.round(net.length_km[net.edge_class == c], 6))
    return f"{lens[0]:g} km" if lens.size == 1 else ""


def plot_example_setup(scenario: "Scenario"):
    """Paper Fig. toy_setup: demands on the aerial edges, nominal flows on the road edges,
    road class by line width. Returns a Figure."""
    net = scenario.network
    d = scenario.demand_parcels_h
    aerial = [f"{d[v]:,.0f} parcels/h\n{scenario.drone_distance_km[v]:.2f} km" for v in range(net.n_nodes)]
    road = [f"{f:,.0f} veh/h" for f in net.nominal_flow_veh_h]
    return _two_graph_figure(
        scenario, aerial, road,
        aerial_title="aerial network $G^A$: parcel demand (and flight distance) per destination",
        road_title="road network $G^R$: nominal flow $f^0_e$",
        suptitle=f"{scenario.title or scenario.name}: set-up (not to scale)",
    )


def plot_example_solution(plan: "Plan"):
    """Paper Fig. toy_sol: drone flows on the aerial edges, truck flows on the road edges."""
    sc = plan.scenario
    dp = plan.drone_parcels_h
    aerial = [f"{dp[v]:,.0f} drones/h" for v in range(sc.network.n_nodes)]
    road = [f"{x:,.1f} trucks/h" for x in plan.x_veh_h]
    mt = plan.metrics
    from .report import gamma_label

    return _two_graph_figure(
        sc, aerial, road,
        aerial_title="aerial network: drone flow (one parcel per drone)",
        road_title="road network: truck flow $x_e$",
        suptitle=(f"gamma = {gamma_label(plan.gamma)}, {'with' if plan.drones else 'without'} drones: "
                  f"societal {mt.societal_latency_min:.2f} min, parcel {mt.parcel_latency_min:.2f} min"),
    )


def plot_hub_network(scenario: "Scenario"):
    """Paper Fig. sioux: the road network with node numbers, the hub in green, class by width."""
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    net = scenario.network
    xy = _node_xy(scenario)
    fig, axes = figure_grid(1, 1, figsize=(6.4, 7.2))
    ax = axes[0, 0]
    span = float(np.ptp(xy, axis=0).max()) or 1.0
    segs = _segments(xy, net.tail, net.head, offset=0.006 * span)
    ax.add_collection(LineCollection(segs, linewidths=0.8 + 1.8 * net.edge_class, colors="0.45", zorder=1))
    _draw_nodes(ax, scenario, xy, labels=[str(int(v)) for v in net.node_ids], size=240)
    handles = [Line2D([], [], color="0.45", lw=0.8 + 1.8 * c, label=n) for c, n in enumerate(net.class_names)]
    handles.append(Line2D([], [], marker="o", ls="", ms=10, mfc="tab:green", mec="k",
                          label=f"hub (node {int(net.node_ids[scenario.hub])})"))
    ax.legend(handles=handles, loc="lower left", fontsize=8)
    _frame(ax, xy, f"{scenario.title or scenario.name}\n{net.n_nodes} nodes, {net.n_edges} directed edges")
    return fig


def plot_latency_increase(plan: "Plan", ax, *, vmax_pct: float | None = None, colorbars: bool = True):
    """A plan on its network: edge colour = % latency increase over the no-truck latency,
    node colour = share of the demand delivered by truck (0..1)."""
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize

    sc = plan.scenario
    net = sc.network
    xy = _node_xy(sc)
    span = float(np.ptp(xy, axis=0).max()) or 1.0
    inc = plan.latency_increase_pct
    vmax = float(vmax_pct) if vmax_pct is not None else max(float(inc.max(initial=0.0)), 1e-9)
    segs = _segments(xy, net.tail, net.head, offset=0.008 * span)
    # a grey casing keeps edges with ~0 % increase (palest colour) visible on white
    ax.add_collection(LineCollection(segs, linewidths=1.8 + 1.6 * net.edge_class, colors="0.7", zorder=0.5))
    lc = LineCollection(segs, linewidths=1.0 + 1.6 * net.edge_class, cmap="magma_r",
                        norm=Normalize(0.0, vmax), zorder=1)
    lc.set_array(inc)
    ax.add_collection(lc)
    d = sc.demand_parcels_h
    share = np.divide(plan.truck_parcels_h, d, out=np.full_like(d, np.nan), where=d > 0)
    dest = d > 0
    pts = ax.scatter(xy[dest, 0], xy[dest, 1], c=share[dest], cmap="coolwarm_r", norm=Normalize(0.0, 1.0),
                     s=70, edgecolors="k", linewidths=0.5, zorder=3)
    h = sc.hub
    ax.scatter([xy[h, 0]], [xy[h, 1]], marker="s", s=90, color="tab:green", edgecolors="k", zorder=4)
    if colorbars:
        ax.figure.colorbar(lc, ax=ax, label="latency increase (%)", shrink=0.8)
        ax.figure.colorbar(pts, ax=ax, label="share delivered by truck", shrink=0.8)
    _frame(ax, xy, "")
    return lc, pts


def plot_plan_grid(plans: "Sequence[Plan]", *, title: str = ""):
    """Plans side by side (one panel each) with one shared colour scale for the latency increase."""
    from .report import gamma_label

    n = len(plans)
    ncols = 2 if n > 1 else 1
    nrows = int(np.ceil(n / ncols))
    fig, axes = figure_grid(nrows, ncols, figsize=(5.2 * ncols + 1.6, 5.6 * nrows))
    vmax = max(max(float(p.latency_increase_pct.max(initial=0.0)) for p in plans), 1e-9)
    lc = pts = None
    for i, p in enumerate(plans):
        ax = axes[i // ncols, i % ncols]
        lc, pts = plot_latency_increase(p, ax, vmax_pct=vmax, colorbars=False)
        mt = p.metrics
        ax.set_title(f"gamma = {gamma_label(p.gamma)}, {'with' if p.drones else 'without'} drones\n"
                     f"societal {mt.societal_latency_min:.2f} min, parcel {mt.parcel_latency_min:.2f} min, "
                     f"drones {abs(100 * mt.drone_share):.1f} %", fontsize=9)
    for j in range(n, nrows * ncols):
        axes[j // ncols, j % ncols].set_axis_off()
    fig.colorbar(lc, ax=axes, label="edge latency increase over no trucks (%)", shrink=0.6, location="right")
    fig.colorbar(pts, ax=axes, label="share of the node's demand delivered by truck", shrink=0.6, location="right")
    if title:
        fig.suptitle(title, fontsize=11)
    return fig


def plot_tradeoff(plans: "Sequence[Plan]", *, title: str = ""):
    """Parcel vs societal latency (min) along the gamma sweep, one curve per drone setting."""
    fig, axes = figure_grid(1, 1, figsize=(6.4, 4.8))
    ax = axes[0, 0]
    for drones, style in ((False, "o-"), (True, "s-")):
        ps = sorted((p for p in plans if p.drones == drones), key=lambda p: p.gamma)
        if not ps:
            continue
        s = np.array([p.metrics.societal_latency_min for p in ps])
        q = np.array([p.metrics.parcel_latency_min for p in ps])
        ax.plot(s, q, style, ms=4, lw=1.2, label=f"{'with' if drones else 'without'} drones")
        # label the ends only: at large gamma the points often coincide
        for p, x, y in ((ps[0], s[0], q[0]), (ps[-1], s[-1], q[-1])):
            ax.annotate(f"gamma={p.gamma:g}", (x, y), textcoords="offset points",
                        xytext=(6, 4 if drones else -10), fontsize=7, color=ax.lines[-1].get_color())
    ax.set_xlabel("societal latency (min)")
    ax.set_ylabel("parcel latency (min)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    gs = sorted({round(p.gamma, 6) for p in plans})
    ax.set_title((title + "\n" if title else "") + f"trade-off over gamma ({len(gs)} values from {gs[0]:g} to {gs[-1]:g})",
                 fontsize=9)
    return fig


def plot_calibration_points(name: str, cls_doc, *, kind: str):
    """Redraw a calibration figure from a latency-model document's stored fit points.

    ``kind`` is ``"latency"`` (measured latency = plane + residual vs total flow, one series
    per truck ratio, with the fitted plane's lines) or ``"residuals"`` (residual vs total
    flow per ratio). Needs ``fit.residuals`` with ``ratio``, ``total_flow_veh_h`` and
    ``residual_h`` in ``cls_doc``.
    """
    res = cls_doc["fit"]["residuals"]
    ratio = np.asarray(res["ratio"], dtype=float)
    total = np.asarray(res["total_flow_veh_h"], dtype=float)
    resid_s = np.asarray(res["residual_h"], dtype=float) * 3600.0
    w = np.asarray(cls_doc["w"], dtype=float) * 3600.0
    plane_s = w[0] + w[1] * ratio * total + w[2] * total
    fig, axes = figure_grid(1, 1, figsize=(6.4, 4.8))
    ax = axes[0, 0]
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    ratios = np.unique(ratio)
    for i, r in enumerate(ratios):
        sel = ratio == r
        order = np.argsort(total[sel])
        c = cmap(i / max(1, ratios.size - 1))
        if kind == "latency":
            ax.plot(total[sel][order], (plane_s + resid_s)[sel][order], ".", ms=3, color=c, label=f"{r:.3g}")
            ax.plot(total[sel][order], plane_s[sel][order], "-", lw=0.8, color=c)
        else:
            ax.plot(total[sel][order], resid_s[sel][order], ".", ms=3, color=c, label=f"{r:.3g}")
    ax.set_xlabel("total flow (veh/h)")
    if kind == "latency":
        ax.set_ylabel("latency (s)")
        ax.set_title(f"{name}: SUMO latency (dots) and fitted plane (lines), fit domain", fontsize=10)
    else:
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel("measured - plane (s)")
        ax.set_title(f"{name}: plane residuals, fit domain (R^2 {float(cls_doc['fit'].get('r2', np.nan)):.3f})",
                     fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(title="truck ratio", fontsize=7, ncol=2)
    return fig
