"""Which optimisation problem a plan solves: the link form or a path form, as types.

A user asks for a formulation (SPEC sections 3 and 5): the link form (any road route), or a
path form over a path set: every simple path of at most K edges (the paper's P_K), the k
shortest paths per destination, or a given set. A path form can be *written* as a QP in
several ways with the same optimum (:class:`PathWriting`); which QP variables that gives is
a :mod:`bimodal.layouts` layout, and how it is solved is a :mod:`bimodal.strategies`
strategy.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Union

from .errors import InputError
from .paths import PathSet

__all__ = [
    "PathWriting",
    "LinkForm",
    "AllPaths",
    "KShortestPaths",
    "GivenPaths",
    "Formulation",
    "resolve_formulation",
]


class PathWriting(enum.Enum):
    """How a path form is written as a QP; all give the same optimum (tests check it).

    ``AUTO``: for P_K, solve its link relaxation and keep it with a certificate (every
    decomposed path has at most K edges), else the hop-layered QP; for k shortest or given
    paths, ``LIFTED``. ``HOP_LAYERED``: edge flows per hop on the hop-expanded network, no
    path variables (P_K only). ``LIFTED``: path flows f plus edge flows x = A f (diagonal
    Hessian). ``EXPLICIT``: path flows only, Hessian ``A' diag A`` written out.
    """

    AUTO = "auto"
    HOP_LAYERED = "hop-layered"
    LIFTED = "lifted"
    EXPLICIT = "explicit"


@dataclass(frozen=True)
class LinkForm:
    """The link form (SPEC section 3): trucks on any road route from the hub."""

    name = "link"


@dataclass(frozen=True)
class AllPaths:
    """Every simple hub-rooted path of at most ``max_edges`` edges (the paper's P_K)."""

    max_edges: int
    writing: PathWriting = PathWriting.AUTO
    max_paths: int = 2_000_000  # refuse (PathLimitError) rather than enumerate more
    name = "path"


@dataclass(frozen=True)
class KShortestPaths:
    """The ``k`` shortest free-flow paths from the hub to every destination."""

    k: int
    writing: PathWriting = PathWriting.AUTO
    name = "path"


@dataclass(frozen=True, eq=False)
class GivenPaths:
    """A path set chosen by the caller (e.g. reused across a sweep)."""

    paths: PathSet
    writing: PathWriting = PathWriting.AUTO
    name = "path"


Formulation = Union[LinkForm, AllPaths, KShortestPaths, GivenPaths]
PathForm = (AllPaths, KShortestPaths, GivenPaths)


def resolve_formulation(
    formulation: str | None,
    *,
    default: str,
    max_path_edges: int | None = None,
    k_shortest: int | None = None,
    default_max_path_edges: int = 8,
    default_k_shortest: int | None = None,
    paths: PathSet | None = None,
    path_hessian: str | PathWriting = PathWriting.AUTO,
    max_paths: int = 2_000_000,
) -> Formulation:
    """The :data:`Formulation` meant by the string options of the API and scenario files.

    Parameters
    ----------
    formulation
        ``"link"``, ``"path"`` or None (then ``default``, the scenario's).
    max_path_edges, k_shortest
        Path form: K (every simple path of at most K edges), or the k shortest paths per
        destination instead; each an integer >= 1 or None. Given explicitly they override
        the scenario's defaults ``default_max_path_edges`` and ``default_k_shortest`` (an
        explicit K also overrides a scenario's k); giving both is a conflict.
    paths
        Path form: a given path set (overrides K and k).
    path_hessian
        A :class:`PathWriting` or its value.
    max_paths
        P_K: refuse (:class:`~bimodal.paths.PathLimitError`) rather than enumerate more
        paths; an integer >= 1.

    Raises
    ------
    InputError
        An unknown formulation or writing; a K, k or path limit that is not an integer
        >= 1 (``k_shortest=0`` does not mean "all paths": that is ``k_shortest=None``);
        both K and k; K, k or paths with the link form (which has no path set); a
        hop-layered writing of a path set that is not P_K. The message names the parameter.
    """
    import numbers

    def _count(name: str, value) -> int | None:
        """``value`` as an int >= 1 (None stays None); InputError naming ``name`` otherwise."""
        if value is None:
            return None
        ok = isinstance(value, numbers.Integral) or isinstance(value, numbers.Real) and float(value).is_integer()
        if isinstance(value, bool) or getattr(value, "dtype", None) == bool or not ok or value < 1:
            hint = " (None for every path of at most max_path_edges edges)" if name == "k_shortest" else ""
            raise InputError(f"{name} is {value!r}, expected an integer >= 1{hint}", parameter=name)
        return int(value)

    form = formulation or default
    if form not in ("link", "path"):
        raise InputError(f"formulation is {form!r}, expected 'link' or 'path'", parameter="formulation")
    try:
        writing = PathWriting(path_hessian)
    except ValueError as err:
        choices = ", ".join(w.value for w in PathWriting)
        raise InputError(f"path_hessian is {path_hessian!r}, expected one of {choices}",
                         parameter="path_hessian") from err
    K = _count("max_path_edges", max_path_edges)
    k = _count("k_shortest", k_shortest)
    limit = _count("max_paths", max_paths)
    if form == "link":
        given = [(n, v) for n, v in (("max_path_edges", K), ("k_shortest", k)) if v is not None]
        if given or paths is not None:
            name, value = given[0] if given else ("paths", "a path set")
            whose = "" if formulation else " (the scenario's)"
            raise InputError(f"{name} is {value}, but the formulation is 'link'{whose}, which has no path set; "
                             f"ask for formulation 'path' or drop {name}", parameter=name)
        return LinkForm()
    if paths is not None:
        out: Formulation = GivenPaths(paths, writing)
    else:
        if K is not None and k is not None:
            raise InputError(f"k_shortest is {k} and max_path_edges is {K}: they choose different path sets; "
                             "give one", parameter="k_shortest")
        if k is None and K is None:
            k = _count("k_shortest", default_k_shortest)
        if k is not None:
            out = KShortestPaths(k, writing)
        else:
            K = K if K is not None else _count("max_path_edges", default_max_path_edges)
            out = AllPaths(K, writing, 2_000_000 if limit is None else limit)
    if writing is PathWriting.HOP_LAYERED and not isinstance(out, AllPaths):
        raise InputError(f"path_hessian {writing.value!r} needs the full path set (max_path_edges), "
                         "not k shortest or given paths", parameter="path_hessian")
    return out

