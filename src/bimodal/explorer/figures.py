"""The map of a plan as Bokeh models: one builder for the live page and the static ``plan.html``.

:func:`plan_map` draws a :class:`~bimodal.results.Plan` (solved or read with ``Plan.read``)
from :mod:`.views`' columns: the edges as a few NaN-separated lines, one per colour step of a
fixed scale (truck flow on a log scale or % latency increase), the destinations coloured by
the share delivered by truck, the hubs, the drone flights in use, the edges outside the
latency fit's domain and the no-fly zones, with hovers in units and the two colour bars.
Nothing here needs a server: :class:`MapFigure` keeps the sources so that the live page can
pour a new plan into them (:meth:`MapFigure.show`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..results import Plan
from ..scenario import Scenario
from . import views
from .tiles import TileSpec

__all__ = ["MapFigure", "plan_map", "palettes", "EDGE_MODES", "NONE_COLOUR", "OOD_COLOUR", "DRONE_COLOUR",
           "HIGH_COLOUR"]

NONE_COLOUR = "#cfcfcf"
OOD_COLOUR = "#1f5fbf"
DRONE_COLOUR = "#7b2fa6"
HIGH_COLOUR = "#3d0000"
#: What the edges can be coloured by (the ``colour_by`` control's order).
EDGE_MODES = ("truck_flow_veh_h", "latency_increase_pct")

#: The edge hover: ``@e{road}`` etc. look the edge up in the per-edge source ``s``.
EDGE_HOVER_JS = """
const d = s.data, i = value;
const f = (v, n) => Number(v).toLocaleString('en-US', {minimumFractionDigits: n, maximumFractionDigits: n});
switch (format) {
  case 'road': return d['from'][i] + ' -> ' + d['to'][i] + ' (' + names[d.road_class[i]] + ', ' + f(d.length_km[i], 3) + ' km)';
  case 'flow': return f(d.truck_flow_veh_h[i], 1) + ' veh/h';
  case 'nominal': return f(d.nominal_flow_veh_h[i], 0) + ' veh/h';
  case 'latency': return f(d.latency_min[i], 3) + ' min';
  case 'increase': return f(d.latency_increase_pct[i], 2) + ' %';
  case 'domain': return d.outside_fit_domain[i] ? 'outside the latency fit (extrapolated)' : 'inside the latency fit';
}
return String(value);
"""


def palettes() -> tuple[list[str], list[str]]:
    """(edge palette low -> high, node palette all-by-drone -> all-by-truck)."""
    from bokeh.palettes import PRGn11, YlOrRd9

    edge = list(YlOrRd9[:7])     # dark red (heavy) ... light orange (light); the palest yellows dropped
    edge = edge[::-1]            # low -> high
    node = list(PRGn11)          # purple (all by drone) ... green (all by truck)
    if node[0].lower() in ("#00441b", "#1b7837"):  # bokeh orders some palettes dark-last
        node = node[::-1]
    return edge, node


@dataclass
class MapFigure:
    """The map's figure and the sources a new plan of the same scenario is poured into."""

    figure: object
    geo: views.Geometry
    segs: np.ndarray                       # (n_edges, 2, 2) km
    scales: dict[str, tuple[float, float, bool]]   # mode -> (low, high, log)
    mappers: dict[str, object]
    mode_titles: dict[str, str]
    n_bins: int
    edges: object                          # one row per edge (the hover's table)
    bin_sources: list
    bin_renderers: list
    nodes: object
    hubs: object
    flights: object
    ood: object
    edge_bar: object
    node_renderer: object
    hub_renderer: object
    mode: str = EDGE_MODES[0]
    extra: dict = field(default_factory=dict)

    def binned(self, p: Plan, mode: str | None = None) -> list[dict]:
        """The columns of each colour step's line for ``p`` coloured by ``mode`` (default: the current)."""
        cols = views.edge_columns(p)
        used = cols["truck_flow_veh_h"] > 0
        lo, hi, log = self.scales[mode or self.mode]
        bins = views.colour_bins(cols[mode or self.mode], used, lo, hi, self.n_bins, log=log)
        return views.binned_lines(self.segs, bins, self.n_bins)

    def ood_cols(self, p: Plan) -> dict:
        e = p.out_of_domain_edges()
        return views.nan_lines(self.segs[e, 0], self.segs[e, 1], e=e.astype(np.int32))

    def flight_cols(self, p: Plan) -> dict:
        f = views.drone_flights(p)
        xy = self.geo.xy
        ids = p.scenario.network.node_ids
        return views.nan_lines(xy[f["hub"]], xy[f["node"]], hub=ids[f["hub"]].astype(np.int64),
                               node=ids[f["node"]].astype(np.int64), drone_parcels_h=f["drone_parcels_h"],
                               flight_min=f["flight_min"])

    def set_mode(self, mode: str, p: Plan) -> None:
        """Colour the edges by ``mode`` (one of :data:`EDGE_MODES`)."""
        self.mode = mode
        for src, cols in zip(self.bin_sources, self.binned(p)):
            src.data = cols
        self.edge_bar.color_mapper = self.mappers[mode]
        self.edge_bar.title = self.mode_titles[mode]

    def show(self, p: Plan) -> None:
        """Pour plan ``p`` (of the same network) into the sources."""
        self.edges.data.update(views.edge_columns(p))
        for src, cols in zip(self.bin_sources, self.binned(p)):
            src.data = cols
        # all columns: the destinations change with the hubs (a hub has no demand)
        self.nodes.data = {**views.node_static_columns(p.scenario, self.geo), **views.node_columns(p)}
        self.hubs.data = views.hub_columns(p.scenario, self.geo, p)
        self.flights.data = self.flight_cols(p)
        self.ood.data = self.ood_cols(p)


