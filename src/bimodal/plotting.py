"""Matplotlib figures of networks and plans (Agg backend; nothing is shown on screen).

Data flows one way: scenario -> problem -> solver -> plan (:mod:`bimodal.results`) ->
report / plotting. This module draws scenarios and solved plans and is imported by nothing
below it; of a :class:`~bimodal.results.Plan` it reads only ``scenario``, ``gamma``,
``drones``, ``x_veh_h``, ``metrics``, ``truck_parcels_h``, ``drone_parcels_h``,
``latency_increase_pct`` and ``out_of_domain_edges()``.

Legibility rules of the network figures (:func:`plot_network`, :func:`plot_plan`):

* every share (of a node's demand delivered by truck) is drawn on a fixed [0, 1] colour
  scale with ticks 0, 0.25, ..., 1, whatever the data (a plan without drones is all 1);
* the figure grows with the network (:func:`network_style`: 7 to 18 inches on the long
  side), and line widths and node sizes shrink on large networks;
* node labels (up to :data:`MAX_LABELLED_NODES` nodes) are placed around their node where
  they overlap no other label, node or road, as far as the room allows.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from .fileio import atomic_output
from .report import gamma_label

if TYPE_CHECKING:  # pragma: no cover
    from .network import RoadNetwork
    from .results import Plan
    from .scenario import Scenario

__all__ = [
    "plot_plan", "plot_network", "save_figure", "new_figure", "network_style", "NetworkStyle", "SHARE_TICKS",
    "figure_grid", "figure_size_px", "save_figure_exact", "plot_example_setup", "plot_example_solution",
    "plot_hub_network", "plot_latency_increase", "plot_plan_grid", "plot_tradeoff", "plot_calibration_points",
]

SHARE_TICKS = (0.0, 0.25, 0.5, 0.75, 1.0)
MAX_LABELLED_NODES = 300   # node numbers drawn up to this many nodes
MAX_ANNOTATED_NODES = 60   # per-node drone parcels written up to this many nodes
MAX_LABELLED_EDGES = 30    # per-edge truck flows written up to this many edges
FIGURE_LONG_SIDE_IN = (7.0, 18.0)


def new_figure(figsize=(7.0, 6.0)):
    """A figure and axes on the Agg canvas (no display needed)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=100)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(1, 1, 1)


def save_figure(fig, path: str | Path) -> Path:
    """Save a figure as PNG atomically."""
    with atomic_output(path) as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight")
    return Path(path)


# ---------------------------------------------------------------------------------------
# Sizes that keep a network legible


@dataclass(frozen=True)
class NetworkStyle:
    """How big a network figure is and how heavily it is drawn (see :func:`network_style`)."""

    map_inches: tuple[float, float]  # the map's width and height
    line_scale: float              # multiplies the per-class line widths (1 up to ~300 edges)
    node_size: float               # scatter marker area, points^2
    node_edge_width: float         # marker outline, points (0 on large networks)
    font_size: float               # labels, points
    label_nodes: bool              # write node numbers
    annotate_nodes: bool           # write per-node extra text (drone parcels)
    label_edges: bool              # write per-edge values
    all_nodes: bool                # draw every node (else only the destinations and the hub)

    @property
    def figsize(self) -> tuple[float, float]:
        """Inches: the map plus room for two colour bars (right), the title and the legend."""
        return (round(self.map_inches[0] + 2.6, 2), round(self.map_inches[1] + 1.2, 2))

    @property
    def edge_offset(self) -> float:
        """Sideways shift of an edge, as a fraction of the network's extent, that keeps the
        two directions of a road apart at this line width."""
        return 0.008 * self.line_scale


def _xy(network: "RoadNetwork") -> np.ndarray:
    n = network.n_nodes
    return network.xy if network.xy is not None else np.c_[np.arange(n), np.zeros(n)].astype(float)


def _span(xy: np.ndarray) -> float:
    """The larger side of the nodes' bounding box (1 for a single point)."""
    return (float(np.ptp(xy, axis=0).max()) if len(xy) else 0.0) or 1.0


