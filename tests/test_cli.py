"""The command line: tables, the --json document, one-line errors, the README's main job."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bimodal.cli import main

from conftest import REPO, test_model

BIN = Path(sys.executable).parent / "bimodal"


@pytest.fixture
def model_file(tmp_path) -> Path:
    p = tmp_path / "model.json"
    p.write_text(json.dumps(test_model().to_dict()))
    return p


def run(*args: str, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN), *args], capture_output=True, text=True, timeout=300, env=env)


def test_solve_prints_the_paper_layout(model_file):
    r = run("solve", "example", "--latency-model", str(model_file))
    assert r.returncode == 0, r.stderr
    assert "without drones" in r.stdout and "with drones" in r.stdout
    for g in ("gamma = 0 ", "gamma = 1/2", "gamma = 1 "):
        assert g in r.stdout + " "
    # every cell is "societal, parcel"
    assert len(re.findall(r"\d+\.\d\d, \d+\.\d\d", r.stdout)) == 6


def test_json_document_schema(model_file):
    r = run("solve", "--json", "--latency-model", str(model_file), "-g", "0", "-g", "1", "--drones")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["scenario"] == "example"
    assert set(doc["latency_model"]) == {"two-lane", "three-lane"}
    assert set(doc["latency_model"]["two-lane"]) == {"length_km", "w"}
    assert [(run_["gamma"], run_["drones"]) for run_ in doc["runs"]] == [(0.0, True), (1.0, True)]
    keys = {"gamma", "drones", "formulation", "status", "societal_latency_min", "parcel_latency_min",
            "operational_cost_usd_h", "budget_usd_h", "drone_share", "objective", "n_paths",
            "build_seconds", "solve_seconds", "edges", "nodes"}
    for run_ in doc["runs"]:
        assert keys <= set(run_)
        assert run_["status"] == "optimal"
        assert set(run_["edges"][0]) == {"from", "to", "truck_flow_veh_h", "nominal_flow_veh_h", "latency_min"}
        assert set(run_["nodes"][0]) == {"node", "demand_parcels_h", "truck_parcels_h", "drone_parcels_h"}
        assert run_["operational_cost_usd_h"] <= run_["budget_usd_h"] * (1 + 1e-6)
    link = json.loads(run("solve", "--json", "--latency-model", str(model_file), "-g", "1",
                          "--formulation", "link").stdout)
    assert all(r_["n_paths"] is None for r_ in link["runs"])


def test_out_dir_has_tables_json_and_plots(model_file, tmp_path):
    out = tmp_path / "out"
    r = run("solve", "--latency-model", str(model_file), "-g", "1", "--drones", "--out", str(out))
    assert r.returncode == 0, r.stderr
    names = sorted(p.name for p in out.iterdir())
    want = {f"example_g1_drones{s}" for s in (".json", "_edges.csv", "_nodes.csv", "_paths.csv", "_hubs.csv", ".png",
                                              "_gmns")}
    # (the offline map page where Bokeh is installed)
    assert want <= set(names) <= want | {"example_g1_drones_limits.csv", "example_g1_drones.html"}
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary files left


def test_out_dir_in_parquet_without_paths_reads_back(model_file, tmp_path):
    """solve --paths none --format parquet: Parquet tables, no path table, the plan reads back."""
    from bimodal.results import Plan

    out = tmp_path / "out"
    r = run("solve", "--latency-model", str(model_file), "-g", "0.5", "--drones", "--formulation", "link",
            "--paths", "none", "--format", "parquet", "--out", str(out))
    assert r.returncode == 0, r.stderr
    names = {p.name for p in out.iterdir()}
    assert {"example_g0.5_drones_edges.parquet", "example_g0.5_drones_nodes.parquet"} <= names
    assert not any(n.endswith(("_paths.csv", "_paths.parquet", "_edges.csv")) for n in names), names
    back = Plan.read(out / "example_g0.5_drones.json")
    assert back.verification.ok and not back.paths_decomposed
    r = run("solve", "--latency-model", str(model_file), "-g", "0.5", "--format", "xlsx")
    assert r.returncode == 2 and "--format" in r.stderr


@pytest.mark.parametrize(
    "args, code, pattern",
    [
        (["solve", "no-such-scenario"], 2, r"no-such-scenario: no such scenario file or built-in scenario"),
        (["solve", "-g", "1.5"], 2, r"gamma 1.5 outside \[0, 1\]|gamma is 1.5"),
        (["solve", "--budget", "1"], 4, r"budget C0 = \$1.00/h is below.*raise --budget to at least"),
        (["solve", "--sweep", "1"], 2, r"--sweep is 1, expected at least 2"),
        (["solve", "--sweep", "3", "-g", "0.5"], 2, r"--sweep and --gamma both choose the gammas"),
        (["solve", "--formulation", "link", "--k-shortest", "3"], 2, r"--k-shortest sets the path form's paths"),
        (["solve", "--k-shortest", "0"], 2, r"--k-shortest is 0, expected at least 1"),
        (["solve", "--budgets", "1:2"], 2, r"--budgets is '1:2', expected A:B:N"),
        (["solve", "--budgets", "1:2:3", "--budget", "5"], 2, r"--budgets sweeps the budget that --budget sets"),
        (["solve", "--solver", "nope"], 2, r"nope"),
        (["solve", "--latency-model", "/nonexistent.json"], 2, r"/nonexistent.json: cannot read latency model"),
        (["solve", "--bogus"], 2, r"No such option: --bogus.*see 'bimodal solve --help'"),
        (["solve", "--max-path-edges", "many"], 2, r"Invalid value for '--max-path-edges'.*integer"),
        (["calibrate", "--grid", "huge"], 2, r"Invalid value for '--grid'.*'huge' is not one of"),
    ],
)
def test_errors_are_one_line_without_traceback(model_file, args, code, pattern):
    if args[0] == "solve" and "--latency-model" not in args:
        args = args + ["--latency-model", str(model_file)]
    r = run(*args)
    assert r.returncode == code, (r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    assert re.search(pattern, lines[0]), lines[0]


def test_bad_scenario_files_name_the_field(tmp_path, model_file):
    bad = tmp_path / "bad.toml"
    text, n = re.subn(r"budget_usd_h = [0-9.]+", 'budget_usd_h = "lots"',
                      (REPO / "src/bimodal/scenarios/example.toml").read_text())
    assert n == 1
    bad.write_text(text)
    r = run("solve", str(bad), "--latency-model", str(model_file))
    assert r.returncode == 2
    assert "field 'costs.budget_usd_h' is 'lots', expected float" in r.stderr
    broken = tmp_path / "broken.toml"
    broken.write_text("name = [unclosed\n")
    r = run("solve", str(broken), "--latency-model", str(model_file))
    assert r.returncode == 2 and "not valid TOML" in r.stderr


def test_broken_latency_model_is_refused(tmp_path):
    p = tmp_path / "m.json"
    doc = test_model().to_dict()
    doc["classes"]["two-lane"]["w"] = [0.01, -1e-5, 1e-6]
    p.write_text(json.dumps(doc))
    r = run("solve", "--latency-model", str(p))
    assert r.returncode == 2 and "weights must be >= 0" in r.stderr


def test_networks_list_and_fetch(networks_dir):
    from bimodal.datasets import list_datasets

    r = run("networks", "list")
    assert r.returncode == 0
    rows = {ln.split()[0]: re.split(r" {2,}", ln.strip()) for ln in r.stdout.splitlines() if ln[:1].isalpha()}
    assert rows["network"] == ["network", "nodes", "links", "zones", "flows", "trips", "coordinates", "title"]
    for ds in list_datasets():  # one unwrapped row per network, what it has
        assert rows[ds.name] == [ds.name, f"{ds.n_nodes:,}", f"{ds.n_links:,}", f"{ds.n_zones:,}",
                                 "yes" if ds.has_flows else "no", "yes" if ds.has_trips else "no",
                                 ds.coordinates or "none (no node file)", ds.title]
    assert rows["berlin-friedrichshain"][4:7] == ["no", "yes", "planar, unit unstated"]
    assert rows["winnipeg"][1] == "1,040" and rows["winnipeg"][6] == "none (no node file)"
    assert rows["chicago-sketch"][6] == "planar, Illinois State Plane (ft)"
    r = run("networks", "fetch", "sioux-falls", "--data-dir", str(networks_dir))
    assert r.returncode == 0 and "SiouxFalls_net.tntp" in r.stdout


def test_main_returns_exit_codes(model_file, capsys):
    assert main(["solve", "-g", "7", "--latency-model", str(model_file)]) == 2
    assert "error:" in capsys.readouterr().err


def _readme_command(kind: str) -> str:
    text = (REPO / "README.md").read_text()
    m = re.search(rf"<!-- {kind}-command -->\s*```(?:sh|bash)?\n(.+?)\n```", text, re.S)
    assert m, f"README has no {kind} command block"
    return m.group(1).strip()


def test_ci_runs_the_readme_test_command():
    assert _readme_command("test") in (REPO / ".ci/run").read_text()


@pytest.mark.slow
def test_readme_main_job_from_a_fresh_clone(tmp_path):
    """The README's first command, in a fresh clone with nothing installed, prints the table."""
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(REPO), str(clone)], check=True, timeout=120)
    # the working tree may hold committed-but-not-yet-cloned changes only via HEAD; the clone is HEAD
    env = {k: v for k, v in os.environ.items() if not k.startswith(("VIRTUAL_ENV", "PYTHONPATH"))}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if ".venv" not in p and "venv/bin" not in p)
    r = subprocess.run(["bash", "-c", _readme_command("main")], cwd=clone, capture_output=True, text=True,
                       timeout=1200, env=env)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    assert "without drones" in r.stdout and "with drones" in r.stdout
    assert len(re.findall(r"\d+\.\d\d, \d+\.\d\d", r.stdout)) == 6


