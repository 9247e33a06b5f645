"""Property tests of the input contract (issue 10): mutated inputs through the API and the CLI.

Valid inputs -- the built-in ``example`` scenario's document, the tiny TNTP scenario of
tests/data/scenario/ with its three files, and the latency model of tests/data/latency/ --
are mutated (fields deleted, retyped, misspelt or set to huge, negative or NaN values;
files truncated, sprinkled with garbage bytes, with columns swapped or dropped, rows
duplicated; the demand files of tests/data/demand, a per-node CSV and GeoJSON points,
likewise) and driven through the API (:func:`~bimodal.scenario.scenario_from_dict`,
:func:`~bimodal.scenario.load_scenario`, :class:`~bimodal.latency.LatencyModel`,
:func:`~bimodal.tntp.load_tntp`, :func:`~bimodal.planner.plan`) and the CLI
(``bimodal solve FILE.toml --latency-model M.json --json`` through
:func:`bimodal.cli.main`). Every outcome must be a result, or one of the package's errors
with a one-line message (CLI: one ``error:`` line on stderr and the documented exit
status: 2 bad input, 3 data, 4 infeasible, 5 solver); any other exception fails the test.

The failing examples Hypothesis found are kept as regular tests at the end of the file.
"""

from __future__ import annotations

import copy
import json
import math
import re
import shutil
import tomllib
import warnings
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from bimodal.cli import main
from bimodal.errors import BimodalError, InputError
from bimodal.latency import LatencyKind, LatencyModel
from bimodal.planner import plan
from bimodal.scenario import load_scenario, scenario_from_dict
from bimodal.solvers.qp import FOUND_STATUSES
from bimodal.tntp import load_tntp

from conftest import to_toml

DATA = Path(__file__).resolve().parent / "data"
SCENARIO_DATA = DATA / "scenario"
MODEL_FILE = DATA / "latency" / "good_model.json"
EXAMPLE = tomllib.loads(resources.files("bimodal").joinpath("scenarios", "example.toml").read_text("utf-8"))
TINY = tomllib.loads((SCENARIO_DATA / "good_tntp.toml").read_text("utf-8"))
TINY_FILES = ("tiny_net.tntp.txt", "tiny_node.tntp.txt", "tiny_flow.tntp.txt")
#: The example with operations (SPEC section 8): two hubs with limits, payload shares, a zone.
HUBS = {k: v for k, v in copy.deepcopy(EXAMPLE).items() if k != "hub"}
HUBS["hubs"] = [{"node": 0, "truck_fleet_trucks_h": 400.0, "drone_range_km": 5.0},
                {"node": 2, "drone_fleet_parcels_h": 3000.0, "drone_speed_km_h": 30.0}]
HUBS["payload"] = {"share": 0.9, "nodes": {"3": 0.5}}
HUBS["zones"] = {"polygons": [[[0.5, 0.5], [0.6, 0.5], [0.6, 0.6], [0.5, 0.6]]]}
BASES = {"example": EXAMPLE, "tiny": TINY, "hubs": HUBS}
MODEL_DOC = json.loads(MODEL_FILE.read_text("utf-8"))
MODEL = LatencyModel.load(MODEL_FILE)

#: Exit statuses ``bimodal solve`` may return (README): 0 done, 2 bad input, 3 data,
#: 4 infeasible, 5 solver.
SOLVE_STATUSES = {0, 2, 3, 4, 5}