def network_style(network: "RoadNetwork") -> NetworkStyle:
    """The figure size and drawing weights for a network of this size and shape.

    The long side of the map grows with the square root of the node count, from 7 inches
    (up to ~25 nodes) to 18 inches (~13,000 nodes, Chicago regional); the short side follows
    the network's extent (aspect clipped to 1:2). Lines thin out as the edge count grows
    (x1 up to 300 edges, x0.2 from ~17,000 edges), nodes shrink (30 pt^2 to 3 pt^2), and
    labels are written only while there is room for them.
    """
    n, m = network.n_nodes, network.n_edges
    ext = np.ptp(_xy(network), axis=0) if n else np.zeros(2)
    w, h = float(ext[0]), float(ext[1])
    aspect = 1.0 if w <= 0 and h <= 0 else float(np.clip(h / w if w > 0 else np.inf, 0.5, 2.0))
    lo, hi = FIGURE_LONG_SIDE_IN
    long_side = float(np.clip(6.5 + 0.1 * np.sqrt(n), lo, hi))
    map_w, map_h = (long_side, long_side * aspect) if aspect <= 1 else (long_side / aspect, long_side)
    big = n > 2000
    return NetworkStyle(
        map_inches=(round(map_w, 2), round(map_h, 2)),
        line_scale=float(np.clip((300.0 / max(m, 1)) ** 0.4, 0.2, 1.0)),
        node_size=float(np.clip(30.0 * np.sqrt(300.0 / max(n, 1)), 3.0, 30.0)),
        node_edge_width=0.0 if big else (0.4 if n <= 300 else 0.2),
        font_size=8.0 if n <= MAX_ANNOTATED_NODES else 6.0,
        label_nodes=n <= MAX_LABELLED_NODES,
        annotate_nodes=n <= MAX_ANNOTATED_NODES,
        label_edges=m <= MAX_LABELLED_EDGES,
        all_nodes=not big,
    )


def _segments(xy: np.ndarray, tail: np.ndarray, head: np.ndarray, offset: float) -> np.ndarray:
    """Edge segments shifted sideways so that the two directions of a road do not overlap."""
    a, b = xy[tail], xy[head]
    d = b - a
    norm = np.hypot(d[:, 0], d[:, 1])[:, None]
    nrm = np.divide(np.stack([d[:, 1], -d[:, 0]], axis=1), norm, out=np.zeros_like(d), where=norm > 0)
    return np.stack([a + offset * nrm, b + offset * nrm], axis=1)


def _line_collection(segments: np.ndarray, linewidths, **kwargs):
    """A ``LineCollection`` of ``segments`` (n, 2, 2): what ``LineCollection(segments,
    linewidths=linewidths, **kwargs)`` makes, built at a fraction of its cost on large networks.

    Matplotlib keeps one ``Path`` per segment and checks each one's shape as it makes it
    (40,000 checks for Chicago regional's edges); the paths here are made without those
    checks (2-vertex paths without codes, the state the constructor gives them), where this
    matplotlib has the internal constructor for it. The widths are set after the line
    style, so that the dash patterns are scaled to the n widths once, not twice.
    """
    from matplotlib.collections import LineCollection
    from matplotlib.path import Path

    segs = np.asarray(segments, dtype=float)
    fast = getattr(Path, "_fast_from_codes_and_verts", None)
    if fast is None or segs.ndim != 3 or segs.shape[1:] != (2, 2) or not len(segs):
        return LineCollection(segs, linewidths=linewidths, **kwargs)
    lc = LineCollection([], **kwargs)
    lc.set_linewidth(linewidths)
    like = Path(segs[0])  # the simplification settings the constructor gives a 2-vertex path
    lc._paths = [fast(seg, None, like) for seg in segs]
    return lc


def _plain_colorbar(cb, ticks=None):
    """Tick labels as plain numbers: no offset ("1e-14+1") and no scientific notation."""
    from matplotlib.ticker import FuncFormatter, ScalarFormatter

    if ticks is not None:
        cb.set_ticks(list(ticks))
        cb.formatter = FuncFormatter(lambda v, _: f"{v:g}")
    else:
        fmt = ScalarFormatter(useOffset=False)
        fmt.set_scientific(False)
        cb.formatter = fmt
    cb.update_ticks()
    return cb


