"""validate end to end: the example with 2 seeds, resume, the cache's refusals, the report files, the CLI."""

from __future__ import annotations

import json

import pytest

from bimodal.cli import main
from bimodal.errors import InputError
from bimodal.validation import ValidationCacheError, validate
from val_scenarios import stable

pytestmark = pytest.mark.sumo

SHORT = dict(warmup_min=2.0, measure_min=5.0, drain_max_min=5.0)


@pytest.fixture(scope="module")
def example_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("val")
    res = validate("example", gammas=[0.5], drones=True, seeds=2, workers=2, cache_dir=base / "cache",
                   out=base / "out", progress=False, **SHORT)
    return base, res


def test_example_end_to_end(example_run):
    base, res = example_run
    assert res.n_simulated == 2 and res.n_cached == 0
    doc = res.document
    assert doc["schema"] == "bimodal.validation/1" and doc["settings"]["junctions"] == "links"
    (plan,) = doc["plans"]
    assert plan["n_seeds"] == 2 and [s["seed"] for s in plan["seeds"]] == [0, 1]
    assert plan["predicted"]["societal_min"] == pytest.approx(res.plans[0].metrics.societal_latency_min)
    for s in plan["seeds"]:
        h = s["health"]
        assert s["status"] == ("gridlocked" if h["gridlocked"] else "ok")
        if h["gridlocked"]:  # never averaged as a latency
            assert s["societal_min"] is None and s["parcel_min"] is None
        assert s["truck_stops"]["made"] == s["truck_stops"]["expected"] > 0
    assert len(plan["edges"]) == 5
    for name in ("validation.json", "edges.csv", "seeds.csv", "report.md", "scatter.png", "map_0.png"):
        assert (base / "out" / name).is_file()
    assert json.loads((base / "out" / "validation.json").read_text()) == doc
    assert "# Validation in SUMO" in (base / "out" / "report.md").read_text()


def test_resume_resimulates_only_the_missing_seed(example_run, tmp_path):
    base, res = example_run
    recs = sorted((base / "cache" / "validation").glob("*/seed-*.json"))
    assert [p.name for p in recs] == ["seed-0.json", "seed-1.json"]
    kept = recs[0].read_bytes()
    recs[1].unlink()
    again = validate("example", gammas=[0.5], drones=True, seeds=2, workers=2, cache_dir=base / "cache",
                     out=tmp_path / "out", progress=False, **SHORT)
    assert again.n_simulated == 1 and again.n_cached == 1
    assert recs[0].read_bytes() == kept and recs[1].is_file()
    assert stable(again.document) == stable(res.document)  # the resumed run equals the uninterrupted one


def test_cache_refuses_damaged_and_foreign_records(example_run, tmp_path):
    base, _ = example_run
    import shutil

    cache = tmp_path / "cache"
    shutil.copytree(base / "cache", cache)
    rec = sorted((cache / "validation").glob("*/seed-0.json"))[0]
    doc = json.loads(rec.read_text())
    doc["record"]["health"]["backlog_at_end"] += 1
    rec.write_text(json.dumps(doc))
    with pytest.raises(ValidationCacheError, match="checksum mismatch"):
        validate("example", gammas=[0.5], drones=True, seeds=1, cache_dir=cache, progress=False, **SHORT)
    doc["setup_hash"] = "0" * 64
    rec.write_text(json.dumps(doc))
    with pytest.raises(ValidationCacheError, match="foreign validation record"):
        validate("example", gammas=[0.5], drones=True, seeds=1, cache_dir=cache, progress=False, **SHORT)
    rec.write_text("{")
    with pytest.raises(ValidationCacheError, match="corrupt"):
        validate("example", gammas=[0.5], drones=True, seeds=1, cache_dir=cache, progress=False, **SHORT)


def test_cli_json_and_plan_file_from_the_cache(example_run, tmp_path, capsys):
    base, res = example_run
    flags = ["--seeds", "2", "--warmup-min", "2", "--measure-min", "5", "--drain-max-min", "5",
             "--cache", str(base / "cache"), "--no-progress"]
    assert main(["validate", "example", "--gamma", "0.5", "--drones", "--json", *flags]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert stable(doc)["plans"] == stable(res.document)["plans"]
    # the same plan written by solve and read back: the same set-up, served from the cache
    res.plans[0].write(tmp_path, stem="p")
    assert main(["validate", str(tmp_path / "p.json"), *flags]) == 0
    out = capsys.readouterr().out
    assert "0 seed(s) simulated, 2 from the cache" in out and "example gamma=0.5 drones" in out


@pytest.mark.parametrize("args,message", [
    (["example", "--seeds", "0"], "--seeds: expected an integer >= 1, got 0"),
    (["example", "--gamma", "1.5"], "--gamma is 1.5, expected a number in [0, 1]"),
    (["example", "--measure-min", "0"], "--measure-min: expected a number of minutes > 0"),
    (["example", "--warmup-min", "-1"], "--warmup-min: expected a number of minutes >= 0"),
    (["example", "--workers", "0"], "--workers: expected an integer >= 1"),
    (["example", "--junctions", "roundabouts"], "'roundabouts' is not one of"),
    (["p.json", "--gamma", "0.5"], "TARGET: --gamma, --drones/--no-drones and --latency-model make plans"),
    (["example", "p.json"], "TARGET: several targets must all be plan JSON files"),
    (["missing.json"], "missing.json: cannot read plan JSON"),
    (["no-such-scenario"], "no-such-scenario: no such scenario"),
])
def test_cli_bad_input_one_line(args, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc = main(["validate", *args, "--cache", str(tmp_path / "c"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert message in err and len(err.strip().splitlines()) == 1, err


def test_out_refused_before_simulating(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="out"):
        validate("example", seeds=1, cache_dir=tmp_path / "c", out=tmp_path / "file", progress=False, **SHORT)
    assert not (tmp_path / "c" / "validation").exists()
