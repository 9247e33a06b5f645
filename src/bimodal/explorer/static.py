"""A plan as one self-contained, static HTML page: the explorer's map, offline, without a server.

``bimodal solve --out DIR`` writes ``<stem>.html`` next to each plan's JSON. The page is the
explorer's map (:func:`.figures.plan_map`: edges coloured by truck flow or by % latency
increase, switchable in the page, with the legend on a fixed scale; destinations, hubs,
drone flights, the edges outside the fit domain; hovers in units) beside the metrics and the
fit-domain warnings. Bokeh's JavaScript is inlined (``bokeh.resources.INLINE``): the file
opens from disk with no network connection.
"""

from __future__ import annotations

import html
from pathlib import Path

from ..fileio import atomic_write_text
from ..results import Plan
from . import views
from .figures import EDGE_MODES, plan_map

__all__ = ["plan_document", "plan_html", "write_plan_html", "html_available"]

_STYLE = ("<style>.bimodal-metrics table{border-collapse:collapse;font-size:12px}"
          ".bimodal-metrics td{padding:1px 6px}.bimodal-metrics td.v{text-align:right}</style>")

#: Switches the edge colours in the page: each step's line takes the chosen mode's columns.
#: The first mode's are the lines' own, kept aside on the first switch (written once, not twice).
_RECOLOUR_JS = """
const m = cb_obj.active;
for (let k = 0; k < targets.length; k++) {
  if (targets[k].bimodal_first === undefined) { targets[k].bimodal_first = targets[k].data; }
  targets[k].data = m === 0 ? targets[k].bimodal_first : alts[m - 1][k].data;
}
bar.color_mapper = mappers[m];
bar.title = titles[m];
"""


def html_available() -> bool:
    """Whether Bokeh (the extra ``explore``) is installed, which the page is made with."""
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return True


def plan_document(p: Plan):
    """The page's Bokeh layout (a ``row``) for plan ``p``: the map, the colour switch, the
    metrics and the warnings; the same model names as the live page (``map``, ``edges``,
    ``edges_bin_-1`` .., ``metrics``, ``warnings``, ``colour_by``)."""
    from bokeh.layouts import column, row
    from bokeh.models import ColumnDataSource, CustomJS, Div, RadioButtonGroup

    m = plan_map(p)
    # every colouring in the file, so that the switch needs no server; the first is the lines'
    # own data (m.bin_sources), not a second copy of it (a third of the page on large networks)
    alts = [[ColumnDataSource(c) for c in m.binned(p, mode)] for mode in EDGE_MODES[1:]]
    switch = RadioButtonGroup(labels=["colour: truck flow", "colour: % latency increase"], active=0,
                              name="colour_by", width=360)
    switch.js_on_change("active", CustomJS(args={
        "targets": m.bin_sources, "alts": alts, "bar": m.edge_bar, "mappers": [m.mappers[k] for k in EDGE_MODES],
        "titles": [m.mode_titles[k] for k in EDGE_MODES]}, code=_RECOLOUR_JS))
    sc = p.scenario
    head = Div(text=f"<b>{html.escape(sc.title or sc.name)}</b><br><span style='color:#555'>a static plan "
                    f"(bimodal solve --out); <code>bimodal explore</code> re-plans live</span>",
               width=380, name="header")
    side = column(Div(text=_STYLE), head, Div(text=views.metrics_html(p), name="metrics", width=380), switch,
                  Div(text=views.warnings_html(p), name="warnings", width=380), width=390)
    return row(side, m.figure)


def plan_html(p: Plan) -> str:
    """The page of ``p`` as one HTML string with Bokeh's JavaScript inlined (no CDN)."""
    from bokeh.embed import file_html
    from bokeh.resources import INLINE

    return file_html(plan_document(p), resources=INLINE, title=f"bimodal plan: {p.default_stem()}")


def write_plan_html(p: Plan, path: str | Path) -> Path:
    """Write :func:`plan_html` to ``path`` atomically (the old file or the new, never half)."""
    path = Path(path)
    atomic_write_text(path, plan_html(p))
    return path