def _colorbar_size(ax, pad_in: float = 0.15) -> dict:
    """Colour-bar keywords that keep the bar about 5 inches long and 0.2 inch wide on any map,
    ``pad_in`` inches right of the axes (a second bar drawn later sits in that gap: then it
    must hold the second bar's ticks and label, ~0.9 inch)."""
    w_in, h_in = ax.figure.get_size_inches()
    pos = ax.get_position()
    h = pos.height * h_in
    return dict(shrink=float(min(0.8, 5.0 / max(h, 1e-9))), aspect=25, fraction=0.05,
                pad=float(pad_in / max(pos.width * w_in, 1e-9)))


def _share_colorbar(fig, mappable, *, label: str, **kwargs):
    """A colour bar for a share: the scale is [0, 1] and the ticks 0, 0.25, ..., 1."""
    mappable.set_norm(_share_norm())
    cb = fig.colorbar(mappable, label=label, **kwargs)
    return _plain_colorbar(cb, SHARE_TICKS)


def _share_norm():
    from matplotlib.colors import Normalize

    return Normalize(0.0, 1.0)


def _truck_share(plan: "Plan") -> np.ndarray:
    """Share of each node's demand delivered by truck, in [0, 1]; NaN where there is no demand."""
    d = plan.scenario.demand_parcels_h
    share = np.divide(plan.truck_parcels_h, d, out=np.full_like(d, np.nan), where=d > 0)
    return np.clip(share, 0.0, 1.0)  # solver round-off (1 + 1e-14) is not a share above 1


def _value_norm(values: np.ndarray, value_range):
    """A colour norm over ``value_range``, or over the finite values (widened when constant)."""
    from matplotlib.colors import Normalize

    if value_range is not None:
        lo, hi = (float(v) for v in value_range)
    else:
        fin = values[np.isfinite(values)]
        lo, hi = (float(fin.min()), float(fin.max())) if fin.size else (0.0, 1.0)
    if not hi > lo:  # a constant field: an honest scale around it instead of "1e-14+x"
        pad = max(abs(lo), 1.0) * 0.5
        lo, hi = lo - pad, hi + pad
    return Normalize(lo, hi)


