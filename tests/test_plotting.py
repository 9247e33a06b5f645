"""Plotting: figures a reader can read, drawn from the slim Plan interface only.

Every plan handed to a plotting function here is wrapped in :class:`SlimPlan`, which lets
through exactly the attributes the Plan keeps (``scenario``, ``latency_model``, ``gamma``,
``drones``, ``x_veh_h``, ``y_trucks_h``, ``metrics``, ``path_flows``, ``truck_parcels_h``,
``drone_parcels_h``, ``latency_h``, ``free_latency_h``, ``latency_increase_pct``,
``out_of_domain_edges()``): a figure that reaches for anything else (``plan.problem``)
fails its test.
"""

from __future__ import annotations

import dataclasses
import itertools
import subprocess
import sys

import numpy as np
import pytest
from matplotlib.cm import ScalarMappable
from matplotlib.collections import LineCollection, PathCollection
from matplotlib.figure import Figure
from matplotlib.text import Text

import bimodal
from bimodal import plotting
from bimodal.latency import default_latency_model
from bimodal.scenario import load_scenario

from conftest import small_scenario, test_model, unit_model

SLIM_PLAN_ATTRIBUTES = frozenset({
    "scenario", "latency_model", "gamma", "drones", "x_veh_h", "y_trucks_h", "metrics", "path_flows",
    "truck_parcels_h", "drone_parcels_h", "latency_h", "free_latency_h", "latency_increase_pct",
    "out_of_domain_edges",
})


class SlimPlan:
    """A solved plan seen through the attributes the slimmed Plan keeps; any other raises."""

    def __init__(self, plan):
        object.__setattr__(self, "_plan", plan)

    def __getattr__(self, name):
        if name not in SLIM_PLAN_ATTRIBUTES:
            raise AttributeError(f"plotting read Plan.{name}, which the slimmed Plan does not have")
        p = object.__getattribute__(self, "_plan")
        if name == "latency_model" and not hasattr(p, "latency_model"):
            return p.problem.latency_model
        return getattr(p, name)


def solve(scenario, model, *, gamma, drones):
    return SlimPlan(bimodal.plan(scenario, model, gamma=gamma, drones=drones))


# ------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def model():
    return default_latency_model()


@pytest.fixture(scope="module")
def sioux(networks_dir):
    return load_scenario("sioux-falls", data_dir=networks_dir)


@pytest.fixture(scope="module")
def sioux_plans(sioux, model):
    return {d: solve(sioux, model, gamma=0.5, drones=d) for d in (False, True)}


def _diamond(**kw):
    """Hub 0 with roads to 1 and 2 and on to 3, laid out as a diamond (km coordinates).

    Node 1 is 0.2 h from the hub by air, nodes 2 and 3 are 3 and 4 h: with drones, the
    plans fly to node 1 and drive to the others."""
    sc = small_scenario([(0, 1), (0, 2), (1, 3), (2, 3), (1, 2)], n_nodes=4, demand=[0, 10, 20, 30],
                        f0=[5, 5, 5, 5, 5], drone_km=[0, 0.2, 3, 4], m=5, **kw)
    xy = np.array([[0.0, 0.0], [1.0, 1.0], [1.0, -1.0], [2.0, 0.0]])
    return sc.replace(network=dataclasses.replace(sc.network, xy=xy))


@pytest.fixture(scope="module")
def tiny():
    return _diamond()


@pytest.fixture(scope="module")
def tiny_plans(tiny):
    w = unit_model((1.0, 0.1, 0.01))
    return [solve(tiny, w, gamma=g, drones=d) for g in (0.0, 0.5, 1.0) for d in (False, True)]


# ------------------------------------------------------------------------------ helpers
def _colorbar(ax, label):
    """The colour bar of ``ax``'s figure whose label is ``label``."""
    bars = [a.colorbar for a in ax.figure.findobj(lambda a: isinstance(a, ScalarMappable) and a.colorbar is not None)]
    found = [b for b in bars if b.ax.get_ylabel() == label]
    assert len(found) == 1, [b.ax.get_ylabel() for b in bars]
    return found[0]


