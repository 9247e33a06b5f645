"""The point cache: corrupt or foreign records are reported, never used; bad arguments; missing SUMO."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from bimodal.calibration import calibrate
from bimodal.calibration import road as road_mod
from bimodal.calibration import runner
from bimodal.calibration.road import default_setup
from bimodal.calibration.sweep import PointCache, SweepPoint, make_grid
from bimodal.errors import CalibrationCacheError, InputError, SumoError

POINT = {"ratio": 0.01, "total_flow_veh_h": 500.0, "seed": 0, "n_scheduled": 480, "latency_s": 41.0,
         "teleports": 0, "collisions": 0}


@pytest.fixture
def cache(tmp_path):
    return PointCache(tmp_path, {"two-lane": "a" * 64})


def test_record_roundtrip(cache):
    p = SweepPoint("two-lane", 0.01, 500.0, 0)
    assert cache.read(p) is None
    cache.write(p, POINT)
    assert cache.read(p) == POINT
    assert not list(cache.path(p).parent.glob("*.tmp"))


@pytest.mark.parametrize(
    "damage, match",
    [
        (lambda path: path.write_text(path.read_text()[:40]), "corrupt"),
        (lambda path: path.write_bytes(b"\xff\xfe\x00garbage"), "corrupt"),
        (lambda path: path.write_text(json.dumps({"hello": 1})), "not a calibration point record"),
        (lambda path: _edit(path, lambda d: d["point"].__setitem__("latency_s", 12.0)), "checksum"),
        (lambda path: _edit(path, lambda d: d.__setitem__("config_hash", "b" * 64)), "foreign"),
        (lambda path: _edit(path, lambda d: d.__setitem__("key", "r0.5_f10_s0")), "is for point"),
    ],
)
def test_damaged_record_is_reported(cache, damage, match):
    p = SweepPoint("two-lane", 0.01, 500.0, 0)
    cache.write(p, POINT)
    damage(cache.path(p))
    with pytest.raises(CalibrationCacheError, match=match) as info:
        cache.read(p)
    assert str(cache.path(p)) in str(info.value)


def _edit(path, fn):
    d = json.loads(path.read_text())
    fn(d)
    path.write_text(json.dumps(d))


def test_foreign_setup_changes_config_hash():
    a = default_setup("two-lane")
    b = default_setup("two-lane", road_mod.SimSettings(stop_duration_s=30.0))
    assert a.config_hash() != b.config_hash()
    assert a.config_hash() == default_setup("two-lane").config_hash()


@pytest.mark.sumo
def test_calibrate_reports_corrupt_and_foreign_records(tmp_path):
    kw = dict(road="two-lane", grid="quick", ratios=1, flow_step_veh_h=1500.0, workers=1, cache_dir=tmp_path, progress=False)
    res = calibrate(**kw)
    assert res.n_computed == 3
    files = sorted((tmp_path / "points" / "two-lane").glob("*.json"))
    assert len(files) == 3
    # foreign: a record written by a sweep with another set-up
    d = json.loads(files[0].read_text())
    d["config_hash"] = "0" * 64
    files[0].write_text(json.dumps(d))
    with pytest.raises(CalibrationCacheError, match="foreign"):
        calibrate(**kw)
    files[0].write_text("{ truncated")
    with pytest.raises(CalibrationCacheError, match="corrupt"):
        calibrate(**kw)
    files[0].unlink()
    res2 = calibrate(**kw)
    assert (res2.n_computed, res2.n_cached) == (1, 2)
    assert res2.points == res.points or [p["latency_s"] for p in res2.points["two-lane"]] == [
        p["latency_s"] for p in res.points["two-lane"]
    ]


@pytest.mark.parametrize(
    "kw, parameter",
    [
        ({"road": "four-lane"}, "road"),
        ({"grid": "huge"}, "grid"),
        ({"ratios": 0}, "ratios"),
        ({"ratios": True}, "ratios"),
        ({"flow_step_veh_h": float("nan")}, "flow_step_veh_h"),
        ({"flow_step_veh_h": -5.0}, "flow_step_veh_h"),
        ({"workers": 0}, "workers"),
        ({"workers": True}, "workers"),
        ({"seed": -1}, "seed"),
        ({"early_stop": "yes"}, "early_stop"),
        ({"latency_multiple": 1.0}, "latency_multiple"),
        ({"pieces": 0}, "pieces"),
    ],
)
def test_bad_arguments(tmp_path, kw, parameter, monkeypatch):
    """Refused before anything runs, the message naming the Python parameter (never a CLI flag)."""
    monkeypatch.setattr(runner, "_run_sweep", _no_sweep)
    with pytest.raises(InputError) as info:
        calibrate(**{"cache_dir": tmp_path, "progress": False, **kw})
    assert info.value.parameter == parameter
    assert str(info.value).startswith(f"{parameter}: ") and "--" not in str(info.value)
    assert not list(tmp_path.iterdir())


def _no_sweep(*args, **kwargs):
    raise AssertionError("the sweep started before the arguments were checked")


def _bad_targets(tmp_path):
    """(keyword arguments, parameter at fault, text of the message) for targets that cannot be written."""
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    folder = tmp_path / "a_folder"
    folder.mkdir()
    foreign = tmp_path / "figures_and_notes"
    foreign.mkdir()
    (foreign / "sumo_3d_two-lane.png").write_bytes(b"png")
    (foreign / "notes.txt").write_text("mine")
    cache_with_file = tmp_path / "cache_with_file"
    (cache_with_file / "points").mkdir(parents=True)
    (cache_with_file / "points" / "two-lane").write_text("x")
    link = tmp_path / "link"
    link.symlink_to(folder)
    return [
        ({"out": folder}, "out", "is a folder; expected the path of a file"),
        ({"out": a_file / "m.json"}, "out", "a_file exists and is not a folder"),
        ({"out": "/proc/bimodal-x/m.json"}, "out", "cannot create /proc/bimodal-x"),
        ({"out": "/proc/bimodal-x"}, "out", "cannot write into /proc"),
        ({"plots_dir": a_file}, "plots_dir", "exists and is not a folder"),
        ({"plots_dir": a_file / "figs"}, "plots_dir", "a_file is not a folder"),
        ({"plots_dir": "/proc/bimodal-x/figs"}, "plots_dir", "cannot create /proc/bimodal-x/figs"),
        ({"plots_dir": foreign}, "plots_dir", "holds 'notes.txt', which is not a calibration figure"),
        ({"plots_dir": link}, "plots_dir", "is a symbolic link"),
        ({"plots_dir": folder, "out": folder / "m.json"}, "out", "lies inside plots_dir"),
        ({"plots_dir": tmp_path / "new", "cache_dir": tmp_path / "new" / "cache"}, "cache_dir", "lies inside plots_dir"),
        ({"cache_dir": a_file}, "cache_dir", "a_file exists and is not a folder"),
        ({"cache_dir": a_file / "cache"}, "cache_dir", "a_file is not a folder"),
        ({"cache_dir": "/proc/bimodal-x"}, "cache_dir", "cannot create /proc/bimodal-x"),
        ({"cache_dir": cache_with_file}, "cache_dir", "two-lane exists and is not a folder"),
    ]


def test_unwritable_targets_are_refused_before_simulating(tmp_path, monkeypatch):
    monkeypatch.setattr(runner, "_run_sweep", _no_sweep)
    cases = _bad_targets(tmp_path)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    for kw, parameter, text in cases:
        kw = {"cache_dir": tmp_path / "cache", **kw}
        with pytest.raises(InputError) as info:
            calibrate(road="two-lane", grid="quick", progress=False, **kw)
        msg = str(info.value)
        assert info.value.parameter == parameter, (kw, msg)
        assert msg.startswith(f"{parameter}: ") and text in msg and "\n" not in msg, (kw, msg)
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before  # nothing made, no probe left


def test_cli_refuses_unwritable_targets_in_one_line_before_simulating(tmp_path, monkeypatch, capsys):
    from bimodal.cli import main

    monkeypatch.setattr(runner, "_run_sweep", _no_sweep)
    flags = {"out": "--out", "plots_dir": "--plots", "cache_dir": "--cache"}
    for kw, parameter, text in _bad_targets(tmp_path):
        kw = {"cache_dir": tmp_path / "cache", **kw}
        args = ["calibrate", "--road", "two-lane", "--grid", "quick", "--no-progress"]
        for k, v in kw.items():
            args += [flags[k], str(v)]
        assert main(args) == 2, args
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"error: {flags[parameter]}: "), (args, err)
        assert "Traceback" not in err and text.replace("plots_dir", "--plots") in lines[0], (args, err)
    for args, flag in ((["--seed", "-1"], "--seed"), (["--workers", "0"], "--workers"),
                       (["--ratios", "0"], "--ratios"), (["--flow-step", "-1"], "--flow-step")):
        assert main(["calibrate", "--cache", str(tmp_path / "cache"), "--no-progress", *args]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"error: {flag}: expected") and "\n" not in err, err


def test_plots_dir_is_replaced_as_a_whole(tmp_path, monkeypatch):
    """A previous figures folder is replaced by this run's figures only; no staging debris is left."""
    from bimodal.calibration import plots as plots_mod

    plots = tmp_path / "figs"
    plots.mkdir()
    (plots / "sumo_3d_three-lane.png").write_bytes(b"old")  # a previous --road all run
    (plots / ".residuals_two-lane.png.tmp-999999999-0123abcd").write_bytes(b"")  # a killed run's leftover
    drawn = []

    def fake_plot_all(fits, by_class, folder):
        for name in ("sumo_latency_two-lane.png", "sumo_3d_two-lane.png", "residuals_two-lane.png"):
            (Path(folder) / name).write_bytes(b"new")
            drawn.append(Path(folder) / name)
        return drawn

    monkeypatch.setattr(plots_mod, "plot_all", fake_plot_all)
    doc_model, figures = runner._write_outputs(_model_doc(), {}, {}, None, plots)
    assert sorted(p.name for p in plots.iterdir()) == ["residuals_two-lane.png", "sumo_3d_two-lane.png",
                                                       "sumo_latency_two-lane.png"]
    assert [p.parent for p in figures] == [plots] * 3 and all(p.read_bytes() == b"new" for p in figures)
    assert [p.name for p in tmp_path.iterdir()] == ["figs"]  # no staging or moved-aside folder