# ---------------------------------------------------------------------------------------
# Network figures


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
    edge_range: tuple[float, float] | None = None,
    node_range: tuple[float, float] | None = None,
    node_ticks: Sequence[float] | None = None,
    hide_zero_edges: bool = False,
    marked_edges: np.ndarray | None = None,
    marked_label: str = "",
    style: NetworkStyle | None = None,
):
    """Draw the road network: edges coloured by ``edge_values``, nodes by ``node_values``.

    Edge line width shows the road class (wider = more lanes); the hub is a black square.
    Without ``ax`` the figure is sized for the network (:func:`network_style`).

    Parameters
    ----------
    edge_range, node_range
        Fixed colour scales (default: the data's range, widened when it is constant).
    node_ticks
        Colour-bar ticks of the node scale.
    hide_zero_edges
        Draw edges whose value is 0 thin and grey underneath the coloured ones.
    marked_edges
        Edge indices drawn with a red dashed overlay, labelled ``marked_label`` in the legend.
    node_text, edge_text
        Labels ('' for none), placed clear of each other, of the nodes and of the roads.
    """
    from matplotlib.lines import Line2D

    net = scenario.network
    st = style or network_style(net)
    if ax is None:
        fig, ax = new_figure(st.figsize)
    fig = ax.figure
    xy = _xy(net)
    span = _span(xy)
    segs = _segments(xy, net.tail, net.head, offset=st.edge_offset * span)
    # the edges' collections take no part in the axes' data limits (autolim=False: 0.04 s
    # each on Chicago regional): the limits are set from the nodes below
    widths = st.line_scale * ((1.0 + 1.5 * net.edge_class) if width_by_class else np.ones(net.n_edges))
    if edge_values is None:
        ax.add_collection(_line_collection(segs, widths, colors="0.6", zorder=1), autolim=False)
    else:
        vals = np.asarray(edge_values, dtype=float)
        norm = _value_norm(vals, edge_range)
        on = np.ones(net.n_edges, dtype=bool)
        if hide_zero_edges:
            on = np.abs(vals) > 1e-9 * max(abs(norm.vmax), 1.0)
            ax.add_collection(_line_collection(segs[~on], 0.7 * widths[~on], colors="0.75", zorder=1), autolim=False)
        order = np.flatnonzero(on)[np.argsort(vals[on], kind="stable")]  # the largest drawn on top
        lc = _line_collection(segs[order], widths[order] * (1.4 if hide_zero_edges else 1.0), cmap=cmap, norm=norm,
                              zorder=2)
        lc.set_array(vals[order])
        ax.add_collection(lc, autolim=False)
        _plain_colorbar(fig.colorbar(lc, ax=ax, label=edge_label,
                                     **_colorbar_size(ax, 0.95 if node_values is not None else 0.15)))
    handles = []
    if marked_edges is not None and len(marked_edges):
        # a dashed red casing under the edge: the edge's own colour stays readable
        me = np.asarray(marked_edges, dtype=np.int64)
        ax.add_collection(_line_collection(segs[me], 1.4 * widths[me] + 2.6 * st.line_scale, colors="red",
                                           linestyles=(0, (2, 1.5)), zorder=1.5), autolim=False)
        handles.append(Line2D([], [], color="red", ls=(0, (2, 1.5)), lw=2, label=marked_label or "marked edges"))

    hub = scenario.hub
    hubs = scenario.ops.hubs.node
    shown = np.ones(net.n_nodes, dtype=bool) if st.all_nodes else scenario.demand_parcels_h > 0
    shown[hubs] = False
    if node_values is not None:
        nv = np.asarray(node_values, dtype=float)
        norm = _value_norm(nv, node_range)
        if node_range is not None:
            nv = np.clip(nv, norm.vmin, norm.vmax)
        valued = shown & np.isfinite(nv)
        bare = shown & ~np.isfinite(nv)
        if bare.any():
            ax.scatter(xy[bare, 0], xy[bare, 1], s=0.4 * st.node_size, color="0.35", zorder=3, linewidths=0)
        sc = ax.scatter(xy[valued, 0], xy[valued, 1], c=nv[valued], s=st.node_size, cmap=node_cmap, norm=norm,
                        zorder=3, edgecolors="k", linewidths=st.node_edge_width)
        _plain_colorbar(fig.colorbar(sc, ax=ax, label=node_label, **_colorbar_size(ax)), node_ticks)
    else:
        ax.scatter(xy[shown, 0], xy[shown, 1], s=st.node_size, color="0.2", zorder=3, linewidths=0)
    hub_size = max(3.0 * st.node_size, 25.0)
    ax.scatter(xy[hubs, 0], xy[hubs, 1], marker="s", s=hub_size, color="k", zorder=4)
    names = ", ".join(str(int(net.node_ids[h])) for h in hubs[:6]) + (" ..." if hubs.size > 6 else "")
    handles.insert(0, Line2D([], [], marker="s", ls="", color="k", ms=np.sqrt(hub_size),
                             label=f"hub{'s' if hubs.size > 1 else ''} (node{'s' if hubs.size > 1 else ''} {names})"))

    lo, hi = xy.min(axis=0), xy.max(axis=0)
    pad = 0.04 * span
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xticks([])
    ax.set_yticks([])
    # below the map, where it covers nothing
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=len(handles), fontsize=8,
              frameon=False)
    if title:
        ax.set_title(title, fontsize=10)
    if node_text is not None or edge_text is not None:
        _place_labels(ax, xy, segs, node_text, edge_text, font_size=st.font_size,
                      node_size=st.node_size, hub=hub, hub_size=hub_size)
    return ax


