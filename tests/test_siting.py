"""Hub siting (SPEC section 8, issue 11 item 5): exhaustive optimum, greedy+swaps, local
processes = Dask = cache, resume without re-solving, infeasible sets, the ``site`` command."""

from __future__ import annotations

import itertools
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bimodal import plan
from bimodal.cli import main
from bimodal.errors import InfeasibleError, InputError
from bimodal.latency import default_latency_model
from bimodal.results import Plan
from bimodal.scenario import load_scenario
from bimodal.siting import SitingResult, parse_candidates, setup_hash, site_hubs

from conftest import small_scenario, unit_model

BIN = Path(sys.executable).parent / "bimodal"
GAMMA = 0.5


@pytest.fixture(scope="module")
def sioux(networks_dir):
    return load_scenario("sioux-falls")


@pytest.fixture(scope="module")
def model():
    return default_latency_model().with_latency("paper").with_fit_domain("extrapolate")  # the optima below: the paper's plane, extrapolated


@pytest.fixture(scope="module")
def exhaustive(sioux, model) -> SitingResult:
    """All 276 two-hub sets of Sioux Falls, in this process."""
    return site_hubs(sioux, model, k=2, candidates="all-through", gamma=GAMMA, workers=1, progress=False)


def brute_force_j(scenario, model, k: int, candidates=None, drones=True) -> dict[tuple[int, ...], float]:
    """J (minutes) of every k-subset, written out here: a loop over plan()."""
    cand = np.flatnonzero(scenario.network.through) if candidates is None else candidates
    ids = scenario.network.node_ids
    out = {}
    for s in itertools.combinations(sorted(int(c) for c in cand), k):
        try:
            p = plan(scenario.with_hubs(list(s)), model, gamma=GAMMA, drones=drones, formulation="link")
            j = p.metrics.objective_h * 60.0
        except InfeasibleError:
            j = math.inf
        out[tuple(int(ids[v]) for v in s)] = j
    return out


def js(result: SitingResult) -> dict[tuple[int, ...], float]:
    return {e.hubs: e.objective_min for e in result.evaluations}


# ------------------------------------------------------------------------------ searches
def test_exhaustive_finds_the_brute_force_optimum_on_sioux_falls(exhaustive, sioux, model):
    brute = brute_force_j(sioux, model, 2)
    assert len(brute) == 276
    best = min(brute, key=lambda s: (brute[s], s))
    r = exhaustive
    assert r.method == "exhaustive" and r.n_subsets == 276 and r.n_qps == 276 and r.n_cached == 0
    assert r.best == best == (3, 15)
    assert r.best_objective_min == brute[best]  # deterministic: the same QP, the same J
    assert js(r) == brute  # every set, each evaluated once
    assert r.greedy is None and r.n_swaps == 0 and r.n_infeasible == 0
    rank = r.ranking()
    assert [e.objective_min for e in rank] == sorted(brute.values())
    assert rank[0].hubs == r.best and r.best_metrics.objective_h * 60.0 == r.best_objective_min
    assert r.best_plan().metrics.objective_h * 60.0 == r.best_objective_min


def test_greedy_then_swaps_when_exhaustive_is_off(exhaustive, sioux, model):
    r = site_hubs(sioux, model, k=2, candidates="all-through", gamma=GAMMA, exhaustive_limit=275, workers=1,
                  progress=False)
    assert r.method == "greedy+swaps" and r.n_subsets == 276 and r.exhaustive_limit == 275
    # greedy alone, written out: the best single hub, then the best partner for it
    ones = brute_force_j(sioux, model, 1)
    first = min(ones, key=lambda s: (ones[s], s))[0]
    full = js(exhaustive)
    pairs = {s: j for s, j in full.items() if first in s}
    greedy = min(pairs, key=lambda s: (pairs[s], s))
    assert r.greedy == greedy == (3, 10)
    assert r.greedy_objective_min == full[greedy]
    # then swaps: at least as good as greedy alone; here one swap reaches the optimum
    assert r.best_objective_min <= r.greedy_objective_min
    assert r.n_swaps == 1 and r.best == exhaustive.best and r.best_objective_min == exhaustive.best_objective_min
    # a local optimum: no single swap of the best set is better, and all of them were evaluated
    got = js(r)
    cand = set(r.candidates)
    for a in r.best:
        for b in cand - set(r.best):
            swapped = tuple(sorted((set(r.best) - {a}) | {b}))
            assert got[swapped] >= r.best_objective_min
    # far fewer QPs than the 276 sets, each set solved once, smaller sets kept too
    assert r.n_qps == len(r.evaluations) < 276
    assert {e.phase for e in r.evaluations} == {"greedy", "swaps"}
    assert sum(len(e.hubs) == 1 for e in r.evaluations) == 24
    for e in r.evaluations:
        assert e.objective_min == (ones[e.hubs] if len(e.hubs) == 1 else full[e.hubs])
    doc = r.to_dict()
    assert doc["method"] == "greedy+swaps" and doc["greedy"] == {"hubs": [3, 10], "objective_min": full[(3, 10)]}


