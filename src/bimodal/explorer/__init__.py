"""``bimodal explore``: the plan in the browser, re-planned live as the controls move.

A Bokeh server application (Bokeh ships its JavaScript; nothing is fetched from a CDN).
Layers, one way: :mod:`.session` (settings -> plan in a worker thread, stale results
dropped; no Bokeh), :mod:`.views` (a plan as columns and text; no Bokeh), :mod:`.downloads`
(the files of the current plan), :mod:`.app` (the page's Bokeh models and callbacks) and
:mod:`.server` (the server, the download route, the safety limits).
"""

from .session import CURVE_GAMMAS, Curve, Outcome, PlanCache, PlanSession, Settings, scenario_for

__all__ = ["Settings", "Outcome", "Curve", "PlanSession", "PlanCache", "scenario_for", "CURVE_GAMMAS"]