def plot_plan(plan: "Plan", ax=None, *, title: str | None = None):
    """A plan on its network: edge colour = truck flow (veh/h; grey = none), node colour =
    share of the node's demand delivered by truck (fixed scale 0..1). Edges whose flows
    leave the latency fit's domain are dashed red. Returns the axes; the figure (when
    ``ax`` is not given) is sized for the network."""
    sc = plan.scenario
    net = sc.network
    st = network_style(net)
    dp = np.maximum(plan.drone_parcels_h, 0.0)
    node_text = None
    if st.label_nodes:
        node_text = [
            f"{int(net.node_ids[v])}" + (f" (drone {dp[v]:,.0f})" if st.annotate_nodes and dp[v] > 0.5 else "")
            for v in range(net.n_nodes)
        ]
    x = np.maximum(np.asarray(plan.x_veh_h, dtype=float), 0.0)
    edge_text = [f"{v:.1f}" if v > 1e-6 else "" for v in x] if st.label_edges else None
    ood = np.asarray(plan.out_of_domain_edges(), dtype=np.int64)
    mt = plan.metrics
    if title is None:
        title = (f"{sc.name}: gamma = {gamma_label(plan.gamma)}, drones {'on' if plan.drones else 'off'}\n"
                 f"societal {mt.societal_latency_min:.2f} min, parcel {mt.parcel_latency_min:.2f} min, "
                 f"{abs(100 * mt.drone_share):.1f} % of parcels by drone")
    ax = plot_network(
        sc, ax,
        edge_values=x, edge_label="truck flow (veh/h)", edge_range=(0.0, max(float(x.max(initial=0.0)), 1.0)),
        hide_zero_edges=True,
        node_values=_truck_share(plan), node_label="share delivered by truck",
        node_range=(0.0, 1.0), node_ticks=SHARE_TICKS,
        node_text=node_text, edge_text=edge_text,
        marked_edges=ood, marked_label=f"outside the latency fit's domain ({ood.size} edges)",
        title=title, style=st,
    )
    if not sc.is_paper_case:
        _draw_operations(ax, plan, st)
    return ax