def test_infeasible_sets_count_as_inf_and_say_why(networks_dir, model):
    """Without drones one hub's 450 trucks/h cannot carry the demand: every single hub is
    infeasible, greedy still goes on (ties broken by node order), swaps reach the optimum."""
    sc = load_scenario("sioux-falls-hubs")
    cand = [sc.network.index_of(v) for v in (2, 10, 13, 16)]
    with pytest.raises(InfeasibleError, match=r"every one of the 4 evaluated 1-hub sets is infeasible.*short by"):
        site_hubs(sc, model, k=1, candidates=cand, gamma=GAMMA, drones=False, workers=1, progress=False)
    r = site_hubs(sc, model, k=2, candidates=cand, gamma=GAMMA, drones=False, exhaustive_limit=0, workers=1,
                  progress=False)
    singles = [e for e in r.evaluations if len(e.hubs) == 1]
    assert len(singles) == 4 and all(e.status == "infeasible" and e.objective_min == math.inf for e in singles)
    assert all("truck fleets carry at most" in e.reason for e in singles)
    assert r.n_infeasible == 4 and r.greedy == (2, 10)
    ex = site_hubs(sc, model, k=2, candidates=cand, gamma=GAMMA, drones=False, workers=1, progress=False)
    assert ex.method == "exhaustive" and r.best == ex.best == (10, 16) and r.n_swaps == 1
    assert r.best_objective_min == ex.best_objective_min
    rows = r.to_dict()["evaluations"]
    assert [row["objective_min"] for row in rows if row["n_hubs"] == 1] == [None] * 4