def _model_doc():
    from conftest import test_model

    return test_model().to_dict()


def test_missing_sumo_gives_install_command(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "sumo", None)  # import sumo -> ImportError
    with pytest.raises(SumoError, match=r"pip install 'bimodal\[sumo\]'"):
        road_mod.netconvert_binary()
    monkeypatch.setitem(sys.modules, "libsumo", None)
    monkeypatch.setitem(sys.modules, "traci", None)
    with pytest.raises(SumoError, match="pip install eclipse-sumo libsumo"):
        road_mod._sim_api()
    with pytest.raises(SumoError, match="pip install"):
        calibrate(road="two-lane", grid="quick", ratios=1, flow_step_veh_h=3000.0, workers=1,
                  cache_dir=tmp_path, progress=False)


def test_grid_definitions():
    d, p = make_grid("default"), make_grid("paper")
    for g in (d, p):
        r = g.ratios()
        assert len(r) >= 10 and r.min() == pytest.approx(0.001) and r.max() == pytest.approx(0.1)
        assert max(g.flow_step_veh_h.values()) <= 50
    assert d.flows("two-lane")[:3].tolist() == [10.0, 50.0, 100.0]
    assert d.flows("two-lane")[-1] == 3000.0 and d.flows("three-lane")[-1] == 5000.0
    assert p.flows("two-lane").tolist() == [10.0 * k for k in range(1, 301)]
    assert len(make_grid("quick", ratios=7).ratios()) == 7
    assert make_grid("paper", flow_step_veh_h=250).flows("two-lane")[:2].tolist() == [10.0, 250.0]
