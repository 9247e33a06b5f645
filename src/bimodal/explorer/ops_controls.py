"""The page's controls of real operations (SPEC section 8): hubs chosen by clicking the map,
and each hub's truck and drone fleet.

Clicking a destination makes it a hub (it loses its demand: hubs have none); clicking a hub
(a star) makes it an ordinary node again; "the scenario's hubs" puts them back. A hub of the
scenario keeps its own limits and prices, a new one takes the first hub's
(:func:`.session.hubs_for`). The fleet controls, shown where the scenario's hubs have a
fleet limit, edit one hub at a time (chosen in ``fleet_hub``): its truck fleet T_h
(trucks/h) and drone fleet A_h (parcels/h), each with a "no limit" box.

Model names: ``hubs_help``, ``reset_hubs``, ``fleet_hub``, ``truck_fleet``, ``drone_fleet``,
``fleet_unlimited``.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..scenario import Scenario
from . import views

__all__ = ["OperationsControls"]


class OperationsControls:
    """Hub and fleet state of one page and its widgets.

    Parameters
    ----------
    sc
        The scenario the page was started on.
    changed
        Called (with the widget that changed) when the hubs or a fleet change: the page re-plans.
    """

    def __init__(self, sc: Scenario, changed: Callable[[object], None], *, width: int = 360) -> None:
        from bokeh.models import Button, CheckboxGroup, Div, Select, Slider

        self.sc, self._changed = sc, changed
        h = sc.ops.hubs
        self.base_nodes = [int(v) for v in h.node]
        self.nodes = list(self.base_nodes)
        # each node's (truck, drone) fleet once it has been a hub; a new hub starts at the first hub's
        self.fleets: dict[int, list[float]] = {int(v): [float(t), float(a)] for v, t, a in
                                               zip(h.node, h.truck_fleet_trucks_h, h.drone_fleet_parcels_h)}
        self.base_fleets = {k: list(v) for k, v in self.fleets.items()}
        self.widgets: list = []
        self._quiet = False
        self.clickable = sc.network.xy is not None
        if self.clickable:
            self.help = Div(text="", name="hubs_help", width=width)
            self.reset = Button(label="the scenario's hubs", name="reset_hubs", width=160, disabled=True)
            self.reset.on_click(self._reset)
            self.widgets += [self.help, self.reset]
        t_fin = h.truck_fleet_trucks_h[np.isfinite(h.truck_fleet_trucks_h)]
        a_fin = h.drone_fleet_parcels_h[np.isfinite(h.drone_fleet_parcels_h)]
        self.has_fleets = bool(t_fin.size or a_fin.size)
        if self.has_fleets:
            tmax = views.nice_ceiling(3.0 * float(t_fin.max()) if t_fin.size else 1000.0)
            amax = views.nice_ceiling(3.0 * float(a_fin.max()) if a_fin.size else 10000.0)
            self.hub_select = Select(title="fleet of hub", name="fleet_hub", width=width)
            self.truck = Slider(title="truck fleet of this hub (trucks/h)", start=0.0, end=tmax, step=tmax / 200,
                                value=0.0, name="truck_fleet", width=width)
            self.drone = Slider(title="drone fleet of this hub (parcels/h)", start=0.0, end=amax, step=amax / 200,
                                value=0.0, name="drone_fleet", width=width, format="0,0")
            self.unlimited = CheckboxGroup(labels=["no truck limit", "no drone limit"], active=[],
                                           name="fleet_unlimited", inline=True, width=width)
            self.hub_select.on_change("value", lambda _a, _o, _n: self._show_fleet())
            self.widgets += [self.hub_select, self.truck, self.drone, self.unlimited]
        self._refresh()

    # ------------------------------------------------------------------ wiring
    def watch(self, live: bool) -> None:
        """Re-plan on the fleet widgets (sliders while they move if ``live``, else on release)."""
        if not self.has_fleets:
            return
        for w in (self.truck, self.drone):
            w.on_change("value" if live else "value_throttled", lambda _a, _o, _n, w=w: self._fleet_moved(w))
        self.unlimited.on_change("active", lambda _a, _o, _n: self._fleet_moved(self.unlimited))

    def attach_taps(self, fig, node_renderer, hub_renderer) -> None:
        """A tap tool on the destinations (add a hub) and the hubs (remove one)."""
        if not self.clickable:
            return
        from bokeh.models import TapTool

        fig.add_tools(TapTool(renderers=[node_renderer, hub_renderer]))
        for r in (node_renderer, hub_renderer):
            r.nonselection_glyph = None    # a click toggles a hub; it does not grey the others out
            r.selection_glyph = None
        self._node_src, self._hub_src = node_renderer.data_source, hub_renderer.data_source
        self._node_src.selected.on_change("indices", lambda _a, _o, new: self._tapped(self._node_src, new, True))
        self._hub_src.selected.on_change("indices", lambda _a, _o, new: self._tapped(self._hub_src, new, False))

    # ------------------------------------------------------------------ state
    def fields(self) -> dict:
        """The Settings fields: None where they are the scenario's."""
        out: dict = {"hubs": None, "truck_fleet_trucks_h": None, "drone_fleet_parcels_h": None}
        if self.nodes != self.base_nodes:
            out["hubs"] = tuple(self.nodes)
        fl = [self.fleets.get(v, self.fleets[self.base_nodes[0]]) for v in self.nodes]
        base = [self.base_fleets.get(v, self.base_fleets[self.base_nodes[0]]) for v in self.nodes]
        if self.nodes != self.base_nodes or [f[0] for f in fl] != [b[0] for b in base]:
            out["truck_fleet_trucks_h"] = tuple(f[0] for f in fl)
        if self.nodes != self.base_nodes or [f[1] for f in fl] != [b[1] for b in base]:
            out["drone_fleet_parcels_h"] = tuple(f[1] for f in fl)
        return out

    def toggle(self, node: int) -> None:
        """Make node index ``node`` a hub, or an ordinary node if it is one; re-plan."""
        node = int(node)
        if node in self.nodes:
            self.nodes.remove(node)
        else:
            self.nodes.append(node)
            self.fleets.setdefault(node, list(self.fleets[self.base_nodes[0]]))
        self._refresh()
        self._changed(self.reset if self.clickable else None)

    def _tapped(self, src, indices, add: bool) -> None:
        if not indices:
            return
        i = int(src.data["i"][indices[0]])
        src.selected.indices = []
        if add == (i in self.nodes):   # a stale click (the source was redrawn meanwhile)
            return
        self.toggle(i)

    def _reset(self) -> None:
        self.nodes = list(self.base_nodes)
        self.fleets = {k: list(v) for k, v in self.base_fleets.items()}
        self._refresh()
        self._changed(self.reset)

    def _fleet_moved(self, widget) -> None:
        if self._quiet or not self.hub_select.value or int(self.hub_select.value) not in self.nodes:
            return
        node = int(self.hub_select.value)
        t = float("inf") if 0 in self.unlimited.active else float(self.truck.value)
        a = float("inf") if 1 in self.unlimited.active else float(self.drone.value)
        self.fleets[node] = [t, a]
        self.truck.disabled, self.drone.disabled = 0 in self.unlimited.active, 1 in self.unlimited.active
        self._changed(widget)

    def _show_fleet(self) -> None:
        """Put the chosen hub's fleets into the sliders (without re-planning)."""
        if not self.has_fleets or not self.hub_select.value or int(self.hub_select.value) not in self.nodes:
            return
        t, a = self.fleets[int(self.hub_select.value)]
        self._quiet = True
        try:
            self.unlimited.active = [k for k, v in enumerate((t, a)) if not np.isfinite(v)]
            if np.isfinite(t):
                self.truck.value = min(t, self.truck.end)
            if np.isfinite(a):
                self.drone.value = min(a, self.drone.end)
            self.truck.disabled, self.drone.disabled = not np.isfinite(t), not np.isfinite(a)
        finally:
            self._quiet = False

    def _refresh(self) -> None:
        ids = self.sc.network.node_ids
        if self.clickable:
            self.help.text = (f"<b>hubs</b> ({len(self.nodes)}: {', '.join(str(int(ids[v])) for v in self.nodes)}): "
                              "click a node on the map to make it a hub, a hub (star) to remove it")
            self.reset.disabled = self.nodes == self.base_nodes and all(
                self.fleets[v] == self.base_fleets[v] for v in self.nodes)
        if self.has_fleets:
            opts = [(str(v), f"hub {int(ids[v])}") for v in self.nodes]
            self._quiet = True
            try:
                self.hub_select.options = opts
                if self.hub_select.value not in [o[0] for o in opts]:
                    self.hub_select.value = opts[0][0] if opts else ""
            finally:
                self._quiet = False
            self._show_fleet()