FUZZ = settings(max_examples=600, deadline=None, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


# ------------------------------------------------------------------------------ outcomes
def _api(call):
    """``call()``'s result, or the package error it raised (with a one-line message)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a partial flow file warns, and that is fine
            return call()
    except BimodalError as err:
        msg = str(err)
        assert msg and "\n" not in msg and "\r" not in msg, f"not one line: {msg!r}"
        return err


def _plan_or_error(sc, model=MODEL):
    """A plan of ``sc`` at gamma 1/2 with drones, or the package error that refused it."""
    return _api(lambda: plan(sc, model, gamma=0.5))


def _cli(args: list[str], capsys) -> int:
    """Run the CLI; check the documented exit status and the one ``error:`` line."""
    capsys.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main(args)
    out, err = capsys.readouterr()
    assert rc in SOLVE_STATUSES, (rc, err)
    if rc == 0:
        doc = json.loads(out)
        assert doc["runs"], doc
    else:
        lines = err.strip("\n").split("\n")
        assert len(lines) == 1 and lines[0].startswith("error: ") and len(lines[0]) > 8, err
    return rc


# ------------------------------------------------------------------------------ mutations
def _paths(doc, prefix=()) -> list[tuple]:
    """Every path to a value of a JSON-like document (dict keys and list indices)."""
    out = []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    for k, v in items:
        out.append(prefix + (k,))
        out += _paths(v, prefix + (k,))
    return out


#: Values a field may be set to: of every TOML type, with the edge cases of numbers.
TOML_VALUES = st.one_of(
    st.integers(-(2**63), 2**63 - 1),
    st.sampled_from([0, -1, 1, 2, 10**18]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, -1.5, 1e308, 1e-308, math.nan, math.inf, -math.inf, 0.5]),
    st.text(max_size=8),
    st.sampled_from(["", "link", "path", "uniform", "per-node", "two-lane", "all", "zones", "lonlat", "m"]),
    st.booleans(),
    st.lists(st.one_of(st.integers(-3, 3), st.floats(-2, 2), st.text(max_size=3)), max_size=4),
    st.dictionaries(st.text(min_size=1, max_size=4), st.integers(-3, 3), max_size=3),
)
#: The API also takes values no TOML file holds.
API_VALUES = st.one_of(TOML_VALUES, st.none(), st.integers(), st.just([[[[1]]]]), st.just({"a": {"b": [{}]}}))


def _typo(key: str, data) -> str:
    """A misspelling of ``key``: a letter dropped, doubled or swapped, or a suffix."""
    i = data.draw(st.integers(0, max(len(key) - 1, 0)))
    how = data.draw(st.sampled_from(["drop", "double", "swap", "suffix"]))
    if how == "drop" and len(key) > 1:
        return key[:i] + key[i + 1:]
    if how == "swap" and i + 1 < len(key):
        return key[:i] + key[i + 1] + key[i] + key[i + 2:]
    if how == "double":
        return key[:i] + key[i:i + 1] * 2 + key[i + 1:]
    return key + "_x"


def mutate(doc: dict, data, values=TOML_VALUES, n_max: int = 3) -> tuple[dict, list]:
    """``doc`` with 1..n_max mutations drawn from ``data``: delete, set, misspell, add."""
    doc = copy.deepcopy(doc)
    done = []
    for _ in range(data.draw(st.integers(1, n_max))):
        paths = _paths(doc)
        if not paths:
            break
        path = data.draw(st.sampled_from(paths))
        *head, last = path
        parent = doc
        for k in head:
            parent = parent[k]
        op = data.draw(st.sampled_from(["delete", "set", "set", "typo", "add"]))
        if op == "delete":
            del parent[last]
        elif op == "set":
            parent[last] = copy.deepcopy(data.draw(values))  # (a drawn value must not be shared)
        elif op == "typo" and isinstance(parent, dict):
            parent[_typo(str(last), data)] = parent.pop(last)
        elif op == "add":
            target = parent[last] if isinstance(parent[last], dict) else parent if isinstance(parent, dict) else None
            if target is not None:
                target[data.draw(st.text(min_size=1, max_size=6))] = copy.deepcopy(data.draw(values))
        done.append((op, path))
    return doc, done


def _bytes_mutations(raw: bytes, data) -> bytes:
    """Truncate, insert garbage, overwrite bytes or drop a line."""
    for _ in range(data.draw(st.integers(1, 3))):
        op = data.draw(st.sampled_from(["truncate", "insert", "overwrite", "drop-line", "dup-line"]))
        i = data.draw(st.integers(0, len(raw)))
        if op == "truncate":
            raw = raw[:i]
        elif op == "insert":
            raw = raw[:i] + data.draw(st.binary(min_size=1, max_size=8)) + raw[i:]
        elif op == "overwrite":
            junk = data.draw(st.binary(min_size=1, max_size=4))
            raw = raw[:i] + junk + raw[i + len(junk):]
        else:
            lines = raw.split(b"\n")
            j = data.draw(st.integers(0, max(len(lines) - 1, 0)))
            if op == "drop-line":
                del lines[j]
            else:
                lines.insert(j, lines[j] if lines else b"")
            raw = b"\n".join(lines)
    return raw


#: Tokens that replace a number in a TNTP row.
BAD_TOKENS = st.sampled_from(["nan", "NaN", "inf", "-inf", "1e309", "-1", "0", "-0", "99999999999999999999",
                              "1e18", "2147483648", "1.5", "x", "", ";", "0x10", "1_0", "١", "\u00a0", "1e-320"])


def _tntp_mutations(text: str, data) -> str:
    """Row-level mutations of a TNTP file: swapped, dropped or replaced columns, duplicated
    or dropped rows, and byte-level damage."""
    lines = text.split("\n")
    rows = [i for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith(("<", "~"))]
    for _ in range(data.draw(st.integers(1, 3))):
        op = data.draw(st.sampled_from(["swap", "drop-col", "drop-col-all", "token", "dup-row", "drop-row",
                                        "bytes", "huge-count"]))
        if op == "bytes":
            return _bytes_mutations("\n".join(lines).encode("utf-8"), data).decode("utf-8", "surrogateescape")
        if op == "huge-count":
            lines = [re.sub(r"(<NUMBER OF \w+>)\s*\d+", lambda m: f"{m.group(1)} {data.draw(BAD_TOKENS)}", ln)
                     for ln in lines]
            continue
        if not rows:
            continue
        r = data.draw(st.sampled_from(rows))
        parts = lines[r].split()
        if op == "swap" and len(parts) > 1:
            a, b = data.draw(st.integers(0, len(parts) - 1)), data.draw(st.integers(0, len(parts) - 1))
            parts[a], parts[b] = parts[b], parts[a]
            lines[r] = "\t".join(parts)
        elif op == "drop-col" and parts:
            del parts[data.draw(st.integers(0, len(parts) - 1))]
            lines[r] = "\t".join(parts)
        elif op == "drop-col-all" and parts:
            j = data.draw(st.integers(0, len(parts) - 1))
            for q in rows:
                p = lines[q].split()
                if j < len(p):
                    del p[j]
                lines[q] = "\t".join(p)
        elif op == "token" and parts:
            parts[data.draw(st.integers(0, len(parts) - 1))] = data.draw(BAD_TOKENS)
            lines[r] = "\t".join(parts)
        elif op == "dup-row":
            lines.insert(r, lines[r])
        elif op == "drop-row":
            del lines[r]
        rows = [i for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith(("<", "~"))]
    return "\n".join(lines)


def _tiny_dir(tmp: Path) -> Path:
    """A fresh copy of the tiny TNTP scenario and its files in ``tmp``."""
    d = tmp / "tiny"
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    for name in TINY_FILES:
        shutil.copyfile(SCENARIO_DATA / name, d / name)
    shutil.copyfile(SCENARIO_DATA / "good_tntp.toml", d / "tiny.toml")
    return d


# ------------------------------------------------------------------------------ the baselines
def test_the_unmutated_inputs_solve():
    """What the mutations start from: valid inputs with a plan."""
    for doc in BASES.values():
        sc = scenario_from_dict(copy.deepcopy(doc), source="doc", base_dir=SCENARIO_DATA)
        assert plan(sc, MODEL, gamma=0.5).status == "optimal"
    assert not scenario_from_dict(copy.deepcopy(HUBS), source="doc").is_paper_case
    assert LatencyModel.from_dict(MODEL_DOC).to_dict() == MODEL_DOC


def test_the_cli_solves_the_unmutated_inputs(tmp_path, capsys):
    d = _tiny_dir(tmp_path)
    assert _cli(["solve", str(d / "tiny.toml"), "--latency-model", str(MODEL_FILE), "-g", "0.5", "--drones",
                 "--json"], capsys) == 0


# ------------------------------------------------------------------------------ scenario documents
@FUZZ
@given(data=st.data())
def test_mutated_scenario_documents_through_the_api(data):
    doc, _ = mutate(BASES[data.draw(st.sampled_from(sorted(BASES)))], data, values=API_VALUES)
    sc = _api(lambda: scenario_from_dict(doc, source="doc.toml", base_dir=SCENARIO_DATA))
    if isinstance(sc, BimodalError):
        assert isinstance(sc, InputError) and str(sc).startswith("doc.toml"), sc  # names the document
        return
    _plan_or_error(sc)


@settings(FUZZ, max_examples=300)
@given(data=st.data())
def test_mutated_scenario_files_through_the_cli(data, tmp_path_factory, capsys):
    d = _tiny_dir(tmp_path_factory.mktemp("scenario"))
    doc, _ = mutate(BASES[data.draw(st.sampled_from(sorted(BASES)))], data)
    text = to_toml(doc).encode("utf-8")
    if data.draw(st.booleans()):
        text = _bytes_mutations(text, data)  # and the file itself damaged
    (d / "case.toml").write_bytes(text)
    _cli(["solve", str(d / "case.toml"), "--latency-model", str(MODEL_FILE), "-g", "0.5", "--drones", "--json"],
         capsys)


#: Numbers that pass a type check but stress ranges and the solver.
EXTREME_NUMBERS = st.one_of(
    st.sampled_from([0, -1, 1, 0.0, -0.0, 1e-300, 5e-324, 1e-9, 1e9, 1e15, 1e300, 1.7976931348623157e308,
                     2**53 + 1, 2**63 - 1, -(2**63), math.nan, math.inf, -math.inf]),
    st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6),
    st.integers(-10**6, 10**6),
)


def _numeric_paths(doc) -> list[tuple]:
    out = []
    for p in _paths(doc):
        v = doc
        for k in p:
            v = v[k]
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            out.append(p)
    return out


def perturb(doc: dict, data) -> dict:
    """``doc`` with 1..2 of its numbers replaced by extreme ones: past the type checks, into
    the ranges, the network, the QP and the solver."""
    doc = copy.deepcopy(doc)
    for _ in range(data.draw(st.integers(1, 2))):
        *head, last = data.draw(st.sampled_from(_numeric_paths(doc)))
        parent = doc
        for k in head:
            parent = parent[k]
        parent[last] = data.draw(EXTREME_NUMBERS)
    return doc


@settings(FUZZ, max_examples=300)
@given(data=st.data())
def test_extreme_numbers_in_scenarios_and_models_reach_a_plan_or_a_refusal(data):
    doc = perturb(BASES[data.draw(st.sampled_from(sorted(BASES)))], data)
    mdoc = perturb(MODEL_DOC, data) if data.draw(st.booleans()) else MODEL_DOC
    model = _api(lambda: LatencyModel.from_dict(mdoc, source_path="m.json"))
    sc = _api(lambda: scenario_from_dict(doc, source="doc.toml", base_dir=SCENARIO_DATA))
    if not isinstance(sc, BimodalError) and not isinstance(model, BimodalError):
        p = _plan_or_error(sc, model)
        if not isinstance(p, BimodalError):
            # a found solution (a tiny demand may leave Clarabel "inaccurate", verified all the same)
            assert p.status in FOUND_STATUSES and np.all(np.isfinite(p.x_veh_h)), p.status


# ------------------------------------------------------------------------------ latency models
@FUZZ
@given(data=st.data())
def test_mutated_latency_models_through_the_api(data):
    doc, _ = mutate(MODEL_DOC, data, values=API_VALUES)
    model = _api(lambda: LatencyModel.from_dict(doc, source_path="m.json"))
    if isinstance(model, BimodalError):
        assert str(model).startswith("m.json: "), model
        return
    same = lambda d: json.dumps(d, sort_keys=True)  # noqa: E731 - NaN equals NaN here
    assert same(model.to_dict()) == same(doc)  # what was read is what is kept
    sc = scenario_from_dict(copy.deepcopy(EXAMPLE), source="example")
    _plan_or_error(sc, model)


TYPED_MODEL_DOC = json.loads((DATA / "latency" / "typed_model.json").read_text("utf-8"))


@FUZZ
@given(data=st.data())
def test_mutated_typed_latency_models_through_the_api(data):
    # schema /2: trucks' and cars' planes, maxima of planes, planner_latency (SPEC section 9)
    doc, _ = mutate(TYPED_MODEL_DOC, data, values=API_VALUES)
    model = _api(lambda: LatencyModel.from_dict(doc, source_path="m.json"))
    if isinstance(model, BimodalError):
        assert str(model).startswith("m.json: "), model
        return
    kind = data.draw(st.sampled_from([k.value for k in LatencyKind]))
    chosen = _api(lambda: model.with_latency(kind))
    if isinstance(chosen, BimodalError):
        assert str(chosen).startswith("m.json: ") and chosen.parameter == "latency", chosen
        return
    sc = scenario_from_dict(copy.deepcopy(EXAMPLE), source="example")
    _plan_or_error(sc, chosen)


@settings(FUZZ, max_examples=300)
@given(data=st.data())
def test_mutated_latency_model_files_through_the_cli(data, tmp_path_factory, capsys):
    d = tmp_path_factory.mktemp("model")
    doc, _ = mutate(MODEL_DOC, data)
    raw = json.dumps(doc).encode("utf-8")  # NaN and Infinity as Python's json writes them
    if data.draw(st.booleans()):
        raw = _bytes_mutations(raw, data)
    (d / "m.json").write_bytes(raw)
    _cli(["solve", "example", "--latency-model", str(d / "m.json"), "-g", "0.5", "--drones", "--json"], capsys)


# ------------------------------------------------------------------------------ TNTP files
@settings(FUZZ, max_examples=800)
@given(data=st.data())
def test_mutated_tntp_files_through_the_readers_and_the_scenario(data, tmp_path_factory):
    d = _tiny_dir(tmp_path_factory.mktemp("tntp"))
    name = data.draw(st.sampled_from(TINY_FILES))
    text = (d / name).read_text("utf-8")
    (d / name).write_bytes(_tntp_mutations(text, data).encode("utf-8", "surrogateescape"))
    raw = _api(lambda: load_tntp(d / TINY_FILES[0], d / TINY_FILES[1], d / TINY_FILES[2]))
    if isinstance(raw, BimodalError):
        assert isinstance(raw, InputError) and str(raw).startswith(str(d)), raw  # names the file
    sc = _api(lambda: load_scenario(d / "tiny.toml"))
    if not isinstance(sc, BimodalError):
        _plan_or_error(sc)


@settings(FUZZ, max_examples=300)
@given(data=st.data())
def test_mutated_tntp_files_through_the_cli(data, tmp_path_factory, capsys):
    d = _tiny_dir(tmp_path_factory.mktemp("tntp_cli"))
    name = data.draw(st.sampled_from(TINY_FILES))
    (d / name).write_bytes(_tntp_mutations((d / name).read_text("utf-8"), data).encode("utf-8", "surrogateescape"))
    _cli(["solve", str(d / "tiny.toml"), "--latency-model", str(MODEL_FILE), "-g", "0.5", "--drones", "--json"],
         capsys)


# ------------------------------------------------------------------------------ demand files
DEMAND_DATA = DATA / "demand"


def _demand_dir(tmp: Path) -> Path:
    """A fresh copy of tests/data/demand next to tests/data/gmns (its scenarios' ../gmns)."""
    shutil.copytree(DEMAND_DATA, tmp / "demand", dirs_exist_ok=True)
    shutil.copytree(DATA / "gmns", tmp / "gmns", dirs_exist_ok=True)
    return tmp / "demand"


def _csv_mutations(text: str, data) -> bytes:
    """A per-node CSV with cells replaced by bad tokens, columns dropped or swapped, rows
    duplicated, the header damaged, or byte-level damage."""
    rows = [ln.split(",") for ln in text.splitlines()]
    for _ in range(data.draw(st.integers(1, 3))):
        op = data.draw(st.sampled_from(["token", "drop-col", "swap-col", "dup-row", "header", "bytes"]))
        if op == "bytes":
            return _bytes_mutations("\n".join(",".join(r) for r in rows).encode("utf-8"), data)
        r = data.draw(st.integers(0, len(rows) - 1)) if rows else 0
        if not rows or not rows[r]:
            continue
        j = data.draw(st.integers(0, len(rows[r]) - 1))
        if op == "token":
            rows[r][j] = data.draw(st.one_of(BAD_TOKENS, st.sampled_from(['"2', "1,5", "1", "2", "nan", "node"])))
        elif op == "drop-col":
            for row in rows:
                if j < len(row):
                    del row[j]
        elif op == "swap-col":
            k = data.draw(st.integers(0, len(rows[r]) - 1))
            for row in rows:
                if j < len(row) and k < len(row):
                    row[j], row[k] = row[k], row[j]
        elif op == "dup-row":
            rows.insert(r, list(rows[r]))
        else:
            rows[0][j] = data.draw(st.sampled_from(["", "Node", "parcels", "parcels_h", "node", "node ", "\ufeffnode"]))
    return "\n".join(",".join(r) for r in rows).encode("utf-8")


def _demand_outcome(path: Path, folder: Path):
    """The scenario of ``path``, or a one-line package error naming a file of ``folder``."""
    sc = _api(lambda: load_scenario(path))
    event("refused" if isinstance(sc, BimodalError) else "loaded")  # (--hypothesis-show-statistics)
    if isinstance(sc, BimodalError):
        assert isinstance(sc, InputError) and (str(folder) in str(sc) or str(sc).startswith(str(path))), sc
    return sc


@settings(FUZZ, max_examples=300)
@given(data=st.data())
def test_mutated_demand_csv_through_the_scenario(data, tmp_path_factory):
    d = _demand_dir(tmp_path_factory.mktemp("demand_csv"))
    (d / "demand.csv").write_bytes(_csv_mutations((d / "demand.csv").read_text("utf-8"), data))
    _demand_outcome(d / "per_node.toml", d)


@settings(FUZZ, max_examples=300)
@given(data=st.data())
def test_mutated_demand_geojson_through_the_scenario(data, tmp_path_factory):
    d = _demand_dir(tmp_path_factory.mktemp("demand_geojson"))
    doc, _ = mutate(json.loads((d / "customers.geojson").read_text("utf-8")), data, values=API_VALUES)
    raw = json.dumps(doc).encode("utf-8")  # NaN and Infinity as Python's json writes them
    if data.draw(st.booleans()):
        raw = _bytes_mutations(raw, data)
    (d / "customers.geojson").write_bytes(raw)
    _demand_outcome(d / "points.toml", d)


@settings(FUZZ, max_examples=60)
@given(data=st.data())
def test_mutated_demand_files_through_the_cli(data, tmp_path_factory, capsys):
    d = _demand_dir(tmp_path_factory.mktemp("demand_cli"))
    if data.draw(st.booleans()):
        (d / "demand.csv").write_bytes(_csv_mutations((d / "demand.csv").read_text("utf-8"), data))
        case = "per_node.toml"
    else:
        doc, _ = mutate(json.loads((d / "customers.geojson").read_text("utf-8")), data)
        (d / "customers.geojson").write_bytes(_bytes_mutations(json.dumps(doc).encode("utf-8"), data)
                                              if data.draw(st.booleans()) else json.dumps(doc).encode("utf-8"))
        case = "points.toml"
    _cli(["solve", str(d / case), "--latency-model", str(MODEL_FILE), "-g", "0.5", "--json"], capsys)


# ------------------------------------------------------------------------------ found by Hypothesis
# Each failing example Hypothesis found, kept as a regular test (the fix is in the reader named).
def test_found_a_key_with_a_line_break_is_named_on_one_line():
    """Hypothesis: a field named '\\r' made the unknown-field message two lines (scenario.py
    now quotes the field and escapes line breaks in every message it raises)."""
    doc = copy.deepcopy(EXAMPLE)
    doc["\r"] = None
    doc["solve"]["a\u2028b"] = 1
    err = _api(lambda: scenario_from_dict(doc, source="doc\n.toml"))
    assert isinstance(err, InputError) and str(err).startswith("doc\\n.toml: unknown field '\\r'")
    bad = copy.deepcopy(MODEL_DOC)
    bad["classes"]["two\nlane"] = 5
    err = _api(lambda: LatencyModel.from_dict(bad, source_path="m.json"))
    assert isinstance(err, InputError) and "two\\nlane" in str(err)


def test_found_an_empty_file_name_names_the_scenario_and_field():
    """Hypothesis: ``network.files.net = ""`` read the scenario's folder and the message named
    the folder, not the scenario; an empty name is refused, and a reader's message is
    prefixed with the scenario it was read for."""
    doc = copy.deepcopy(TINY)
    doc["network"]["files"]["net"] = ""
    err = _api(lambda: scenario_from_dict(doc, source="doc.toml", base_dir=SCENARIO_DATA))
    assert isinstance(err, InputError) and str(err) == "doc.toml: field 'network.files.net' is '', expected a file name"
    doc["network"]["files"]["net"] = "tiny_node.tntp.txt"  # a file, but not a _net file
    err = _api(lambda: scenario_from_dict(doc, source="doc.toml", base_dir=SCENARIO_DATA))
    assert isinstance(err, InputError) and str(err).startswith(f"doc.toml: {SCENARIO_DATA / 'tiny_node.tntp.txt'}:1: ")


@pytest.mark.parametrize("path, value, match", [
    # each of these reached the QP and came back as "QP.P: contains non-finite entries" or a
    # solver's 'unbounded'/'error' (exit 2 or 5, but naming no field); now refused where read
    (("costs", "parcels_per_truck"), 4.382272839024112e-244,
     r"26000 parcels/h at parcels_per_truck = 4.38\d*e-244 are 5.9\d*e\+247 trucks/h, expected at most 1e\+12"),
    (("drone", "speed_km_h"), 1e-300, r"drone_speed_km_h is 1e-300, expected at least 0.01 km/h"),
    (("network", "nodes", 0, "x_km"), 1e15, r"the drone distance to node \d is 1e\+15 km, expected at most 100000 km"),
    (("network", "edges", 0, "length_km"), 1e300, r"edge 0->1 has length 1e\+300 km, expected at most 100000 km"),
    (("network", "edges", 0, "nominal_flow_veh_h"), 1e300, r"edge 0->1 has nominal flow 1e\+300 veh/h, expected at"),
    (("demand", "parcels_h", "1"), 1e300, r"demand of node 1 is 1e\+300 parcels/h, expected at most 1e\+12"),
])
def test_found_extreme_numbers_are_refused_naming_the_field(path, value, match):
    doc = copy.deepcopy(EXAMPLE)
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    parent[path[-1]] = value
    err = _api(lambda: scenario_from_dict(doc, source="doc.toml"))
    assert isinstance(err, InputError) and str(err).startswith("doc.toml: ") and re.search(match, str(err)), err


def test_found_weights_that_overflow_on_an_edge_are_refused():
    bad = copy.deepcopy(MODEL_DOC)
    bad["classes"]["three-lane"]["w"] = [1e300, 1e300, 1e300]
    bad["classes"]["three-lane"]["length_km"] = 1e-300
    model = LatencyModel.from_dict(bad, source_path="m.json")
    sc = scenario_from_dict(copy.deepcopy(EXAMPLE), source="example")
    err = _plan_or_error(sc, model)
    assert isinstance(err, InputError) and re.match(r"m.json: class 'three-lane': weights .* on a 2 km edge "
                                                    r"\(edge 0\) overflow", str(err)), err