def plan_map(p: Plan, *, render: str = "canvas", width: int = 920, height: int = 720,
             scenario: Scenario | None = None, tiles: TileSpec | None = None) -> MapFigure:
    """The map of ``p``; its colour scales are fixed from ``p`` (1.25 times its largest value,
    rounded up to 1, 2, 2.5 or 5 times a power of ten) and kept when later plans are shown.

    ``scenario`` is the network drawn (default ``p.scenario``; the live page passes the
    scenario it was started on, whose hubs may later change). With ``tiles`` (lon/lat
    networks only) the map is drawn in Web Mercator over that tile layer (the renderer
    named ``base_map``), its axes in degrees.

    Raises
    ------
    InputError
        ``tiles`` for a network that is not in lon/lat.
    """
    from bokeh.models import (ColorBar, ColumnDataSource, CustomJSHover, FixedTicker, HoverTool, LinearColorMapper,
                              LogColorMapper)
    from bokeh.plotting import figure

    sc = p.scenario if scenario is None else scenario
    geo = views.geometry(sc, mercator=tiles is not None)
    edge_pal, node_pal = palettes()

    flow_hi = views.nice_ceiling(float(np.max(p.x_veh_h, initial=0.0)) * 1.25)
    inc_hi = views.nice_ceiling(float(np.max(np.where(p.x_veh_h > 1e-6, p.latency_increase_pct, 0.0),
                                             initial=0.0)) * 1.25)
    flow_lo = flow_hi / 1000.0
    scales = {"truck_flow_veh_h": (flow_lo, flow_hi, True), "latency_increase_pct": (0.0, inc_hi, False)}
    mappers = {
        "truck_flow_veh_h": LogColorMapper(palette=edge_pal, low=flow_lo, high=flow_hi, high_color=HIGH_COLOUR),
        "latency_increase_pct": LinearColorMapper(palette=edge_pal, low=0.0, high=inc_hi, high_color=HIGH_COLOUR),
    }
    mode_titles = {
        "truck_flow_veh_h": f"truck flow, veh/h (fixed log scale {flow_lo:g}-{flow_hi:g}; grey: no trucks)",
        "latency_increase_pct": f"latency increase, % (fixed scale 0-{inc_hi:g}; grey: no trucks)"}
    node_mapper = LinearColorMapper(palette=node_pal, low=0.0, high=1.0)
    segs = views.edge_segments(sc, geo)

    edges = ColumnDataSource({**views.edge_info_static(sc), **views.edge_columns(p)}, name="edges")
    nodes = ColumnDataSource({**views.node_static_columns(sc, geo), **views.node_columns(p)}, name="nodes")
    hubs = ColumnDataSource(views.hub_columns(sc, geo, p), name="hubs")

    where = "km, to scale" if tiles is None else f"Web Mercator over {tiles.name} tiles"
    axes = {"x_axis_label": "km", "y_axis_label": "km"} if tiles is None else {
        "x_axis_type": "mercator", "y_axis_type": "mercator", "x_axis_label": "longitude", "y_axis_label": "latitude"}
    fig = figure(width=width, height=height, output_backend=render, match_aspect=True,
                 tools="pan,wheel_zoom,box_zoom,reset,save", active_scroll="wheel_zoom",
                 title=f"{sc.name}: {sc.network.n_edges:,} roads, {sc.network.n_nodes:,} nodes ({where})",
                 name="map", **axes)
    fig.grid.visible = False
    if tiles is not None:  # under everything else; a tile that fails to load is left blank
        from bokeh.models import WMTSTileSource

        fig.add_tile(WMTSTileSource(url=tiles.url, attribution=tiles.attribution), name="base_map", alpha=0.6)
    m = MapFigure(figure=fig, geo=geo, segs=segs, scales=scales, mappers=mappers, mode_titles=mode_titles,
                  n_bins=len(edge_pal), edges=edges, bin_sources=[], bin_renderers=[], nodes=nodes, hubs=hubs,
                  flights=None, ood=None, edge_bar=None, node_renderer=None, hub_renderer=None)
    m.bin_sources = [ColumnDataSource(c, name=f"edges_bin_{k - 1}") for k, c in enumerate(m.binned(p))]
    m.flights = ColumnDataSource(m.flight_cols(p), name="flights")
    m.ood = ColumnDataSource(m.ood_cols(p), name="ood")

    # a few NaN-separated lines, one per colour step: one path (canvas) or draw call (WebGL) each,
    # however many edges; one line per edge (MultiLine) is drawn line by line, far slower
    colours = [NONE_COLOUR] + list(edge_pal) + [HIGH_COLOUR]
    for k, (src, col) in enumerate(zip(m.bin_sources, colours)):
        kw = {"legend_label": "no trucks"} if k == 0 else {}
        m.bin_renderers.append(fig.line("x", "y", source=src, line_color=col, line_width=1.0 if k == 0 else 2.5,
                                        **kw))
    ood_r = fig.line("x", "y", source=m.ood, line_color=OOD_COLOUR, line_width=4, line_dash="dashed",
                     line_alpha=0.9, legend_label="outside the latency fit's domain")
    flights_r = fig.line("x", "y", source=m.flights, line_color=DRONE_COLOUR, line_alpha=0.45, line_width=1,
                         legend_label="drone flights in use")
    edge_fmt = CustomJSHover(args={"s": edges, "names": list(sc.network.class_names)}, code=EDGE_HOVER_JS)
    node_size = float(np.clip(10 * np.sqrt(300 / max(sc.destinations.size, 1)), 3, 12))
    m.node_renderer = fig.scatter("x", "y", source=nodes, size=node_size, line_color="#333333", line_width=0.3,
                                  fill_color={"field": "truck_share", "transform": node_mapper})
    m.hub_renderer = fig.scatter("x", "y", source=hubs, marker="star", size=18, fill_color="black",
                                 line_color="white", legend_label="hub" + ("s" if sc.ops.hubs.n_hubs > 1 else ""))
    zones = views.zone_columns(sc, geo)
    if zones["xs"]:  # on top of the nodes, so that a zone in a dense area stays visible
        fig.patches("xs", "ys", source=ColumnDataSource(zones, name="zones"), fill_color="#d62728",
                    fill_alpha=0.12, line_color="#d62728", line_width=2.5, line_alpha=0.9,
                    legend_label="no-fly zone")
    fig.legend.location = "top_left"
    fig.legend.background_fill_alpha = 0.7
    fig.legend.label_text_font_size = "9pt"
    fig.add_tools(
        HoverTool(renderers=m.bin_renderers[1:] + [ood_r], tooltips=[
            ("road", "@e{road}"), ("truck flow", "@e{flow}"), ("nominal flow", "@e{nominal}"),
            ("latency", "@e{latency}"), ("latency increase", "@e{increase}"), ("fit domain", "@e{domain}")],
            formatters={"@e": edge_fmt}, line_policy="nearest"),
        HoverTool(renderers=[m.bin_renderers[0]], tooltips=[
            ("road", "@e{road}"), ("truck flow", "@e{flow}"), ("nominal flow", "@e{nominal}"),
            ("latency", "@e{latency}")], formatters={"@e": edge_fmt}, line_policy="nearest"),
        HoverTool(renderers=[m.node_renderer], tooltips=[
            ("node", "@node"), ("demand", "@demand_parcels_h{0,0.0} parcels/h"),
            ("by truck", "@truck_parcels_h{0,0.0} parcels/h"), ("by drone", "@drone_parcels_h{0,0.0} parcels/h"),
            ("share by truck", "@truck_share{0.000}"), ("drone flight", "@drone_latency_min{0.00} min")]),
        HoverTool(renderers=[m.hub_renderer], tooltips=[
            ("hub", "@node"), ("trucks", "@trucks_h{0,0.0} trucks/h"),
            ("drones", "@drone_parcels_h{0,0.0} parcels/h"), ("cost", "@cost_usd_h{0,0.00} $/h")]),
        HoverTool(renderers=[flights_r], tooltips=[("drone flight", "hub @hub -> @node"),
                                                   ("drones", "@drone_parcels_h{0,0.0} parcels/h"),
                                                   ("flight", "@flight_min{0.00} min")], line_policy="nearest"),
    )
    m.edge_bar = ColorBar(color_mapper=mappers["truck_flow_veh_h"], title=mode_titles["truck_flow_veh_h"],
                          location=(0, 0), orientation="horizontal", height=10, width=420, padding=6,
                          name="edge_colour_bar")
    fig.add_layout(m.edge_bar, "below")
    fig.add_layout(ColorBar(color_mapper=node_mapper, title="node: share delivered by truck (fixed 0-1)",
                            ticker=FixedTicker(ticks=[0, 0.25, 0.5, 0.75, 1]), width=10, padding=6,
                            name="node_colour_bar"), "right")
    return m
