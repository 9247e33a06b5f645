"""Tests of bimodal.formulation: every branch of resolve_formulation, and the frozen types."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bimodal.errors import InputError
from bimodal.formulation import (AllPaths, GivenPaths, KShortestPaths, LinkForm, PathWriting,
                                 resolve_formulation)
from bimodal.paths import PathSet

from conftest import small_scenario


def _paths() -> PathSet:
    sc = small_scenario([(0, 1), (1, 2)], n_nodes=3, demand=[0, 1, 1])
    return PathSet.from_edge_lists(sc.network, 0, [[0], [0, 1]])


# ---------------------------------------------------------------------------- link
@pytest.mark.parametrize("formulation, default", [("link", "path"), (None, "link"), ("", "link")])
def test_link_form(formulation, default):
    out = resolve_formulation(formulation, default=default, default_max_path_edges=3, default_k_shortest=2)
    assert out == LinkForm() and type(out) is LinkForm
    assert out.name == "link"


@pytest.mark.parametrize("formulation, whose", [("link", ""), (None, r" \(the scenario's\)")])
@pytest.mark.parametrize("option", [dict(max_path_edges=3), dict(k_shortest=2), dict(paths="paths")])
def test_link_form_refuses_path_options(formulation, whose, option):
    """The link form has no path set: K, k or paths with it are a conflict, not ignored."""
    if "paths" in option:
        option = dict(paths=_paths())
    name = next(iter(option))
    with pytest.raises(InputError, match=rf"^{name} is .*, but the formulation is 'link'{whose}, which has no "
                                         rf"path set; ask for formulation 'path' or drop {name}$") as info:
        resolve_formulation(formulation, default="link", **option)
    assert info.value.parameter == name


def test_link_form_still_checks_the_writing():
    assert resolve_formulation("link", default="link", path_hessian="explicit") == LinkForm()
    with pytest.raises(InputError, match="path_hessian is 'nope'"):
        resolve_formulation("link", default="link", path_hessian="nope")


# ---------------------------------------------------------------------------- path
def test_path_with_K():
    out = resolve_formulation("path", default="link", max_path_edges=3)
    assert out == AllPaths(3, PathWriting.AUTO, 2_000_000)
    assert out.name == "path"


def test_path_takes_the_scenario_default_K_and_max_paths():
    out = resolve_formulation(None, default="path", default_max_path_edges=5, max_paths=77)
    assert out == AllPaths(5, PathWriting.AUTO, 77)
    # the built-in default K is 8
    assert resolve_formulation("path", default="link") == AllPaths(8)


def test_K_is_made_an_int():
    out = resolve_formulation("path", default="link", max_path_edges=np.int64(4), max_paths=10.0)
    assert type(out.max_edges) is int and type(out.max_paths) is int


def test_k_shortest():
    out = resolve_formulation("path", default="link", k_shortest=4, default_max_path_edges=3)
    assert out == KShortestPaths(4, PathWriting.AUTO)
    assert out.name == "path"


def test_k_shortest_default_of_the_scenario_and_override():
    assert resolve_formulation("path", default="link", default_k_shortest=6) == KShortestPaths(6)
    assert resolve_formulation("path", default="link", k_shortest=2, default_k_shortest=6) == KShortestPaths(2)
    # an explicit K overrides the scenario's k too: the caller asked for P_K
    assert resolve_formulation("path", default="link", max_path_edges=3, default_k_shortest=6) == AllPaths(3)


def test_k_shortest_none_means_all_paths_within_K():
    assert resolve_formulation("path", default="link", max_path_edges=3, k_shortest=None) == AllPaths(3)


@pytest.mark.parametrize("name", ["k_shortest", "max_path_edges", "max_paths"])
@pytest.mark.parametrize("bad", [0, -1, 2.5, True, "3", np.int64(0)])
def test_counts_must_be_integers_of_at_least_one(name, bad):
    """k_shortest=0 used to mean "all paths"; now every count is an integer >= 1 or None."""
    with pytest.raises(InputError, match=rf"^{name} is .*, expected an integer >= 1") as info:
        resolve_formulation("path", default="path", **{name: bad})
    assert info.value.parameter == name


def test_K_and_k_together_are_a_conflict():
    with pytest.raises(InputError, match=r"k_shortest is 4 and max_path_edges is 3: they choose different path "
                                         r"sets; give one") as info:
        resolve_formulation("path", default="link", max_path_edges=3, k_shortest=4)
    assert info.value.parameter == "k_shortest"


def test_given_paths_override_K_and_k():
    ps = _paths()
    out = resolve_formulation("path", default="link", k_shortest=4, paths=ps, path_hessian="explicit")
    assert isinstance(out, GivenPaths) and out.paths is ps and out.writing is PathWriting.EXPLICIT
    out = resolve_formulation("path", default="link", max_path_edges=3, paths=ps,
                              path_hessian="explicit")
    assert isinstance(out, GivenPaths) and out.paths is ps and out.writing is PathWriting.EXPLICIT
    assert out.name == "path"


@pytest.mark.parametrize("writing", list(PathWriting))
def test_every_writing_by_value_and_by_member(writing):
    a = resolve_formulation("path", default="link", max_path_edges=2, path_hessian=writing.value)
    b = resolve_formulation("path", default="link", max_path_edges=2, path_hessian=writing)
    assert a == b == AllPaths(2, writing)


@pytest.mark.parametrize("writing", ["auto", "lifted", "explicit"])
def test_k_shortest_and_given_paths_accept_the_other_writings(writing):
    assert resolve_formulation("path", default="link", k_shortest=2, path_hessian=writing).writing.value == writing
    assert resolve_formulation("path", default="link", paths=_paths(), path_hessian=writing).writing.value == writing


# ---------------------------------------------------------------------------- refusals
@pytest.mark.parametrize("bad", ["links", "Path", "hop", 3])
def test_bad_formulation_is_refused_naming_the_parameter(bad):
    with pytest.raises(InputError) as info:
        resolve_formulation(bad, default="link")
    msg = str(info.value)
    assert msg.startswith("formulation is ") and repr(bad) in msg and "'link' or 'path'" in msg
    assert "--" not in msg


def test_bad_default_formulation_is_refused_too():
    with pytest.raises(InputError, match="formulation is 'paths'"):
        resolve_formulation(None, default="paths")


@pytest.mark.parametrize("bad", ["Lifted", "hop_layered", "", None])
def test_bad_path_hessian_is_refused_naming_the_parameter_and_the_choices(bad):
    with pytest.raises(InputError) as info:
        resolve_formulation("path", default="link", path_hessian=bad)
    msg = str(info.value)
    assert msg.startswith(f"path_hessian is {bad!r}")
    assert "auto, hop-layered, lifted, explicit" in msg
    assert "--" not in msg
    assert isinstance(info.value.__cause__, ValueError)


@pytest.mark.parametrize("how", [dict(k_shortest=3), dict(paths=None, k_shortest=None, default_k_shortest=2)])
def test_hop_layered_k_shortest_is_refused(how):
    with pytest.raises(InputError, match=r"path_hessian 'hop-layered' needs the full path set \(max_path_edges\)"):
        resolve_formulation("path", default="link", path_hessian="hop-layered", **how)


def test_hop_layered_given_paths_is_refused():
    with pytest.raises(InputError, match="not k shortest or given paths"):
        resolve_formulation("path", default="link", path_hessian=PathWriting.HOP_LAYERED, paths=_paths())


def test_hop_layered_P_K_is_accepted():
    out = resolve_formulation("path", default="link", max_path_edges=4, path_hessian="hop-layered")
    assert out == AllPaths(4, PathWriting.HOP_LAYERED)


# ---------------------------------------------------------------------------- the types
@pytest.mark.parametrize("obj, field, value", [
    (AllPaths(3), "max_edges", 4),
    (AllPaths(3), "writing", PathWriting.LIFTED),
    (KShortestPaths(2), "k", 3),
    (GivenPaths(None), "paths", None),  # type: ignore[arg-type]
])
def test_formulations_are_frozen(obj, field, value):
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(obj, field, value)


def test_link_form_is_frozen_and_has_no_fields():
    assert dataclasses.fields(LinkForm) == ()
    with pytest.raises(dataclasses.FrozenInstanceError):
        LinkForm().x = 1  # type: ignore[attr-defined]


def test_equality_and_hashing():
    assert AllPaths(3) == AllPaths(3, PathWriting.AUTO, 2_000_000) != AllPaths(3, PathWriting.LIFTED)
    assert KShortestPaths(3) != AllPaths(3)
    assert len({AllPaths(3), AllPaths(3), KShortestPaths(3), LinkForm(), LinkForm()}) == 3
    ps = _paths()
    # given paths compare by identity (a path set has no value equality)
    assert GivenPaths(ps) != GivenPaths(ps)
    g = GivenPaths(ps)
    assert g == g and hash(g) == hash(g)


def test_name_is_a_class_attribute_not_a_field():
    for cls in (AllPaths, KShortestPaths, GivenPaths):
        assert "name" not in {f.name for f in dataclasses.fields(cls)}
        assert cls.name == "path"
    assert dataclasses.replace(AllPaths(3), writing=PathWriting.HOP_LAYERED).name == "path"


def test_defaults():
    assert AllPaths(3).writing is PathWriting.AUTO and AllPaths(3).max_paths == 2_000_000
    assert KShortestPaths(3).writing is PathWriting.AUTO
    assert GivenPaths(_paths()).writing is PathWriting.AUTO
    assert [w.value for w in PathWriting] == ["auto", "hop-layered", "lifted", "explicit"]


@pytest.mark.parametrize("call", ["plan", "build_problem"])
def test_the_api_refuses_k_shortest_zero(call):
    """``plan(k_shortest=0)`` used to mean "all paths"; it is refused, naming the parameter."""
    import bimodal.planner
    import bimodal.problem
    from conftest import unit_model

    sc = small_scenario([(0, 1), (1, 2)], n_nodes=3, demand=[0, 1, 1])
    fn = getattr(bimodal.planner if call == "plan" else bimodal.problem, call)
    with pytest.raises(InputError, match=r"^k_shortest is 0, expected an integer >= 1") as info:
        fn(sc, unit_model(), gamma=0.5, formulation="path", k_shortest=0)
    assert info.value.parameter == "k_shortest"