def _draw(fig):
    fig.canvas.draw()
    return fig.canvas.get_renderer()


def _tick_labels(cb):
    return [t.get_text() for t in cb.ax.get_yticklabels() if t.get_text()]


def _node_labels(ax):
    return [t for t in ax.texts if t.get_gid() == "node-label"]


def _text_box(t, renderer):
    """The window extent of a label's text (an annotation's own extent includes its leader line)."""
    return Text.get_window_extent(t, renderer)


def _line_widths(ax):
    return np.concatenate([np.asarray(c.get_linewidths(), float) for c in ax.collections
                           if isinstance(c, LineCollection) and len(c.get_segments())])


def _marker_sizes(ax):
    return np.concatenate([np.asarray(c.get_sizes(), float) for c in ax.collections
                           if isinstance(c, PathCollection) and len(c.get_offsets())])


# ------------------------------------------------------------------------------ one-way imports
def test_plotting_and_report_do_not_import_the_plan_layer():
    code = ("import sys, bimodal.plotting, bimodal.report; "
            "bad = sorted(m for m in ('bimodal.results', 'bimodal.planner', 'bimodal.problem') if m in sys.modules); "
            "print(','.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


# ------------------------------------------------------------------------------ reader checks
def test_share_scale_is_fixed_0_1_for_a_plan_without_drones(sioux_plans):
    plan = sioux_plans[False]
    share = plan.truck_parcels_h[plan.scenario.destinations] / plan.scenario.demand_parcels_h[plan.scenario.destinations]
    assert np.allclose(share, 1.0)  # the case that autoscaled to "1e-14+1"
    ax = plotting.plot_plan(plan)
    _draw(ax.figure)
    cb = _colorbar(ax, "share delivered by truck")
    assert (cb.norm.vmin, cb.norm.vmax) == (0.0, 1.0)
    labels = _tick_labels(cb)
    values = [float(t) for t in labels]  # plain numbers, no "1e-14" and no offset
    assert values[0] == 0.0 and values[-1] == 1.0 and len(values) >= 3
    assert all(0.0 <= v <= 1.0 for v in values)
    assert cb.ax.yaxis.get_offset_text().get_text() == ""
    # every destination is drawn in the colour of share 1, not spread over the colour map by round-off
    pts = cb.mappable
    colours = np.unique(np.round(pts.get_facecolors(), 6), axis=0)
    np.testing.assert_allclose(colours, [pts.cmap(1.0)], atol=1e-6)


def test_share_scale_of_a_plan_with_drones_and_of_the_grid(sioux_plans):
    ax = plotting.plot_plan(sioux_plans[True])
    _draw(ax.figure)
    cb = _colorbar(ax, "share delivered by truck")
    assert (cb.norm.vmin, cb.norm.vmax) == (0.0, 1.0)
    assert [float(t) for t in _tick_labels(cb)] == list(plotting.SHARE_TICKS)
    fig = plotting.plot_plan_grid([sioux_plans[False], sioux_plans[True]])
    _draw(fig)
    cb = _colorbar(fig.axes[0], "share of the node's demand delivered by truck")
    assert (cb.norm.vmin, cb.norm.vmax) == (0.0, 1.0)
    assert [float(t) for t in _tick_labels(cb)] == list(plotting.SHARE_TICKS)


def test_truck_flow_scale_of_a_plan_without_trucks(tiny):
    # drones fly at no latency (distance 0 would do; here a very fast drone): gamma = 1 sends all by air
    sc = tiny.replace(drone_speed_km_h=1e6)
    plan = solve(sc, unit_model((1.0, 0.1, 0.01)), gamma=1.0, drones=True)
    assert np.allclose(plan.x_veh_h, 0.0, atol=1e-6)
    ax = plotting.plot_plan(plan)
    _draw(ax.figure)
    cb = _colorbar(ax, "truck flow (veh/h)")
    assert cb.norm.vmin == 0.0 and cb.norm.vmax > 0.0
    assert all(float(t.replace("\u2212", "-")) >= 0.0 for t in _tick_labels(cb))
    share = _colorbar(ax, "share delivered by truck")
    assert [float(t) for t in _tick_labels(share)] == list(plotting.SHARE_TICKS)


def test_figure_grows_with_the_network_and_lines_thin_out(sioux_plans, networks_dir, model):
    chicago = load_scenario("chicago-regional", data_dir=networks_dir)
    assert chicago.network.n_edges > 39_000
    big = plotting.plot_plan(solve(chicago, model, gamma=0.5, drones=True))
    small = plotting.plot_plan(sioux_plans[True])
    wb, hb = big.figure.get_size_inches()
    ws, hs = small.figure.get_size_inches()
    assert wb > ws and hb > hs
    assert max(wb, hb) <= 22.0 and min(ws, hs) >= 6.0
    flow_b = _colorbar(big, "truck flow (veh/h)").mappable.get_linewidths()
    flow_s = _colorbar(small, "truck flow (veh/h)").mappable.get_linewidths()
    assert np.max(flow_b) < np.min(flow_s)
    assert np.median(_line_widths(big)) < 0.5 * np.median(_line_widths(small))
    assert _marker_sizes(big).max() < _marker_sizes(small).min()
    # no per-node labels on 12,982 nodes; Sioux Falls has one per node
    assert _node_labels(big) == [] and len(big.texts) == 0
    assert len(_node_labels(small)) == 24
    # the style behind it
    sb, ss = plotting.network_style(chicago.network), plotting.network_style(sioux_plans[True].scenario.network)
    assert sb.line_scale < ss.line_scale == 1.0
    assert not sb.label_nodes and ss.label_nodes and ss.annotate_nodes


@pytest.mark.parametrize("drones", [False, True])
def test_sioux_falls_node_labels_do_not_overlap(sioux_plans, drones):
    plan = sioux_plans[drones]
    ax = plotting.plot_plan(plan)
    renderer = _draw(ax.figure)
    labels = _node_labels(ax)
    net = plan.scenario.network
    assert len(labels) == net.n_nodes
    boxes = [_text_box(t, renderer) for t in labels]
    for (i, a), (j, b) in itertools.combinations(enumerate(boxes), 2):
        assert not a.overlaps(b), f"labels {labels[i].get_text()!r} and {labels[j].get_text()!r} overlap"
    # each label sits at its own node and names it; the drone annotations are the nodes served by air
    for t in labels:
        node = int(t.get_text().split()[0])
        np.testing.assert_allclose(t.xy, net.xy[net.index_of(node)])
    flown = {int(net.node_ids[v]) for v in np.flatnonzero(plan.drone_parcels_h > 0.5)}
    assert {int(t.get_text().split()[0]) for t in labels if "drone" in t.get_text()} == flown
    assert bool(flown) == drones
    # and no label covers another node's marker
    pt = ax.figure.dpi / 72.0
    px = ax.transData.transform(net.xy)
    r = 0.5 * np.sqrt(plotting.network_style(net).node_size) * pt  # marker radius, pixels
    for t, box in zip(labels, boxes):
        own = net.index_of(int(t.get_text().split()[0]))
        for v in range(net.n_nodes):
            if v != own:
                gap = np.hypot(max(box.x0 - px[v, 0], 0.0, px[v, 0] - box.x1),
                               max(box.y0 - px[v, 1], 0.0, px[v, 1] - box.y1))
                assert gap >= r, f"label {t.get_text()!r} covers node {int(net.node_ids[v])}"


def test_labels_of_a_tiny_plan_do_not_overlap_edge_labels(tiny_plans):
    plan = tiny_plans[3]  # gamma 0.5, with drones
    ax = plotting.plot_plan(plan)
    renderer = _draw(ax.figure)
    texts = [t for t in ax.texts if t.get_gid() in ("node-label", "edge-label")]
    edge_labels = [t for t in texts if t.get_gid() == "edge-label"]
    assert len(edge_labels) == int((plan.x_veh_h > 1e-6).sum()) > 0
    boxes = [_text_box(t, renderer) for t in texts]
    for a, b in itertools.combinations(boxes, 2):
        assert not a.overlaps(b)


# ------------------------------------------------------------------------------ every public function
def test_plot_network_without_values(tiny):
    ax = plotting.plot_network(tiny, title="tiny")
    assert isinstance(ax.figure, Figure)
    lines = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(lines) == 1 and len(lines[0].get_segments()) == tiny.network.n_edges
    assert ax.get_title() == "tiny"
    assert ax.get_legend() is not None and "hub (node 0)" in [t.get_text() for t in ax.get_legend().get_texts()]


def test_plot_network_constant_values_get_an_honest_scale(tiny):
    ax = plotting.plot_network(tiny, edge_values=np.full(5, 7.0), edge_label="e", node_values=np.full(4, 1.0),
                               node_label="n")
    _draw(ax.figure)
    for label, value in (("e", 7.0), ("n", 1.0)):
        cb = _colorbar(ax, label)
        assert cb.norm.vmin < value < cb.norm.vmax
        assert cb.ax.yaxis.get_offset_text().get_text() == ""
        [float(t.replace("\u2212", "-")) for t in _tick_labels(cb)]


def test_plot_plan_artists(tiny_plans):
    plan = tiny_plans[3]
    ax = plotting.plot_plan(plan)
    fig = ax.figure
    assert isinstance(fig, Figure)
    flow = _colorbar(ax, "truck flow (veh/h)")
    np.testing.assert_allclose(np.sort(flow.mappable.get_array()), np.sort(plan.x_veh_h[plan.x_veh_h > 1e-9]),
                               rtol=1e-9, atol=1e-9)
    assert flow.norm.vmin == 0.0 and flow.norm.vmax == pytest.approx(plan.x_veh_h.max())
    assert "gamma = 1/2" in ax.get_title() and "drones on" in ax.get_title()
    assert len(_node_labels(ax)) == 4


def test_plot_plan_marks_edges_outside_the_fit_domain(sioux, model):
    # extrapolating, the plan at gamma 1/2 without drones puts two edges outside the domain
    plan = solve(sioux, model.with_fit_domain("extrapolate"), gamma=0.5, drones=False)
    ood = plan.out_of_domain_edges()
    assert ood.size > 0
    ax = plotting.plot_plan(plan)
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert f"outside the latency fit's domain ({ood.size} edges)" in texts
    red = [c for c in ax.collections if isinstance(c, LineCollection)
           and len(c.get_segments()) == ood.size and np.allclose(c.get_colors()[0][:3], (1.0, 0.0, 0.0))]
    assert len(red) == 1


def test_plot_plan_on_given_axes(tiny_plans):
    fig, axes = plotting.figure_grid(1, 2, figsize=(10, 4))
    ax = plotting.plot_plan(tiny_plans[0], axes[0, 0], title="left")
    assert ax is axes[0, 0] and ax.get_title() == "left"


def test_example_setup_and_solution(tiny, tiny_plans):
    fig = plotting.plot_example_setup(tiny)
    assert isinstance(fig, Figure) and len(fig.axes) == 2
    texts = [t.get_text() for a in fig.axes for t in a.texts]
    assert "5 veh/h" in texts and any("20 parcels/h" in t for t in texts)
    fig = plotting.plot_example_solution(tiny_plans[1])  # gamma 0, with drones
    texts = [t.get_text() for a in fig.axes for t in a.texts]
    assert sum(t.endswith("drones/h") for t in texts) == 3
    assert not any(t.startswith("-") for t in texts)  # no "-0 drones/h" from round-off
    assert "gamma = 0, with drones" in fig._suptitle.get_text()


def test_hub_network(tiny):
    fig = plotting.plot_hub_network(tiny)
    ax = fig.axes[0]
    assert {t.get_text() for t in ax.texts} == {"0", "1", "2", "3"}
    assert "4 nodes, 5 directed edges" in ax.get_title()


def test_latency_increase_and_grid(tiny_plans):
    fig, axes = plotting.figure_grid(1, 1)
    plan = tiny_plans[2]
    lc, pts = plotting.plot_latency_increase(plan, axes[0, 0])
    np.testing.assert_allclose(lc.get_array(), plan.latency_increase_pct)
    assert (pts.norm.vmin, pts.norm.vmax) == (0.0, 1.0)
    assert len(pts.get_offsets()) == 3
    fig = plotting.plot_plan_grid(tiny_plans[:3], title="grid")
    maps = [a for a in fig.axes if a.get_title()]
    assert len(maps) == 3 and fig._suptitle.get_text() == "grid"
    assert not fig.axes[3].axison  # the fourth panel of the 2 x 2 grid is blank


def test_tradeoff(tiny_plans):
    fig = plotting.plot_tradeoff(tiny_plans)
    ax = fig.axes[0]
    assert len(ax.lines) == 2
    assert [len(line.get_xdata()) for line in ax.lines] == [3, 3]
    assert "3 values from 0 to 1" in ax.get_title()
    assert {t.get_text() for t in ax.texts} >= {"gamma=0", "gamma=1"}


@pytest.mark.parametrize("kind", ["latency", "residuals"])
def test_calibration_points(kind):
    doc = {"w": [0.01, 1e-4, 1e-6],
           "fit": {"r2": 0.9, "residuals": {"ratio": [0.01, 0.01, 0.1, 0.1], "total_flow_veh_h": [100, 900, 100, 900],
                                             "residual_h": [1e-4, -1e-4, 2e-4, 0.0]}}}
    fig = plotting.plot_calibration_points("two-lane", doc, kind=kind)
    ax = fig.axes[0]
    assert len(ax.lines) == (4 if kind == "latency" else 3)  # dots (+ plane lines) per ratio (+ zero line)
    assert ax.get_legend().get_title().get_text() == "truck ratio"


def test_save_figure_and_exact_size(tiny, tmp_path):
    import matplotlib.image as mpimg

    ax = plotting.plot_network(tiny)
    out = plotting.save_figure(ax.figure, tmp_path / "a" / "net.png")
    img = mpimg.imread(out)
    assert img.shape[0] > 100 and img[..., :3].std() > 0.02
    fig, _ = plotting.figure_grid(1, 1, figsize=(3.0, 2.0))
    out = plotting.save_figure_exact(fig, tmp_path / "exact.png")
    assert plotting.figure_size_px(fig) == (300, 200)
    assert mpimg.imread(out).shape[:2] == (200, 300)


def test_new_figure_draws_off_screen():
    fig, ax = plotting.new_figure((4.0, 3.0))
    assert tuple(fig.get_size_inches()) == (4.0, 3.0)
    fig.canvas.draw()  # an Agg canvas: no display needed
    assert fig.canvas.get_renderer() is not None


def test_network_style_sizes(tiny, networks_dir):
    s = plotting.network_style(tiny.network)
    assert s.label_nodes and s.label_edges and s.annotate_nodes and s.all_nodes
    lo, hi = plotting.FIGURE_LONG_SIDE_IN
    assert max(s.map_inches) == lo and s.figsize[0] > s.map_inches[0] and s.figsize[1] > s.map_inches[1]
    line = small_scenario([(0, 1)], n_nodes=2, demand=[0, 1])  # all nodes on one line: no zero-height figure
    assert min(plotting.network_style(line.network).figsize) > 3.0
    sizes = [plotting.network_style(load_scenario(n, data_dir=networks_dir).network)
             for n in ("example", "sioux-falls", "anaheim", "chicago-sketch")]
    longs = [max(s.map_inches) for s in sizes]
    assert longs[0] == longs[1] == lo < longs[2] < longs[3] < hi  # 4, 24, 416, 933 nodes
    scales = [s.line_scale for s in sizes]
    assert scales[0] == scales[1] == 1.0 > scales[2] > scales[3]  # 5, 76, 914, 2,950 edges
    assert not sizes[2].label_nodes  # 416 nodes: no labels


def test_test_model_plans_also_plot(tiny):
    # two road classes of the test model: class widths differ
    net = tiny.network
    net2 = dataclasses.replace(net, class_names=("two-lane", "three-lane"), edge_class=np.array([1, 0, 0, 0, 0]))
    sc = tiny.replace(network=net2)
    ax = plotting.plot_plan(solve(sc, test_model(), gamma=0.5, drones=True))
    widths = _line_widths(ax)
    assert widths.max() > widths.min()


# ------------------------------------------------------------------------------ large networks, fast
@pytest.mark.parametrize("style", [{"colors": "0.6"}, {"colors": "red", "linestyles": (0, (2, 1.5)), "zorder": 1.5},
                                   {"cmap": "viridis"}])
def test_line_collection_is_matplotlibs(style):
    from matplotlib.path import Path

    rng = np.random.default_rng(3)
    segs = rng.random((50, 2, 2))
    widths = rng.random(50) + 0.2
    ours, ref = plotting._line_collection(segs, widths, **style), LineCollection(segs, linewidths=widths, **style)
    assert type(ours) is LineCollection and len(ours.get_paths()) == 50
    for a, b in zip(ours.get_paths(), ref.get_paths()):
        assert isinstance(a, Path)
        np.testing.assert_array_equal(a.vertices, b.vertices)
        assert (a.codes, a.should_simplify, a.simplify_threshold, a._interpolation_steps, a.readonly) == \
            (b.codes, b.should_simplify, b.simplify_threshold, b._interpolation_steps, b.readonly)
    np.testing.assert_array_equal(ours.get_linewidths(), ref.get_linewidths())
    assert ours.get_linestyles() == ref.get_linestyles() and ours.get_zorder() == ref.get_zorder()
    np.testing.assert_array_equal(ours.get_edgecolors(), ref.get_edgecolors())
    assert len(plotting._line_collection(np.zeros((0, 2, 2)), np.zeros(0)).get_paths()) == 0


def _matplotlib_collections(monkeypatch):
    """Draw with matplotlib's own LineCollection constructor, every collection in the data limits (as before)."""
    from matplotlib.axes import Axes

    monkeypatch.setattr(plotting, "_line_collection",
                        lambda segs, linewidths, **kw: LineCollection(segs, linewidths=linewidths, **kw))
    add = Axes.add_collection
    monkeypatch.setattr(Axes, "add_collection", lambda self, c, autolim=True: add(self, c, autolim=True))


def _png(fig) -> bytes:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    return buf.getvalue()


@pytest.mark.parametrize("name", ["sioux-falls", "sioux-falls-hubs"])
def test_plan_figures_are_the_pixels_of_plain_line_collections(name, networks_dir, model, monkeypatch):
    sc = load_scenario(name, data_dir=networks_dir)
    # the Plan itself: several hubs' drone flights are drawn from drone_flow_parcels_h
    plans = [bimodal.plan(sc, model, gamma=g, drones=True) for g in (0.0, 1.0)]

    def figures():
        return [_png(plotting.plot_plan(plans[1]).figure), _png(plotting.plot_network(sc).figure),
                _png(plotting.plot_plan_grid(plans))]

    ours = figures()
    with monkeypatch.context() as m:
        _matplotlib_collections(m)
        ref = figures()
    assert ours == ref


def test_a_plan_figure_draws_its_edges_as_a_few_collections(networks_dir, model):
    sc = load_scenario("sioux-falls", data_dir=networks_dir)
    plan = solve(sc, model.with_fit_domain("extrapolate"), gamma=0.5, drones=False)
    ax = plotting.plot_plan(plan)
    lines = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(lines) <= 3  # unused edges, used edges by flow, the edges outside the fit domain
    assert sum(len(c.get_paths()) for c in lines[:2]) == sc.network.n_edges
    assert len([c for c in ax.collections if isinstance(c, PathCollection)]) <= 3  # nodes, no-value nodes, hubs
