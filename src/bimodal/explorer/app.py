"""The explorer page: one Bokeh document per browser session over a :class:`PlanSession`.

Every model the tests look at has a ``name``: the controls ``gamma``, ``budget``,
``drone_speed``, ``drones``, ``formulation``, ``colour_by``; the texts ``header``,
``metrics``, ``message``, ``status``, ``downloads``, ``warnings``; the figures ``map`` and
``tradeoff``; the sources ``edges`` (one row per edge, what the hover shows),
``edges_bin_-1`` .. ``edges_bin_7`` (the edges of each colour step as one NaN-separated
line: -1 no trucks, 7 above the scale), ``nodes``, ``hubs``, ``flights``, ``ood`` and
``current_point``; the colour bars ``edge_colour_bar`` and ``node_colour_bar``. A browser
test reads them with ``Bokeh.documents[0].get_model_by_name(...)``.
"""

from __future__ import annotations

import html
import secrets
from dataclasses import dataclass, field
from functools import partial
import numpy as np

from ..latency import LatencyModel
from ..results import Plan
from ..scenario import Scenario
from . import views
from .downloads import download_name, geojson_available
from .session import Curve, Outcome, PlanCache, PlanSession, Settings

__all__ = ["ExplorerApp", "SessionView"]

NONE_COLOUR = "#cfcfcf"
OOD_COLOUR = "#1f5fbf"
DRONE_COLOUR = "#7b2fa6"
HIGH_COLOUR = "#3d0000"
#: Sliders re-plan while they move when a plan takes less than this (build + solve), else on release.
LIVE_SOLVE_S = 0.25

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


def _palettes():
    from bokeh.palettes import PRGn11, YlOrRd9

    edge = list(YlOrRd9[:7])     # dark red (heavy) ... light orange (light); the palest yellows dropped
    edge = edge[::-1]            # low -> high
    node = list(PRGn11)          # purple (all by drone) ... green (all by truck)
    if node[0].lower() in ("#00441b", "#1b7837"):  # bokeh orders some palettes dark-last
        node = node[::-1]
    return edge, node


@dataclass
class ExplorerApp:
    """What one server serves: a scenario (and model) and its first settings; sessions share
    the plan cache and the download registry."""

    scenario: Scenario
    model: LatencyModel
    initial: Settings
    solver: str = "clarabel"
    time_limit_s: float = 30.0
    cache: PlanCache = field(default_factory=PlanCache)
    sessions: dict[str, "SessionView"] = field(default_factory=dict)
    curve: bool = True
    render: str = "canvas"
    first_plan: Plan | None = None   # the plan of ``initial``, solved once for every session

    def new_session(self) -> PlanSession:
        return PlanSession(self.scenario, self.model, solver=self.solver, time_limit_s=self.time_limit_s,
                           cache=self.cache, curve=self.curve)

    def make_document(self, doc) -> "SessionView":
        """Bokeh's application function: build the page for a new browser session."""
        view = SessionView(self, doc)
        self.sessions[view.token] = view

        def destroyed(_ctx, token=view.token):
            v = self.sessions.pop(token, None)
            if v is not None:
                v.session.close()

        doc.on_session_destroyed(destroyed)
        return view


