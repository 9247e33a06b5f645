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
import time
from dataclasses import dataclass, field
from functools import partial

from ..latency import LatencyModel
from ..results import Plan
from ..scenario import Scenario
from . import figures, views
from .figures import EDGE_MODES, plan_map
from .ops_controls import OperationsControls
from .tiles import TileSpec
from .downloads import download_name, geojson_available
from .session import Curve, Outcome, PlanCache, PlanSession, Settings

__all__ = ["ExplorerApp", "SessionView"]

DRONE_COLOUR = figures.DRONE_COLOUR
#: At most this many pages (browser sessions, each with its solver process) at once.
MAX_SESSIONS = 16
#: How often the status shows a running solve's elapsed time.
PROGRESS_EVERY_MS = 500
#: Sliders re-plan while they move when a plan takes less than this (build + solve), else on release.
LIVE_SOLVE_S = 0.25

@dataclass
class ExplorerApp:
    """What one server serves: a scenario (and model) and its first settings; sessions share
    the plan cache and the download registry."""

    scenario: Scenario
    model: LatencyModel
    initial: Settings
    solver: str = "auto"   # the network solver where it was measured faster, Clarabel elsewhere
    time_limit_s: float = 30.0
    cache: PlanCache = field(default_factory=PlanCache)
    sessions: dict[str, "SessionView"] = field(default_factory=dict)
    curve: bool = True
    render: str = "canvas"
    first_plan: Plan | None = None   # the plan of ``initial``, solved once for every session
    isolate: bool = True             # solve in a process per session that a new change stops
    tiles: TileSpec | None = None    # the base map under the map (lon/lat networks)
    tiles_note: str = ""             # why there is no base map although one was asked for
    max_sessions: int = MAX_SESSIONS  # open pages served at once (each has a solver process)

    def new_session(self, **changes) -> PlanSession:
        kw = dict(solver=self.solver, time_limit_s=self.time_limit_s, cache=self.cache, curve=self.curve,
                  isolate=self.isolate)
        return PlanSession(self.scenario, self.model, **{**kw, **changes})

    def make_document(self, doc) -> "SessionView | None":
        """Bokeh's application function: build the page for a new browser session (with its
        own solver process); past :attr:`max_sessions` open pages, a page that says so."""
        if len(self.sessions) >= self.max_sessions:
            from bokeh.models import Div

            doc.add_root(Div(text=f"{len(self.sessions)} explorer pages are open, the most this server serves at "
                                  "once (each has its own solver process); close one and reload this page.",
                             name="message", width=600, styles={"color": "#b00020", "font-weight": "bold"}))
            doc.title = "bimodal explore: too many pages"
            return None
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
        from bokeh.models import (ColumnDataSource, Div, HoverTool,
                                  RadioButtonGroup, Slider, Toggle)
        from bokeh.plotting import figure

        self.app, self.doc = app, doc
        self.token = secrets.token_urlsafe(16)
        sc = app.scenario
        self.session = app.new_session()
        first = self.session.start(app.initial, app.first_plan)
        if first.plan is None:  # the server checked the first settings; this is a bug
            raise RuntimeError(first.error)
        p0 = first.plan
        self.plan = p0
        self.applied_generation = 0
        self._solving: tuple[Settings, float] | None = None   # the settings being solved, since when
        self._ticker = None
        self.kinds = [("plan.json", "JSON"), ("edges.csv", "CSV (edges)"), ("plan.png", "PNG")]
        if geojson_available(sc):
            self.kinds.append(("plan.geojson", "GeoJSON"))
        # ---------------------------------------------------------------- the map (figures.plan_map)
        self.mapfig = m = plan_map(p0, render=app.render, scenario=sc, tiles=app.tiles)
        self.geo, self.segs, self.edges = m.geo, m.segs, m.edges
        self.bin_sources, self.bin_renderers = m.bin_sources, m.bin_renderers
        self.nodes, self.hubs, self.flights, self.ood, self.edge_bar = m.nodes, m.hubs, m.flights, m.ood, m.edge_bar
        self.curve_src = {d: ColumnDataSource({"x": [], "y": [], "gamma": []}, name=f"curve_{int(d)}")
                          for d in (False, True)}
        self.point = ColumnDataSource({"x": [p0.metrics.societal_latency_min], "y": [p0.metrics.parcel_latency_min],
                                       "gamma": [p0.gamma]}, name="current_point")
        self.map = m.figure
        self.ops = OperationsControls(sc, self._changed_by)     # hubs by clicking, fleets
        self.ops.attach_taps(self.map, m.node_renderer, m.hub_renderer)
        self._last_control = None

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
        self.warnings = Div(text=views.warnings_html(p0), name="warnings", width=380)
        # small networks re-plan while a slider moves; large ones when it is released (a drag
        # would otherwise queue a solve of about a second behind every move)
        self.live = (p0.build_seconds + p0.solve_seconds) < LIVE_SOLVE_S
        for w in (self.gamma, self.budget, self.speed) + ((self.range,) if self.range is not None else ()):
            w.on_change("value" if self.live else "value_throttled", self._on(w))
        self.drones.on_change("active", self._on(self.drones))
        self.form.on_change("active", self._on(self.form))
        self.ops.watch(self.live)
        self.colour_by.on_change("active", self._recolour)

        style = Div(text="<style>.bimodal-metrics table{border-collapse:collapse;font-size:12px}"
                         ".bimodal-metrics td{padding:1px 6px}.bimodal-metrics td.v{text-align:right}</style>")
        when = "while a slider moves" if self.live else "when a slider is released"
        note = f"<br><span style='color:#555'>{html.escape(app.tiles_note)}</span>" if app.tiles_note else ""
        head = Div(text=f"<b>{html.escape(sc.title or sc.name)}</b><br><span style='color:#555'>re-plans {when}"
                        f"</span>{note}", width=380, name="header")
        sliders = [self.gamma, self.budget, self.speed] + ([self.range] if self.range is not None else [])
        controls = column(head, *sliders, row(self.drones, Div(text="", width=10)), *self.ops.widgets, self.form,
                          self.message, self.status, self.metrics, self.downloads, self.tradeoff, self.warnings,
                          self.colour_by, width=390)
        self.controls = controls
        doc.add_root(row(column(style, controls), column(self.map)))
        doc.title = f"bimodal explore: {sc.name}"

        s = self.session
        s.on_result = lambda out: self._later(self._apply, out)
        s.on_curve = lambda c: self._later(self._apply_curve, c)
        s.on_busy = lambda st: self._later(self._busy, st)
        if s.curve is not None:
            self._apply_curve(s.curve)

    # ------------------------------------------------------------------ helpers
    def _later(self, fn, arg) -> None:
        """Run ``fn(arg)`` on the document's thread (thread-safe; a closed session ignores it)."""
        try:
            self.doc.add_next_tick_callback(partial(fn, arg))
        except Exception:  # noqa: BLE001 - the session was destroyed meanwhile
            pass

    def settings(self) -> Settings:
        return Settings(gamma=self.gamma.value, drones=bool(self.drones.active), budget_usd_h=self.budget.value,
                        drone_speed_km_h=self.speed.value, formulation="link" if self.form.active == 0 else "path",
                        drone_range_km=None if self.range is None else self.range.value, **self.ops.fields())

    def _on(self, widget):
        """The change callback of ``widget``: re-plan, and remember it (the message goes next to it)."""
        return lambda _attr, _old, _new: self._changed_by(widget)

    def _changed_by(self, widget) -> None:
        self._last_control = widget
        self._changed(None, None, None)

    def _place_message(self) -> None:
        """Move the planner's message right under the control that was changed last."""
        kids = list(self.controls.children)
        w = self._last_control
        if w is None or w not in kids or self.message not in kids:
            return
        kids.remove(self.message)
        kids.insert(kids.index(w) + 1, self.message)
        if kids != list(self.controls.children):
            self.controls.children = kids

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

    # ------------------------------------------------------------------ callbacks (document thread)
    def _changed(self, _attr, _old, _new) -> None:
        if not self.drones.disabled:
            self.drones.label = "drones on" if self.drones.active else "drones off"
        g = self.session.request(self.settings())
        self.status.text = f"solving (request {g}) ..."

    def _busy(self, st: Settings) -> None:
        if self.session.generation > self.applied_generation:
            self._solving = (st, time.monotonic())
            self.status.text = f"solving gamma {st.gamma:g}, budget {st.budget_usd_h:,.0f} $/h ..."
            if self._ticker is None:  # the elapsed time while a solve takes long
                self._ticker = self.doc.add_periodic_callback(self._tick, PROGRESS_EVERY_MS)

    def _tick(self) -> None:
        if self._solving is None:
            return
        st, t0 = self._solving
        left = time.monotonic() - t0
        if left >= PROGRESS_EVERY_MS / 1e3:
            self.status.text = (f"solving\u2026 {left:.1f} s (gamma {st.gamma:g}, budget {st.budget_usd_h:,.0f} $/h; "
                                f"a new change stops it)")

    def _done(self) -> None:
        self._solving = None
        if self._ticker is not None:
            try:
                self.doc.remove_periodic_callback(self._ticker)
            except ValueError:  # already gone with the session
                pass
            self._ticker = None

    def _recolour(self, _attr, _old, new) -> None:
        self.mapfig.set_mode(EDGE_MODES[new], self.plan)

    def _apply(self, out: Outcome) -> None:
        if out.generation < self.session.generation:  # superseded while queued for this thread
            return
        self._done()
        self.applied_generation = out.generation
        if out.plan is None:
            self._place_message()
            self.message.text = html.escape(out.error or "")
            self.status.text = f"request {out.generation} refused; the last feasible plan is shown"
            return
        p = out.plan
        self.plan = p
        self.message.text = ""
        self.mapfig.show(p)
        self.point.data = {"x": [p.metrics.societal_latency_min], "y": [p.metrics.parcel_latency_min],
                           "gamma": [p.gamma]}
        self.metrics.text = views.metrics_html(p)
        self.warnings.text = views.warnings_html(p)
        self.downloads.text = self._downloads_html()
        self.status.text = self._status_text(out)

    def _apply_curve(self, c: Curve) -> None:
        for d in (False, True):
            pts = c.points.get(d, [])
            self.curve_src[d].data = {"gamma": [q[0] for q in pts], "x": [q[1] for q in pts], "y": [q[2] for q in pts]}
        self.tradeoff.title.text = ("trade-off over gamma: " + c.error) if c.error else \
            f"trade-off over gamma (0 to 1, {len(c.points.get(True, []))} points)"