def test_out_that_cannot_be_a_folder_is_refused_before_the_work(model_file, tmp_path):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    for out in (a_file, a_file / "under", Path("/proc/x")):
        r = run("solve", "sioux-falls", "--latency-model", str(model_file), "--out", str(out))
        assert r.returncode == 2, (out, r.stderr)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("error: --out"), r.stderr
        assert "solved" not in r.stderr  # refused before any gamma was solved
    assert a_file.read_text() == "x"


def test_out_is_replaced_as_a_whole(model_file, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old_run.json").write_text("{}")
    r = run("solve", "--latency-model", str(model_file), "-g", "1", "--drones", "--out", str(out))
    assert r.returncode == 0, r.stderr
    names = sorted(p.name for p in out.iterdir())
    assert "old_run.json" not in names and "example_g1_drones.json" in names  # the new run, not a mix
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left


def test_plans_written_by_solve_read_back(model_file, tmp_path):
    from bimodal.results import Plan

    out = tmp_path / "out"
    r = run("solve", "sioux-falls", "--latency-model", str(model_file), "-g", "0.5", "--out", str(out))
    assert r.returncode == 0, r.stderr
    for f in sorted(out.glob("*.json")):
        p = Plan.read(f)
        assert p.verification.ok and p.scenario.name == "sioux-falls" and p.gamma == 0.5


def test_error_text_is_printed_verbatim(capsys):
    """Messages keep their brackets (no rich markup) and name flags, not Python parameters."""
    from bimodal.cli import _print_error, cli_message
    from bimodal.errors import InfeasibleError, InputError

    _print_error("missing table [hub] and got w=[1, 2]")
    assert capsys.readouterr().err.strip() == "error: missing table [hub] and got w=[1, 2]"
    err = InfeasibleError("infeasible: raise budget_usd_h to at least 5", parameter="budget_usd_h", needed=5.0)
    assert cli_message(err) == "infeasible: raise --budget to at least 5"
    assert err.values == {"needed": 5.0}
    # a parameter name inside a longer word or a field path is left alone
    assert cli_message(InputError("costs.budget_usd_h: bad; gammas_x")) == "costs.budget_usd_h: bad; gammas_x"


def test_budget_sweep_prints_writes_and_marks_binding_limits(model_file, tmp_path):
    out = tmp_path / "b"
    r = run("solve", "example", "--latency-model", str(model_file), "--formulation", "link", "-g", "1",
            "--budgets", "7330:20000:4", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "budget sweep at gamma = 1 (example)" in r.stdout and "binding limits" in r.stdout
    names = {p.name for p in out.iterdir()}
    assert {"example_budgets.csv", "example_budgets.png"} <= names
    assert sum(n.endswith(".json") for n in names) == 4
    doc = json.loads(run("solve", "example", "--latency-model", str(model_file), "--formulation", "link", "-g", "1",
                         "--budgets", "7330:20000:4", "--json").stdout)
    runs = doc["budget_sweeps"][0]["runs"]
    assert [r_["budget_usd_h"] for r_ in runs] == pytest.approx([7330, 11553.33, 15776.67, 20000], rel=1e-5)
    assert all(r_["operational_cost_usd_h"] <= r_["budget_usd_h"] * (1 + 1e-6) for r_ in runs)


def test_hubs_scenario_reports_hubs_and_limits(model_file):
    doc = json.loads(run("solve", "sioux-falls-hubs", "--latency-model", str(model_file), "-g", "0.5", "--drones",
                         "--json").stdout)
    (run_,) = doc["runs"]
    assert [h["hub"] for h in run_["hubs"]] == [10, 2, 13]
    kinds = {(lv["kind"], lv["node"]) for lv in run_["limits"]}
    assert {("budget", None), ("truck-fleet", 10), ("drone-fleet", 2), ("drone-fleet", 13)} <= kinds


def test_a_scenario_without_coordinates_runs_without_drones_and_says_so(model_file):
    r = run("solve", "winnipeg", "--latency-model", str(model_file), "-g", "0.5")
    assert r.returncode == 0, r.stderr
    assert "note: drones are off for winnipeg" in r.stderr and "with drones" not in r.stdout
    r = run("solve", "winnipeg", "--latency-model", str(model_file), "-g", "0.5", "--drones")
    assert r.returncode == 2 and "has no drones to plan with" in r.stderr
    assert len([ln for ln in r.stderr.splitlines() if ln.strip()]) == 1


def test_latency_selects_the_planes_charged(model_file, tmp_path):
    # a model with trucks' planes twice the all-vehicle one: per-type (its default) plans differently
    doc = test_model().to_dict()
    for c in doc["classes"].values():
        c["w_truck"], c["w_car"] = [2 * v for v in c["w"]], list(c["w"])
    typed = tmp_path / "typed.json"
    typed.write_text(json.dumps(doc))

    def parcel_min(*extra):
        r = run("solve", "example", "--json", "-g", "1", "--drones", "--latency-model", str(typed), *extra)
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout)["runs"][0]["parcel_latency_min"]

    per_type, paper = parcel_min(), parcel_min("--latency", "paper")
    assert per_type == parcel_min("--latency", "per-type") and per_type > paper
    r = run("solve", "example", "-g", "1", "--latency-model", str(model_file), "--latency", "per-type")
    assert r.returncode == 2 and "--latency is 'per-type', whose planes" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_fit_domain_stay_without_room_is_one_line_and_exit_4(capsys):
    # Anaheim's hub has one road; with the budget's trucks there is no plan inside the domain
    rc = main(["solve", "anaheim", "--gamma", "0.5", "--drones", "--fit-domain", "stay"])
    err = capsys.readouterr().err
    assert rc == 4
    assert err.startswith("error: --fit-domain: no plan keeps every edge's truck flow within the latency fit's domain")
    assert "plan with --fit-domain 'auto' or 'extrapolate'" in err and err.count("\n") == 1


def test_fit_domain_auto_says_where_it_extrapolates(capsys):
    assert main(["solve", "anaheim", "--gamma", "0.5", "--drones"]) == 0
    out = capsys.readouterr().out
    assert "fit domain auto]" in out
    assert "note: 1 run(s) found no plan keeping the trucks within the fit domain and extrapolate" in out
    assert main(["solve", "example", "--gamma", "0.5", "--fit-domain", "extrapolate"]) == 0
    assert "fit domain extrapolate]" in capsys.readouterr().out