def _draw_operations(ax, plan: "Plan", st: NetworkStyle) -> None:
    """No-fly zones (hatched) and the drone edges in use (dotted, width by parcels/h), added to the legend."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    sc = plan.scenario
    ops = sc.ops
    xy = _xy(sc.network)
    extra = []
    for z in ops.zones:
        for poly in getattr(z, "geoms", [z]):
            x, y = poly.exterior.xy
            ax.fill(x, y, facecolor="tab:red", alpha=0.12, edgecolor="tab:red", hatch="//", lw=0.8, zorder=0.5)
    if ops.zones:
        extra.append(Patch(facecolor="tab:red", alpha=0.25, edgecolor="tab:red", hatch="//",
                           label=f"no-fly zone{'s' if len(ops.zones) > 1 else ''}"))
    a = plan.drone_flow_parcels_h
    if a is not None and np.any(a > 0):
        de = ops.drone_edges
        used = np.flatnonzero(a > 1e-9 * max(1.0, float(a.max())))
        segs = np.stack([xy[ops.hubs.node[de.hub[used]]], xy[de.node[used]]], axis=1)
        w = 0.6 + 2.4 * a[used] / float(a[used].max())
        ax.add_collection(_line_collection(segs, w * st.line_scale, colors="tab:purple", linestyles=(0, (1, 1.5)),
                                           zorder=2.5, alpha=0.9))
        extra.append(Line2D([], [], color="tab:purple", ls=(0, (1, 1.5)), lw=2,
                            label=f"drone flights in use ({used.size})"))
    if extra:
        leg = ax.get_legend()
        handles = list(leg.legend_handles) if leg is not None else []
        ax.legend(handles=handles + extra, loc="upper center", bbox_to_anchor=(0.5, 0.0),
                  ncol=min(len(handles) + len(extra), 4), fontsize=8, frameon=False)


# ---------------------------------------------------------------------------------------
# Label placement


def _renderer(fig):
    get = getattr(fig.canvas, "get_renderer", None)
    if get is None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        get = FigureCanvasAgg(fig).get_renderer
    return get()


def _overlap_area(box: np.ndarray, boxes: np.ndarray) -> float:
    """Total overlap area (px^2) of ``box`` (x0, y0, x1, y1) with each row of ``boxes``."""
    if boxes.size == 0:
        return 0.0
    w = np.minimum(box[2], boxes[:, 2]) - np.maximum(box[0], boxes[:, 0])
    h = np.minimum(box[3], boxes[:, 3]) - np.maximum(box[1], boxes[:, 1])
    return float((np.clip(w, 0, None) * np.clip(h, 0, None)).sum())


def _crossings(box: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Which segments p0->p1 pass through ``box`` (Liang-Barsky clipping, vectorised)."""
    d = p1 - p0
    t0 = np.zeros(len(p0))
    t1 = np.ones(len(p0))
    ok = np.ones(len(p0), dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for p, q in ((-d[:, 0], p0[:, 0] - box[0]), (d[:, 0], box[2] - p0[:, 0]),
                     (-d[:, 1], p0[:, 1] - box[1]), (d[:, 1], box[3] - p0[:, 1])):
            par = p == 0
            ok &= ~(par & (q < 0))
            r = q / np.where(par, 1.0, p)
            t0 = np.where(~par & (p < 0), np.maximum(t0, r), t0)
            t1 = np.where(~par & (p > 0), np.minimum(t1, r), t1)
    return ok & (t0 <= t1)


def _aligned_box(x: float, y: float, w: float, h: float, ha: str, va: str) -> np.ndarray:
    x0 = x if ha == "left" else x - w if ha == "right" else x - w / 2
    y0 = y if va == "bottom" else y - h if va == "top" else y - h / 2
    return np.array([x0, y0, x0 + w, y0 + h])


_DIRECTIONS = [(1, 1), (-1, 1), (1, -1), (-1, -1), (1, 0), (-1, 0), (0, 1), (0, -1)]
_RINGS = (1.0, 1.6, 2.4, 3.5, 5.0)


def _place_labels(ax, xy, segs, node_text, edge_text, *, font_size, node_size, hub, hub_size):
    """Write node and edge labels where they overlap no other label and, as far as the
    room allows, no node marker, no road and nothing outside the axes.

    Greedy: the most crowded nodes first, each label tried at 8 directions on rings of
    growing radius around its node (edge labels: along their edge, on its side), scored by
    overlap with the labels placed so far (forbidden in practice), with node markers, with
    the area outside the axes, by roads crossed and by distance. Far labels get a leader.
    """
    fig = ax.figure
    renderer = _renderer(fig)
    ax.apply_aspect()
    to_px = ax.transData.transform
    pt = fig.dpi / 72.0
    px = to_px(xy)
    seg_px = to_px(segs.reshape(-1, 2)).reshape(-1, 2, 2)
    p0, p1 = seg_px[:, 0], seg_px[:, 1]
    r_node = 0.5 * np.sqrt(node_size) * pt
    r = np.full(len(xy), r_node)
    r[hub] = 0.5 * np.sqrt(hub_size) * pt
    markers = np.c_[px - r[:, None], px + r[:, None]]
    axbox = ax.bbox.extents
    margin = 2.0  # px kept free around each label (its white backing reaches ~1.5 px out)
    bbox_style = dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.85)

    def measure(text: str) -> tuple[float, float]:
        tmp = ax.text(0.0, 0.0, text, fontsize=font_size)
        bb = tmp.get_window_extent(renderer)
        tmp.remove()
        return bb.width, bb.height

    placed: list[np.ndarray] = []

    def score(box: np.ndarray, own_node: int | None, own_edge: int | None, dist_rank: float) -> float:
        big = box + np.array([-margin, -margin, margin, margin])
        s = 1e4 * _overlap_area(big, np.array(placed).reshape(-1, 4))
        keep = np.ones(len(markers), dtype=bool)
        if own_node is not None:
            keep[own_node] = False
        s += 1e3 * _overlap_area(big, markers[keep])
        outside = (box[2] - box[0]) * (box[3] - box[1]) - _overlap_area(box, np.array([axbox]))
        s += 1e2 * outside
        hits = _crossings(box, p0, p1)
        if own_edge is not None:
            hits[own_edge] = False
        return s + 300.0 * float(hits.sum()) + dist_rank

    if node_text is not None:
        # crowded nodes first: they have the fewest good spots
        dist = np.hypot(*(px[:, None, :] - px[None, :, :]).transpose(2, 0, 1))
        crowd = (dist < 60.0 * pt).sum(axis=1)
        for v in sorted(range(len(xy)), key=lambda v: (-crowd[v], v)):
            text = node_text[v]
            if not text:
                continue
            w, h = measure(text)
            best = None
            for k, ring in enumerate(_RINGS):
                rad = r[v] + 2.0 * pt + (ring - 1.0) * (r_node + 6.0 * pt)
                for j, (cx, cy) in enumerate(_DIRECTIONS):
                    u = np.array([cx, cy], dtype=float) / np.hypot(cx, cy)
                    ha = "left" if cx > 0 else "right" if cx < 0 else "center"
                    va = "bottom" if cy > 0 else "top" if cy < 0 else "center"
                    at = px[v] + rad * u
                    box = _aligned_box(at[0], at[1], w, h, ha, va)
                    s = score(box, v, None, 200.0 * (ring - 1.0) + 0.1 * j)
                    if best is None or s < best[0]:
                        best = (s, box, rad * u, ha, va, k)
            _, box, off, ha, va, k = best
            placed.append(box)
            leader = dict(arrowstyle="-", lw=0.5, color="0.4", shrinkA=0.0, shrinkB=r[v] / pt) if k >= 2 else None
            ann = ax.annotate(text, xy=tuple(xy[v]), xytext=tuple(off / pt), textcoords="offset points",
                              ha=ha, va=va, fontsize=font_size, zorder=6, bbox=bbox_style, arrowprops=leader,
                              annotation_clip=False)
            ann.set_gid("node-label")

    if edge_text is not None:
        for e, text in enumerate(edge_text):
            if not text:
                continue
            w, h = measure(text)
            a, b = p0[e], p1[e]
            d = b - a
            length = float(np.hypot(*d)) or 1.0
            n = np.array([d[1], -d[0]]) / length  # the side the edge is drawn on (see _segments)
            reach = 0.5 * (abs(n[0]) * w + abs(n[1]) * h) + 2.0 * pt
            best = None
            for i, t in enumerate((0.5, 0.4, 0.6, 0.3, 0.7)):
                for k, extra in enumerate((0.0, 4.0, 10.0)):
                    at = a + t * d + (reach + extra * pt) * n
                    box = _aligned_box(at[0], at[1], w, h, "center", "center")
                    s = score(box, None, e, 50.0 * i + 100.0 * k)
                    if best is None or s < best[0]:
                        best = (s, box, at)
            _, box, at = best
            placed.append(box)
            pos = ax.transData.inverted().transform(at)
            txt = ax.text(pos[0], pos[1], text, fontsize=font_size - 1, color="C3", ha="center", va="center",
                          zorder=5, bbox=bbox_style)
            txt.set_gid("edge-label")


