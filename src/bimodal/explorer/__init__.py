"""``bimodal explore``: the plan in the browser, re-planned live as the controls move.

A Bokeh server application (Bokeh ships its JavaScript; nothing is fetched from a CDN).
Layers, one way: :mod:`.worker` (a solver process that a newer change kills),
:mod:`.session` (settings -> plan through it, stale results dropped; no Bokeh),
:mod:`.views` (a plan as columns and text; no Bokeh), :mod:`.tiles` (the optional base
map), :mod:`.figures` (the map as Bokeh models), :mod:`.static` (the map as one offline
HTML file, for ``bimodal solve --out``), :mod:`.downloads` (the files of the current plan),
:mod:`.ops_controls` (hubs by clicking, fleets), :mod:`.app` (the page's models and
callbacks), :mod:`.server` (the server, the download route, the safety limits) and
:mod:`.folder` (``--root``: the files under a folder, nothing outside it).
"""

from .session import CURVE_GAMMAS, Curve, Outcome, PlanCache, PlanSession, Settings, scenario_for

__all__ = ["Settings", "Outcome", "Curve", "PlanSession", "PlanCache", "scenario_for", "CURVE_GAMMAS"]