# ------------------------------------------------------------------------------ parallel, Dask, cache
def test_dask_local_cluster_equals_local(exhaustive, sioux, model, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        r = site_hubs(sioux, model, k=2, candidates="all-through", gamma=GAMMA, scheduler=cluster.scheduler_address,
                      cache_dir=tmp_path, progress=False)
        with distributed.Client(cluster) as client:
            assert len(client.scheduler_info()["workers"]) == 2
    assert r.scheduler == cluster.scheduler_address and r.workers is None
    assert r.n_qps == 276
    assert [(e.hubs, e.status, e.objective_min) for e in r.evaluations] == \
        [(e.hubs, e.status, e.objective_min) for e in exhaustive.evaluations]
    assert r.best == exhaustive.best and r.best_metrics == exhaustive.best_metrics
    # the records this process stored for the Dask results are read back as the same J
    again = site_hubs(sioux, model, k=2, candidates="all-through", gamma=GAMMA, workers=1, cache_dir=tmp_path,
                      progress=False)
    assert again.n_qps == 0 and again.n_cached == 276 and js(again) == js(exhaustive)


def test_cache_resumes_without_solving_finished_sets(sioux, model, tmp_path, exhaustive):
    cand = [sioux.network.index_of(v) for v in (1, 3, 5, 8, 10, 11, 15, 16, 20, 22)]
    kw = dict(k=2, candidates=cand, gamma=GAMMA, cache_dir=tmp_path, progress=False)
    first = site_hubs(sioux, model, workers=2, **kw)  # the local worker processes write the records
    records = sorted((tmp_path / "siting").rglob("*.json"))
    assert first.n_qps == 45 and first.n_cached == 0 and len(records) == 45
    full = js(exhaustive)
    assert js(first) == {s: full[s] for s in js(first)}  # the worker processes' J are this process's
    for p in records[::6]:  # "killed": some sets never finished
        p.unlink()
    second = site_hubs(sioux, model, workers=1, **kw)
    assert second.n_qps == len(records[::6]) == 8 and second.n_cached == 37
    assert js(second) == js(first) and second.best == first.best
    assert sum(not e.cached for e in second.evaluations) == 8
    third = site_hubs(sioux, model, workers=1, **kw)
    assert third.n_qps == 0 and third.n_cached == 45
    # another gamma is another set-up: nothing reused
    assert setup_hash(sioux, model, 0.25, True) != setup_hash(sioux, model, GAMMA, True)
    assert setup_hash(sioux, model, GAMMA, False) != setup_hash(sioux, model, GAMMA, True)
    # and so is another latency charged (SPEC section 9)
    kinds = {setup_hash(sioux, model.with_latency(k), GAMMA, True)
             for k in ("paper", "per-type", "max-of-planes", "per-type-edge-stop", "max-of-planes-edge-stop")}
    assert len(kinds) == 5 and setup_hash(sioux, model, GAMMA, True) in kinds
    other = site_hubs(sioux, model, workers=1, **{**kw, "candidates": cand[:3], "gamma": 0.25})
    assert other.n_qps == 3
    # a damaged record is refused, named, never used
    victim = sorted((tmp_path / "siting").rglob("*.json"))[0]
    victim.write_text(victim.read_text()[:-5])
    with pytest.raises(InputError, match=r"corrupt siting record") as err:
        site_hubs(sioux, model, workers=1, **kw)
    assert err.value.parameter == "cache_dir" and str(victim) in str(err.value)


# ------------------------------------------------------------------------------ arguments
def test_bad_arguments_are_refused(sioux, model):
    def refuse(match, parameter="k", **kw):
        args = {**dict(k=2, candidates="all-through", gamma=GAMMA, workers=1, progress=False), **kw}
        with pytest.raises(InputError, match=match) as err:
            site_hubs(sioux, model, **args)
        assert err.value.parameter == parameter

    refuse(r"k is 0, expected an integer from 1 to the number of candidates \(24\)", k=0)
    refuse(r"k is 25", k=25)
    refuse(r"k is 2.0", k=2.0)
    refuse(r"candidates: expected 'all-through'", "candidates", candidates="all")
    refuse(r"candidates: expected node indices in \[0, 24\), got 24", "candidates", candidates=[0, 24])
    refuse(r"candidates: node 1 is given 2 times", "candidates", candidates=[0, 0, 3])
    refuse(r"candidates: no candidate", "candidates", candidates=[])
    refuse(r"gamma is 1.5", "gamma", gamma=1.5)
    refuse(r"exhaustive_limit is -1", "exhaustive_limit", exhaustive_limit=-1)
    refuse(r"workers is 0", "workers", workers=0)
    assert parse_candidates(sioux, "3, 10,15") == [2, 9, 14]
    assert parse_candidates(sioux, "all-through") == "all-through"
    with pytest.raises(InputError, match=r"no node 99 \(nodes 1..24\)"):
        parse_candidates(sioux, "3,99")


def test_zone_centroids_are_never_candidates():
    sc = small_scenario([(0, 1), (1, 2), (2, 3), (1, 0), (2, 1), (3, 2)], n_nodes=4, demand=[1, 0, 1, 1],
                        through=[False, True, True, True], hub=1)
    with pytest.raises(InputError, match=r"node 0 is a zone centroid"):
        site_hubs(sc, unit_model(), k=1, candidates=[0, 2], gamma=GAMMA, workers=1)
    r = site_hubs(sc, unit_model(), k=1, candidates="all-through", gamma=GAMMA, workers=1)
    assert r.candidates == (1, 2, 3) and r.n_qps == 3


# ------------------------------------------------------------------------------ command line
def _site(*args: str) -> list[str]:
    return ["site", "sioux-falls", "--workers", "1", "--no-progress", "--latency", "paper", "--fit-domain", "extrapolate", *args]


@pytest.mark.parametrize("args, pattern", [
    (["--candidates", "all-through", "--hubs", "0"], r"^error: --hubs is 0, expected an integer from 1 to the number of candidates \(24\)$"),
    (["--candidates", "3,10", "--hubs", "3"], r"^error: --hubs is 3, expected an integer from 1 to the number of candidates \(2\)$"),
    (["--candidates", "3,99", "--hubs", "1"], r"^error: --candidates: network 'sioux-falls' has no node 99 \(nodes 1..24\)$"),
    (["--candidates", "3;10", "--hubs", "1"], r"^error: --candidates: expected 'all-through' or comma-separated node numbers"),
    (["--candidates", "3,3", "--hubs", "1"], r"^error: --candidates: node 3 is given 2 times$"),
    (["--candidates", "all-through", "--hubs", "2", "--gamma", "2"], r"^error: --gamma is 2.0, expected a number in \[0, 1\]$"),
    (["--candidates", "all-through", "--hubs", "2", "--exhaustive-limit", "-1"], r"^error: --exhaustive-limit is -1"),
    (["--candidates", "all-through", "--hubs", "2", "--workers", "0"], r"^error: --workers is 0"),
])
def test_cli_errors_are_one_line(args, pattern, capsys, networks_dir):
    assert main(_site(*args)) == 2
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert len(lines) == 1 and cap.out == "", cap
    assert re.search(pattern, lines[0]), lines[0]


def test_cli_error_in_a_real_process_has_no_traceback(networks_dir):
    r = subprocess.run([str(BIN), *_site("--candidates", "3,10", "--hubs", "5")], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip().splitlines() == [
        "error: --hubs is 5, expected an integer from 1 to the number of candidates (2)"]


def test_cli_prints_the_method_best_set_and_top_sets(capsys, networks_dir, exhaustive):
    assert main(_site("--candidates", "all-through", "--hubs", "2", "--top", "3")) == 0
    out = capsys.readouterr().out
    assert "method: exhaustive, all 276 sets (limit 5,000): the optimum" in out
    assert f"best: hubs 3, 15  J = {exhaustive.best_objective_min:.4f} min" in out
    assert "276 sets evaluated: 276 QPs solved, 0 from the cache, 0 infeasible" in out
    lines = out.splitlines()
    header = next(i for i, ln in enumerate(lines) if ln.split()[:2] == ["rank", "hubs"])
    rows = [ln.split() for ln in lines[header + 1:]]
    assert [r[0] for r in rows] == ["1", "2", "3"]
    assert [float(r[3]) for r in rows] == [round(e.objective_min, 4) for e in exhaustive.ranking()[:3]]
    assert main(_site("--candidates", "all-through", "--hubs", "2", "--exhaustive-limit", "100", "--top", "0")) == 0
    out = capsys.readouterr().out
    assert "method: greedy+swaps, a heuristic (276 sets > limit 100): greedy chose 3, 10 (J = 3.6783), then 1 " \
           "improving swap(s)" in out
    assert "best: hubs 3, 15" in out and "rank" not in out


def test_cli_json_cache_and_out(capsys, tmp_path, sioux, model, networks_dir):
    args = _site("--candidates", "3,10,15,20", "--hubs", "2", "--cache", str(tmp_path / "c"))
    assert main([*args, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    api = site_hubs(sioux, model, k=2, candidates=[2, 9, 14, 19], gamma=GAMMA, workers=1, progress=False)
    assert doc["method"] == "exhaustive" and doc["k"] == 2 and doc["candidates"] == [3, 10, 15, 20]
    assert doc["best"]["hubs"] == list(api.best) and doc["best"]["objective_min"] == api.best_objective_min
    assert doc["n_qps"] == 6 and doc["n_cached"] == 0 and doc["n_subsets"] == 6 and doc["greedy"] is None
    assert sorted(e["rank"] for e in doc["evaluations"]) == [1, 2, 3, 4, 5, 6]
    assert {tuple(e["hubs"]): e["objective_min"] for e in doc["evaluations"]} == js(api)
    # the same command again: everything from the cache; --out writes ranking, JSON, plan and plot
    out = tmp_path / "out"
    assert main([*args, "--out", str(out)]) == 0
    assert "6 sets evaluated: 0 QPs solved, 6 from the cache" in capsys.readouterr().out
    stem = "sioux-falls_site_k2_g0.5"
    names = {p.name for p in out.iterdir()}
    assert {f"{stem}.csv", f"{stem}.json", f"{stem}_best.json", f"{stem}_best.png", f"{stem}_best_nodes.csv"} <= names
    csv = (out / f"{stem}.csv").read_text().splitlines()
    assert csv[0].startswith("rank,hubs,status,objective_min") and len(csv) == 7
    assert csv[1].startswith(f"1,{' '.join(map(str, api.best))},optimal,{api.best_objective_min!r}")
    best = [sioux.network.index_of(v) for v in api.best]
    p = Plan.read(out / f"{stem}_best.json", scenario=sioux.with_hubs(best))
    assert p.metrics.objective_h * 60.0 == api.best_objective_min