# ---------------------------------------------------------------------------------------
# Figures of the paper's reproduction (``bimodal reproduce``). Each function returns a
# Figure of a fixed size; :func:`save_figure_exact` writes it at exactly that many pixels.

FIGURE_DPI = 100


def figure_grid(nrows: int = 1, ncols: int = 1, figsize=(7.0, 6.0), **kwargs):
    """A fixed-size figure (constrained layout, Agg canvas) and its array of axes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=FIGURE_DPI, layout="constrained")
    FigureCanvasAgg(fig)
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
    return _xy(scenario.network)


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
    dp = np.maximum(plan.drone_parcels_h, 0.0)  # solver round-off is not "-0 drones/h"
    aerial = [f"{dp[v]:,.0f} drones/h" for v in range(sc.network.n_nodes)]
    road = [f"{x:,.1f} trucks/h" for x in np.maximum(plan.x_veh_h, 0.0)]
    mt = plan.metrics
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
    from matplotlib.colors import Normalize

    sc = plan.scenario
    net = sc.network
    st = network_style(net)  # the panel's size is the caller's; line and node weights follow the network
    xy = _node_xy(sc)
    span = _span(xy)
    inc = plan.latency_increase_pct
    vmax = float(vmax_pct) if vmax_pct is not None else max(float(inc.max(initial=0.0)), 1e-9)
    segs = _segments(xy, net.tail, net.head, offset=st.edge_offset * span)
    # no data limits from the edges (autolim=False): _frame sets the limits from the nodes
    # a grey casing keeps edges with ~0 % increase (palest colour) visible on white
    ax.add_collection(_line_collection(segs, st.line_scale * (1.8 + 1.6 * net.edge_class), colors="0.7", zorder=0.5),
                      autolim=False)
    lc = _line_collection(segs, st.line_scale * (1.0 + 1.6 * net.edge_class), cmap="magma_r",
                          norm=Normalize(0.0, vmax), zorder=1)
    lc.set_array(inc)
    ax.add_collection(lc, autolim=False)
    share = _truck_share(plan)
    dest = sc.demand_parcels_h > 0
    s = 70.0 * st.node_size / 30.0
    pts = ax.scatter(xy[dest, 0], xy[dest, 1], c=share[dest], cmap="coolwarm_r", norm=_share_norm(),
                     s=s, edgecolors="k", linewidths=min(0.5, st.node_edge_width), zorder=3)
    h = sc.hub
    ax.scatter([xy[h, 0]], [xy[h, 1]], marker="s", s=max(90.0 * st.node_size / 30.0, 25.0), color="tab:green",
               edgecolors="k", zorder=4)
    if colorbars:
        _plain_colorbar(ax.figure.colorbar(lc, ax=ax, label="latency increase (%)", shrink=0.8))
        _share_colorbar(ax.figure, pts, ax=ax, label="share delivered by truck", shrink=0.8)
    _frame(ax, xy, "")
    return lc, pts


def plot_plan_grid(plans: "Sequence[Plan]", *, title: str = ""):
    """Plans side by side (one panel each) with one shared colour scale for the latency increase."""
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
    _plain_colorbar(fig.colorbar(lc, ax=axes, label="edge latency increase over no trucks (%)", shrink=0.6,
                                 location="right"))
    _share_colorbar(fig, pts, ax=axes, label="share of the node's demand delivered by truck", shrink=0.6,
                    location="right")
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
            ax.annotate(f"gamma={gamma_label(p.gamma)}", (x, y), textcoords="offset points",
                        xytext=(6, 4 if drones else -10), fontsize=7, color=ax.lines[-1].get_color())
    ax.set_xlabel("societal latency (min)")
    ax.set_ylabel("parcel latency (min)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    gs = sorted({round(p.gamma, 6) for p in plans})
    ax.set_title((title + "\n" if title else "") + f"trade-off over gamma ({len(gs)} values from {gs[0]:g} to {gs[-1]:g})",
                 fontsize=9)
    return fig


def plot_budget_tradeoff(sweeps: "Sequence[Sequence[Plan]]", *, title: str = ""):
    """Parcel and societal latency (min) against the operating cost ($/h) over budget sweeps,
    one line per gamma; a marker where each limit starts or stops binding."""
    fig, axes = figure_grid(1, 2, figsize=(11.0, 4.4))
    ax_p, ax_s = axes[0, 0], axes[0, 1]
    for plans in sweeps:
        if not plans:
            continue
        b = np.array([p.scenario.budget_usd_h for p in plans])
        parcel = np.array([p.metrics.parcel_latency_min for p in plans])
        soc = np.array([p.metrics.societal_latency_min for p in plans])
        lbl = f"gamma = {gamma_label(plans[0].gamma)}"
        (lp,) = ax_p.plot(b, parcel, "o-", ms=3, lw=1.2, label=lbl)
        ax_s.plot(b, soc, "o-", ms=3, lw=1.2, color=lp.get_color(), label=lbl)
        binding = [{lv.label for lv in p.limits if lv.binding} for p in plans]
        for i in range(1, len(plans)):
            for label in sorted(binding[i] ^ binding[i - 1]):
                state = "binds" if label in binding[i] else "free"
                for ax, yv in ((ax_p, parcel), (ax_s, soc)):
                    ax.axvline(b[i], color=lp.get_color(), lw=0.6, ls=":", alpha=0.8)
                ax_p.annotate(f"{label} {state}", (b[i], parcel[i]),
                              textcoords="offset points", xytext=(4, 6), fontsize=7, color=lp.get_color(),
                              rotation=30)
    for ax, what in ((ax_p, "parcel latency (min)"), (ax_s, "societal latency (min)")):
        ax.set_xlabel("budget C0 ($/h)")
        ax.set_ylabel(what)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle((title + ": " if title else "") + "latency against money (dotted: a limit starts or stops binding)",
                 fontsize=10)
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