class SessionView:
    """The models of one page and the callbacks between them and its :class:`PlanSession`."""

    def __init__(self, app: ExplorerApp, doc) -> None:
        from bokeh.layouts import column, row
        from bokeh.models import (ColorBar, ColumnDataSource, CustomJSHover, Div, FixedTicker, HoverTool,
                                  LinearColorMapper, LogColorMapper,
                                  RadioButtonGroup, Slider, Toggle)
        from bokeh.plotting import figure

        self.app, self.doc = app, doc
        self.token = secrets.token_urlsafe(16)
        sc = app.scenario
        self.geo = views.geometry(sc)
        self.session = app.new_session()
        first = self.session.start(app.initial, app.first_plan)
        if first.plan is None:  # the server checked the first settings; this is a bug
            raise RuntimeError(first.error)
        p0 = first.plan
        self.plan = p0
        self.applied_generation = 0
        self.kinds = [("plan.json", "JSON"), ("edges.csv", "CSV (edges)"), ("plan.png", "PNG")]
        if geojson_available(sc):
            self.kinds.append(("plan.geojson", "GeoJSON"))
        edge_pal, node_pal = _palettes()

        # ---------------------------------------------------------------- fixed colour scales
        flow_hi = views.nice_ceiling(float(np.max(p0.x_veh_h, initial=0.0)) * 1.25)
        inc_hi = views.nice_ceiling(float(np.max(np.where(p0.x_veh_h > 1e-6, p0.latency_increase_pct, 0.0),
                                                 initial=0.0)) * 1.25)
        flow_lo = flow_hi / 1000.0
        self.scales = {"truck_flow_veh_h": (flow_lo, flow_hi, True), "latency_increase_pct": (0.0, inc_hi, False)}
        self.mappers = {
            "truck_flow_veh_h": LogColorMapper(palette=edge_pal, low=flow_lo, high=flow_hi, high_color=HIGH_COLOUR),
            "latency_increase_pct": LinearColorMapper(palette=edge_pal, low=0.0, high=inc_hi, high_color=HIGH_COLOUR),
        }
        self.mode_titles = {
            "truck_flow_veh_h": f"truck flow, veh/h (fixed log scale {flow_lo:g}-{flow_hi:g}; grey: no trucks)",
            "latency_increase_pct": f"latency increase, % (fixed scale 0-{inc_hi:g}; grey: no trucks)"}
        self.mode = "truck_flow_veh_h"
        self.n_bins = len(edge_pal)
        node_mapper = LinearColorMapper(palette=node_pal, low=0.0, high=1.0)

        # ---------------------------------------------------------------- sources
        self.segs = views.edge_segments(sc, self.geo)
        # one row per edge: what the hover shows (the lines below refer to it by edge index)
        self.edges = ColumnDataSource({**views.edge_info_static(sc), **views.edge_columns(p0)}, name="edges")
        self.bin_sources = [ColumnDataSource(c, name=f"edges_bin_{k - 1}")
                            for k, c in enumerate(self._binned(p0))]
        self.nodes = ColumnDataSource({**views.node_static_columns(sc, self.geo), **views.node_columns(p0)},
                                      name="nodes")
        self.hubs = ColumnDataSource(views.hub_columns(sc, self.geo, p0), name="hubs")
        self.flights = ColumnDataSource(self._flight_cols(p0), name="flights")
        self.ood = ColumnDataSource(self._ood_cols(p0), name="ood")
        self.curve_src = {d: ColumnDataSource({"x": [], "y": [], "gamma": []}, name=f"curve_{int(d)}")
                          for d in (False, True)}
        self.point = ColumnDataSource({"x": [p0.metrics.societal_latency_min], "y": [p0.metrics.parcel_latency_min],
                                       "gamma": [p0.gamma]}, name="current_point")

        # ---------------------------------------------------------------- the map
        fig = figure(width=920, height=720, output_backend=app.render, match_aspect=True,
                     tools="pan,wheel_zoom,box_zoom,reset,save", active_scroll="wheel_zoom",
                     title=f"{sc.name}: {sc.network.n_edges:,} roads, {sc.network.n_nodes:,} nodes (km, to scale)",
                     x_axis_label="km", y_axis_label="km", name="map")
        fig.grid.visible = False
        # a few NaN-separated lines, one per colour step: one path (canvas) or draw call (WebGL) each,
        # however many edges; one line per edge (MultiLine) is drawn line by line, far slower
        colours = [NONE_COLOUR] + list(edge_pal) + [HIGH_COLOUR]
        self.bin_renderers = []
        for k, (src, col) in enumerate(zip(self.bin_sources, colours)):
            kw = {"legend_label": "no trucks"} if k == 0 else {}
            self.bin_renderers.append(fig.line("x", "y", source=src, line_color=col,
                                               line_width=1.0 if k == 0 else 2.5, **kw))
        self.ood_r = fig.line("x", "y", source=self.ood, line_color=OOD_COLOUR, line_width=4, line_dash="dashed",
                              line_alpha=0.9, legend_label="outside the latency fit's domain")
        flights_r = fig.line("x", "y", source=self.flights, line_color=DRONE_COLOUR, line_alpha=0.45, line_width=1,
                             legend_label="drone flights in use")
        edge_fmt = CustomJSHover(args={"s": self.edges, "names": list(sc.network.class_names)}, code=EDGE_HOVER_JS)
        node_size = float(np.clip(10 * np.sqrt(300 / max(sc.destinations.size, 1)), 3, 12))
        nodes_r = fig.scatter("x", "y", source=self.nodes, size=node_size, line_color="#333333", line_width=0.3,
                              fill_color={"field": "truck_share", "transform": node_mapper})
        hubs_r = fig.scatter("x", "y", source=self.hubs, marker="star", size=18, fill_color="black",
                             line_color="white", legend_label="hub" + ("s" if sc.ops.hubs.n_hubs > 1 else ""))
        zones = views.zone_columns(sc, self.geo)
        if zones["xs"]:  # on top of the nodes, so that a zone in a dense area stays visible
            fig.patches("xs", "ys", source=ColumnDataSource(zones, name="zones"), fill_color="#d62728",
                        fill_alpha=0.12, line_color="#d62728", line_width=2.5, line_alpha=0.9,
                        legend_label="no-fly zone")
        fig.legend.location = "top_left"
        fig.legend.background_fill_alpha = 0.7
        fig.legend.label_text_font_size = "9pt"
        fig.add_tools(
            HoverTool(renderers=self.bin_renderers[1:] + [self.ood_r], tooltips=[
                ("road", "@e{road}"), ("truck flow", "@e{flow}"), ("nominal flow", "@e{nominal}"),
                ("latency", "@e{latency}"), ("latency increase", "@e{increase}"), ("fit domain", "@e{domain}")],
                formatters={"@e": edge_fmt}, line_policy="nearest"),
            HoverTool(renderers=[self.bin_renderers[0]], tooltips=[
                ("road", "@e{road}"), ("truck flow", "@e{flow}"), ("nominal flow", "@e{nominal}"),
                ("latency", "@e{latency}")], formatters={"@e": edge_fmt}, line_policy="nearest"),
            HoverTool(renderers=[nodes_r], tooltips=[
                ("node", "@node"), ("demand", "@demand_parcels_h{0,0.0} parcels/h"),
                ("by truck", "@truck_parcels_h{0,0.0} parcels/h"), ("by drone", "@drone_parcels_h{0,0.0} parcels/h"),
                ("share by truck", "@truck_share{0.000}"), ("drone flight", "@drone_latency_min{0.00} min")]),
            HoverTool(renderers=[hubs_r], tooltips=[
                ("hub", "@node"), ("trucks", "@trucks_h{0,0.0} trucks/h"),
                ("drones", "@drone_parcels_h{0,0.0} parcels/h"), ("cost", "@cost_usd_h{0,0.00} $/h")]),
            HoverTool(renderers=[flights_r], tooltips=[("drone flight", "hub @hub -> @node"),
                                                       ("drones", "@drone_parcels_h{0,0.0} parcels/h"),
                                                       ("flight", "@flight_min{0.00} min")], line_policy="nearest"),
        )
        self.edge_bar = ColorBar(color_mapper=self.mappers["truck_flow_veh_h"], title=self.mode_titles["truck_flow_veh_h"],
                                 location=(0, 0), orientation="horizontal", height=10, width=420, padding=6,
                                 name="edge_colour_bar")
        fig.add_layout(self.edge_bar, "below")
        fig.add_layout(ColorBar(color_mapper=node_mapper, title="node: share delivered by truck (fixed 0-1)",
                                ticker=FixedTicker(ticks=[0, 0.25, 0.5, 0.75, 1]), width=10, padding=6,
                                name="node_colour_bar"), "right")
        self.map = fig

        # ---------------------------------------------------------------- the trade-off curve
        tf = figure(width=380, height=300, title="trade-off over gamma (computing ...)", tools="pan,wheel_zoom,reset,save",
                    x_axis_label="societal latency (min)", y_axis_label="parcel latency (min)", name="tradeoff")
        for d, colour in ((False, "#555555"), (True, DRONE_COLOUR)):
            lbl = "with drones" if d else "without drones"
            tf.line("x", "y", source=self.curve_src[d], color=colour, legend_label=lbl)
            tf.scatter("x", "y", source=self.curve_src[d], color=colour, size=5, legend_label=lbl)
        cur = tf.scatter("x", "y", source=self.point, marker="circle", size=13, fill_color="#d62728",
                         line_color="black", legend_label="current plan")
        tf.add_tools(HoverTool(renderers=[cur] + [r for r in tf.renderers if r is not cur],
                               tooltips=[("gamma", "@gamma{0.00}"), ("societal", "@x{0.0000} min"),
                                         ("parcel", "@y{0.0000} min")]))
        tf.legend.label_text_font_size = "8pt"
        tf.legend.location = "top_right"
        self.tradeoff = tf

        # ---------------------------------------------------------------- controls
        s0 = app.initial
        self.gamma = Slider(title="gamma (weight of parcel latency)", start=0.0, end=1.0, step=0.01, value=s0.gamma,
                            name="gamma", width=360)
        bmax = views.nice_ceiling(max(2.0 * sc.budget_usd_h, s0.budget_usd_h, 1.0))
        self.budget = Slider(title="budget ($/h)", start=0.0, end=bmax, step=bmax / 200, value=s0.budget_usd_h,
                             name="budget", width=360, format="0,0")
        vmax = views.nice_ceiling(max(4.0 * sc.drone_speed_km_h, s0.drone_speed_km_h, 10.0))
        self.speed = Slider(title="drone speed (km/h" + (", every hub" if sc.ops.hubs.n_hubs > 1 else "") + ")",
                            start=1.0, end=vmax, step=0.5, value=s0.drone_speed_km_h, name="drone_speed", width=360)
        self.range = None
        if s0.drone_range_km is not None:  # real operations with a finite drone range
            rmax = views.nice_ceiling(max(3.0 * s0.drone_range_km, 10.0))
            self.range = Slider(title="drone range (km" + (", every hub" if sc.ops.hubs.n_hubs > 1 else "") + ")",
                                start=0.5, end=rmax, step=0.5, value=s0.drone_range_km, name="drone_range",
                                width=360)
        self.drones = Toggle(label="drones on" if s0.drones else "drones off", active=s0.drones, button_type="primary", name="drones", width=120)
        no_drones = str(getattr(sc, "drones_unavailable", "") or "")
        if no_drones:  # e.g. a network without coordinates: no parcel can fly
            self.drones.disabled = self.speed.disabled = True
            if self.range is not None:
                self.range.disabled = True
            self.drones.label = "drones unavailable"
        self.form = RadioButtonGroup(labels=["link (exact)", f"path (K = {sc.max_path_edges}"
                                             + (f", k = {sc.k_shortest} shortest" if sc.k_shortest else "") + ")"],
                                     active=0 if s0.formulation == "link" else 1, name="formulation", width=360)
        self.colour_by = RadioButtonGroup(labels=["colour: truck flow", "colour: % latency increase"], active=0,
                                          name="colour_by", width=360)
        self.message = Div(text=html.escape(f"drones unavailable: {no_drones}") if no_drones else "", name="message",
                           width=360,
                           styles={"color": "#b00020", "font-weight": "bold"})
        self.status = Div(text=self._status_text(first), name="status", width=360, styles={"color": "#555"})
        self.metrics = Div(text=views.metrics_html(p0), name="metrics", width=380)
        self.downloads = Div(text=self._downloads_html(), name="downloads", width=380)
        self.warnings = Div(text=self._warnings_html(p0), name="warnings", width=380)
        # small networks re-plan while a slider moves; large ones when it is released (a drag
        # would otherwise queue a solve of about a second behind every move)
        self.live = (p0.build_seconds + p0.solve_seconds) < LIVE_SOLVE_S
        for w in (self.gamma, self.budget, self.speed) + ((self.range,) if self.range is not None else ()):
            w.on_change("value" if self.live else "value_throttled", self._changed)
        self.drones.on_change("active", self._changed)
        self.form.on_change("active", self._changed)
        self.colour_by.on_change("active", self._recolour)

        style = Div(text="<style>.bimodal-metrics table{border-collapse:collapse;font-size:12px}"
                         ".bimodal-metrics td{padding:1px 6px}.bimodal-metrics td.v{text-align:right}</style>")
        when = "while a slider moves" if self.live else "when a slider is released"
        head = Div(text=f"<b>{html.escape(sc.title or sc.name)}</b><br><span style='color:#555'>re-plans {when}"
                        f"</span>", width=380, name="header")
        sliders = [self.gamma, self.budget, self.speed] + ([self.range] if self.range is not None else [])
        controls = column(head, *sliders, row(self.drones, Div(text="", width=10)), self.form, self.message, self.status, self.metrics, self.downloads, self.tradeoff, self.warnings,
                          self.colour_by, width=390)
        doc.add_root(row(column(style, controls), column(fig)))
        doc.title = f"bimodal explore: {sc.name}"

        s = self.session
        s.on_result = lambda out: self._later(self._apply, out)
        s.on_curve = lambda c: self._later(self._apply_curve, c)
        s.on_busy = lambda st: self._later(self._busy, st)
        if s.curve is not None:
            self._apply_curve(s.curve)

    # ------------------------------------------------------------------ helpers
    def _binned(self, p) -> list[dict]:
        cols = views.edge_columns(p)
        used = cols["truck_flow_veh_h"] > 0
        lo, hi, log = self.scales[self.mode]
        bins = views.colour_bins(cols[self.mode], used, lo, hi, self.n_bins, log=log)
        return views.binned_lines(self.segs, bins, self.n_bins)

    def _ood_cols(self, p) -> dict:
        e = p.out_of_domain_edges()
        return views.nan_lines(self.segs[e, 0], self.segs[e, 1], e=e.astype(np.int32))

    def _flight_cols(self, p) -> dict:
        f = views.drone_flights(p)
        xy = self.geo.xy_km
        ids = p.scenario.network.node_ids
        return views.nan_lines(xy[f["hub"]], xy[f["node"]], hub=ids[f["hub"]].astype(np.int64),
                               node=ids[f["node"]].astype(np.int64), drone_parcels_h=f["drone_parcels_h"],
                               flight_min=f["flight_min"])

    def _later(self, fn, arg) -> None:
        """Run ``fn(arg)`` on the document's thread (thread-safe; a closed session ignores it)."""
        try:
            self.doc.add_next_tick_callback(partial(fn, arg))
        except Exception:  # noqa: BLE001 - the session was destroyed meanwhile
            pass

    def settings(self) -> Settings:
        return Settings(gamma=self.gamma.value, drones=bool(self.drones.active), budget_usd_h=self.budget.value,
                        drone_speed_km_h=self.speed.value, formulation="link" if self.form.active == 0 else "path",
                        drone_range_km=None if self.range is None else self.range.value)

    def _status_text(self, out: Outcome) -> str:
        p = out.plan
        if p is None:
            return "the last feasible plan is shown"
        return (f"plan {out.generation}: gamma {p.gamma:g}, {'with' if p.drones else 'without'} drones, "
                f"{out.seconds * 1e3:.0f} ms")

    def _downloads_html(self) -> str:
        p = self.plan
        g = self.applied_generation
        links = " · ".join(
            f"<a href='/download/{self.token}/{k}?g={g}' download='{html.escape(download_name(p, k))}' "
            f"data-kind='{k}'>{label}</a>"
            for k, label in self.kinds)
        return f"<div class='bimodal-downloads'>download this plan: {links}</div>"

    @staticmethod
    def _warnings_html(p) -> str:
        lines = views.warnings_list(p)
        if not lines:
            return "<div class='bimodal-warnings'>All edge flows are inside the latency fit's domain.</div>"
        items = "".join(f"<li>{html.escape(x)}</li>" for x in lines)
        return (f"<div class='bimodal-warnings'><b>Outside the latency fit's domain</b> (the plan extrapolates "
                f"the fit there; dashed blue on the map):<ul style='margin:2px 0 0 14px;padding:0'>{items}</ul></div>")

    # ------------------------------------------------------------------ callbacks (document thread)
    def _changed(self, _attr, _old, _new) -> None:
        if not self.drones.disabled:
            self.drones.label = "drones on" if self.drones.active else "drones off"
        g = self.session.request(self.settings())
        self.status.text = f"solving (request {g}) ..."

    def _busy(self, st: Settings) -> None:
        if self.session.generation > self.applied_generation:
            self.status.text = f"solving gamma {st.gamma:g}, budget {st.budget_usd_h:,.0f} $/h ..."

    def _recolour(self, _attr, _old, new) -> None:
        key = "truck_flow_veh_h" if new == 0 else "latency_increase_pct"
        self.mode = key
        for src, cols in zip(self.bin_sources, self._binned(self.plan)):
            src.data = cols
        self.edge_bar.color_mapper = self.mappers[key]
        self.edge_bar.title = self.mode_titles[key]

    def _apply(self, out: Outcome) -> None:
        if out.generation < self.session.generation:  # superseded while queued for this thread
            return
        self.applied_generation = out.generation
        if out.plan is None:
            self.message.text = html.escape(out.error or "")
            self.status.text = f"request {out.generation} refused; the last feasible plan is shown"
            return
        p = out.plan
        self.plan = p
        self.message.text = ""
        self.edges.data.update(views.edge_columns(p))
        for src, cols in zip(self.bin_sources, self._binned(p)):
            src.data = cols
        self.nodes.data.update(views.node_columns(p))
        self.hubs.data = views.hub_columns(p.scenario, self.geo, p)
        self.flights.data = self._flight_cols(p)
        self.ood.data = self._ood_cols(p)
        self.point.data = {"x": [p.metrics.societal_latency_min], "y": [p.metrics.parcel_latency_min],
                           "gamma": [p.gamma]}
        self.metrics.text = views.metrics_html(p)
        self.warnings.text = self._warnings_html(p)
        self.downloads.text = self._downloads_html()
        self.status.text = self._status_text(out)

    def _apply_curve(self, c: Curve) -> None:
        for d in (False, True):
            pts = c.points.get(d, [])
            self.curve_src[d].data = {"gamma": [q[0] for q in pts], "x": [q[1] for q in pts], "y": [q[2] for q in pts]}
        self.tradeoff.title.text = ("trade-off over gamma: " + c.error) if c.error else \
            f"trade-off over gamma (0 to 1, {len(c.points.get(True, []))} points)"
