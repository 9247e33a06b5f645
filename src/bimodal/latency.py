"""Edge latency models: per-class weights fitted with SUMO (SPEC sections 2, 6 and 9).

A latency model maps a road class to the weights ``w = (w0, w1, w2)`` of

    l(x) = w0 + w1 * x + w2 * (x + f0)        [hours]

on a simulated road of length ``length_km``; an edge of length ``len_e`` uses
``w * len_e / length_km``. Units: ``w0`` in hours, ``w1`` and ``w2`` in hours per veh/h.

Which latency the planner charges is a :class:`LatencyKind` (SPEC section 9):

* ``paper``: the all-vehicle plane ``w`` for delivering trucks and nominal traffic alike
  (SPEC section 2, the paper's model);
* ``per-type``: the trucks' plane ``w_truck`` in LR and the cars' plane ``w_car`` in LS;
* ``max-of-planes``: ``l(x) = max_k (w0_k + w1_k x + w2_k (x + f0))`` per vehicle type
  (``piecewise.truck_planes`` / ``car_planes``, else the all-vehicle ``piecewise.planes``),
  a second-order cone program.
* ``per-type-edge-stop``: ``per-type`` with the trucks' stop charged once per edge. On the
  calibration road a truck stops once (SPEC section 6), so its intercept ``w0T`` holds the
  stop, the braking and the accelerating, which the cars' ``w0C`` does not; scaling ``w0T``
  by ``len_e / length_km`` charges that stop len_e / length_km times on an edge. Here the
  extra ``d = w0T - w0C`` (>= 0, :meth:`ClassLatency.stop_h`) is charged once per edge
  and the rest of the plane scales with length: ``w0_e = (w0T - d) len_e / L + d``. One
  stop per edge is what SPEC section 10's validation simulates, and what SUMO measured on
  Sioux Falls (a truck's edge time exceeds a car's by a constant 87-92 s whatever the
  edge's length, docs/validation.md). A deviation from SPEC section 2's length scaling,
  for the trucks' intercept only, selected by name; still a QP (a linear term).
* ``max-of-planes-edge-stop``: ``max-of-planes`` with the same change, the stop
  ``max_k w0T_k - max_k w0C_k`` (the difference at zero flow) once per edge; a cone program.
* ``per-type-edge-stop-flow``: ``per-type-edge-stop`` with the truck-flow terms ``w1T x`` and
  ``w1C x`` once per edge too. On the calibration road they are the delay that stopping
  trucks cause (the trucks behind a stopped truck, the cars that change lanes around it), a
  delay per stop; a truck stops once per edge, so it does not grow with the edge's length
  (at x trucks/h a long edge has x stops per hour, as the calibration road had), while the
  total-flow terms ``w2 (x + f0)`` (car following) and the rest of ``w0`` stay per km:
  ``l_e = (w0 - d) len_e / L + d + w1 x + w2 (x + f0) len_e / L``; still a QP. In SUMO on
  Sioux Falls its edge times are the closest, but its plans put more trucks on the hub's
  two-lane roads and queue there without drones (docs/validation.md "Stops per edge, their
  delay too"): selectable, not the default.

A model selects one (:meth:`LatencyModel.with_latency`); by default the document's
``planner_latency``, else ``per-type`` when every class carries both planes, else ``paper``.

How the planner treats a class's fit domain is a :class:`FitDomainUse`
(:meth:`LatencyModel.with_fit_domain`; the document's ``planner_fit_domain``, default
``auto``): ``stay`` keeps every edge's truck flow within the domain's truck flow per km
times the edge's length (the stop density the calibration road saw: each truck stops once
per edge), ``extrapolate`` plans anywhere and flags the edges outside (the paper's), ``auto``
stays where the network leaves room for it and otherwise extrapolates (the plan says so).

The model is stored as JSON (schema ``bimodal.latency-model/2``; ``/1``, without the
per-type fields and ``planner_latency``, is still read)::

    {
      "schema": "bimodal.latency-model/2",
      "units": {...},
      "planner_latency": "per-type",                                # optional
      "planner_fit_domain": "auto",                                 # optional: stay, extrapolate
      "classes": {
        "two-lane": {
          "length_km": 0.5,
          "w": [w0_h, w1_h_per_veh_h, w2_h_per_veh_h],               # all vehicles
          "w_truck": [...], "w_car": [...],                          # optional (both or none)
          "fit": {"r2": .., "rmse_h": .., "n_points": ..,
                  "domain": {"max_total_flow_veh_h": .., "max_truck_flow_veh_h": ..,
                             "latency_multiple": 2.0, "free_flow_latency_h": ..,
                             "max_truck_flow_veh_h_per_km": ..}},           # optional
          "piecewise": {"planes": [[w0, w1, w2], ...], "truck_planes": [...],
                        "car_planes": [...], "r2": ..}               # optional
        },
        ...
      },
      "provenance": {"source": "sumo-calibration", ...}
    }

Only ``length_km`` and ``w`` are required per class; ``fit`` (with its domain) is what lets
the planner flag edges whose flows leave the fitted regime.
"""

from __future__ import annotations

import difflib
import enum
import json
import math
import numbers
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Mapping

import numpy as np

from .errors import LatencyModelError
from .network import FrozenDict, freeze, thaw

__all__ = [
    "SCHEMA",
    "SCHEMAS",
    "LatencyKind",
    "FitDomainUse",
    "EdgeLatency",
    "ClassLatency",
    "FitDomain",
    "LatencyModel",
    "default_latency_model",
    "DEFAULT_MODEL_RESOURCE",
]

SCHEMA = "bimodal.latency-model/2"
#: Every schema this module reads: /1 is /2 without the per-type fields and ``planner_latency``.
SCHEMAS = ("bimodal.latency-model/1", SCHEMA)
DEFAULT_MODEL_RESOURCE = "latency-model.json"

UNITS = {
    "length_km": "km",
    "w0": "h",
    "w1": "h per veh/h of stopping-truck flow",
    "w2": "h per veh/h of total flow (trucks + nominal)",
}


DOMAIN_KEYS = ("max_total_flow_veh_h", "max_truck_flow_veh_h", "latency_multiple", "free_flow_latency_h",
               "max_total_flow_veh_h_per_km", "max_truck_flow_veh_h_per_km")
#: Fields of the document, of a class and of a class's fit that have a meaning (a fit may
#: hold further diagnostics of the calibration, kept as they are).
TOP_KEYS = ("schema", "units", "planner_latency", "planner_fit_domain", "classes", "provenance")
CLASS_KEYS = ("length_km", "w", "w_truck", "w_car", "w_s", "fit", "piecewise")
#: Fields that schema /1 does not have.
V2_TOP_KEYS = ("planner_latency", "planner_fit_domain")
V2_CLASS_KEYS = ("w_truck", "w_car")
#: The planes of ``piecewise``: all vehicles, delivering trucks, nominal traffic.
PIECE_KEYS = ("planes", "truck_planes", "car_planes")

Plane = tuple[float, float, float]


class LatencyKind(enum.Enum):
    """Which latency the planner charges (SPEC sections 2 and 9)."""

    PAPER = "paper"                    # the all-vehicle plane, for trucks and cars alike
    PER_TYPE = "per-type"              # the trucks' plane in LR, the cars' plane in LS
    MAX_OF_PLANES = "max-of-planes"    # a maximum of planes per vehicle type (a cone program)
    #: per-type with the trucks' stop (w0T - w0C) charged once per edge instead of per km
    PER_TYPE_EDGE_STOP = "per-type-edge-stop"
    #: max-of-planes with the trucks' stop (max_k w0T_k - max_k w0C_k) once per edge (a cone program)
    MAX_OF_PLANES_EDGE_STOP = "max-of-planes-edge-stop"
    #: per-type-edge-stop with the truck-flow terms (w1T x, w1C x: the stopping trucks' delay) once per edge
    PER_TYPE_EDGE_STOP_FLOW = "per-type-edge-stop-flow"

    @property
    def is_cone(self) -> bool:
        """A maximum of planes: the planner solves a second-order cone program."""
        return self in (LatencyKind.MAX_OF_PLANES, LatencyKind.MAX_OF_PLANES_EDGE_STOP)

    @property
    def stop_per_edge(self) -> bool:
        """The trucks' stop charged once per edge (its share of w0T not scaled by length)."""
        return self in (LatencyKind.PER_TYPE_EDGE_STOP, LatencyKind.MAX_OF_PLANES_EDGE_STOP,
                        LatencyKind.PER_TYPE_EDGE_STOP_FLOW)

    @property
    def truck_flow_per_edge(self) -> bool:
        """The truck-flow terms (w1 x, the delay of stopping trucks) charged once per edge, not per km."""
        return self is LatencyKind.PER_TYPE_EDGE_STOP_FLOW

    @property
    def per_type(self) -> bool:
        """One trucks' and one cars' plane per class (``w_truck``, ``w_car``)."""
        return self in (LatencyKind.PER_TYPE, LatencyKind.PER_TYPE_EDGE_STOP, LatencyKind.PER_TYPE_EDGE_STOP_FLOW)

    @classmethod
    def parse(cls, value: "LatencyKind | str", parameter: str = "latency") -> "LatencyKind":
        """``value`` as a kind (a kind or its name), or a :class:`LatencyModelError` naming ``parameter``."""
        return _parse_member(cls, value, parameter)


class FitDomainUse(enum.Enum):
    """How the planner treats the latency fit's domain (SPEC section 6's "fit domain")."""

    #: every edge's truck flow within the domain (a bound per edge); infeasible if the
    #: network leaves no room for it
    STAY = "stay"
    #: plan anywhere; the edges outside the domain are flagged (the paper's)
    EXTRAPOLATE = "extrapolate"
    #: stay where the network leaves room for it, else extrapolate (the plan's strategy says which)
    AUTO = "auto"

    @classmethod
    def parse(cls, value: "FitDomainUse | str", parameter: str = "fit_domain") -> "FitDomainUse":
        """``value`` as a use (a use or its name), or a :class:`LatencyModelError` naming ``parameter``."""
        return _parse_member(cls, value, parameter)


def _parse_member(cls: type[enum.Enum], value: Any, parameter: str) -> Any:
    """``value`` as a member of ``cls`` (a member or its value), or a :class:`LatencyModelError`
    naming ``parameter`` and the values allowed."""
    if isinstance(value, cls):
        return value
    try:
        return cls(value)
    except ValueError:
        raise LatencyModelError(f"{parameter}: expected one of {', '.join(k.value for k in cls)}, got {value!r}",
                                parameter=parameter, value=value) from None


@dataclass(frozen=True, eq=False)
class EdgeLatency:
    """Per-edge latency of delivering trucks and of nominal traffic, as a maximum of planes.

    ``truck`` and ``car`` have shape (n_edges, K, 3) (w0 [h], w1, w2 [h per veh/h]); an
    affine kind has K = 1. Built by :meth:`LatencyModel.edge_latency` (or :meth:`of_weights`
    for the paper's single plane), read-only.
    """

    kind: LatencyKind
    truck: np.ndarray
    car: np.ndarray

    def __post_init__(self) -> None:
        for a in (self.truck, self.car):
            a.flags.writeable = False

    @classmethod
    def of_weights(cls, weights: np.ndarray) -> "EdgeLatency":
        """The paper's latency: one all-vehicle plane per edge, ``weights`` of shape (n_edges, 3)."""
        w = np.array(weights, dtype=float)[:, None, :]
        return cls(LatencyKind.PAPER, w, w)

    @property
    def is_affine(self) -> bool:
        """One plane per edge and vehicle type, and a kind written as a QP (not a cone program)."""
        return not self.kind.is_cone

    @property
    def truck_plane(self) -> np.ndarray:
        """The trucks' plane (n_edges, 3) of an affine kind."""
        return self._plane(self.truck)

    @property
    def car_plane(self) -> np.ndarray:
        """The cars' plane (n_edges, 3) of an affine kind."""
        return self._plane(self.car)

    def _plane(self, w: np.ndarray) -> np.ndarray:
        if w.shape[1] != 1:
            raise LatencyModelError(f"latency: {self.kind.value} has {w.shape[1]} planes per edge, not one",
                                    parameter="latency", value=self.kind.value)
        return w[:, 0, :]

    @staticmethod
    def _max(w: np.ndarray, x: np.ndarray, f0: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        f0 = np.asarray(f0, dtype=float)
        if w.shape[1] == 1:  # one plane (every plan of an affine kind): no maximum, the same bits
            return w[:, 0, 0] + w[:, 0, 1] * x + w[:, 0, 2] * (x + f0)
        x = x[:, None]
        return (w[:, :, 0] + w[:, :, 1] * x + w[:, :, 2] * (x + f0[:, None])).max(axis=1)

    def truck_h(self, x_veh_h: np.ndarray, f0_veh_h: np.ndarray) -> np.ndarray:
        """l^T_e(x_e), hours: the latency of a delivering truck on each edge."""
        return self._max(self.truck, x_veh_h, f0_veh_h)

    def car_h(self, x_veh_h: np.ndarray, f0_veh_h: np.ndarray) -> np.ndarray:
        """l^C_e(x_e), hours: the latency of a nominal vehicle on each edge."""
        return self._max(self.car, x_veh_h, f0_veh_h)

    def truck_and_car_h(self, x_veh_h: np.ndarray, f0_veh_h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(:meth:`truck_h`, :meth:`car_h`), computed once where both types share their planes
        (the paper's latency: the same array)."""
        truck = self.truck_h(x_veh_h, f0_veh_h)
        return truck, (truck if self.car is self.truck else self.car_h(x_veh_h, f0_veh_h))


W_S_KEYS = ("w0_s", "w1_s_per_veh_h", "w2_s_per_veh_h")


@dataclass(frozen=True)
class FitDomain:
    """The flows a class's fit was made on; outside it the plan extrapolates the fit.

    Flows are numbers > 0 (veh/h on the simulated road), the latency multiple > 0 and the
    free-flow latency >= 0 (h), each finite; checked on construction.
    ``max_truck_flow_veh_h_per_km`` is the truck flow per km of road (SPEC section 6: the
    domain per unit length); None: ``max_truck_flow_veh_h`` over the road's length
    (:meth:`ClassLatency.max_truck_flow_veh_h_per_km`).
    """

    max_total_flow_veh_h: float
    max_truck_flow_veh_h: float
    latency_multiple: float | None = None
    free_flow_latency_h: float | None = None
    max_truck_flow_veh_h_per_km: float | None = None

    def __post_init__(self) -> None:
        for name, optional, lo, strict in (("max_total_flow_veh_h", False, 0.0, True),
                                           ("max_truck_flow_veh_h", False, 0.0, True),
                                           ("latency_multiple", True, 0.0, True),
                                           ("free_flow_latency_h", True, 0.0, False),
                                           ("max_truck_flow_veh_h_per_km", True, 0.0, True)):
            v = getattr(self, name)
            if v is None and optional:
                continue
            if not (_is_number(v) and math.isfinite(v) and (v > lo if strict else v >= lo)):
                raise LatencyModelError(f"fit domain: {name} is {v!r}, expected a finite number "
                                        f"{'>' if strict else '>='} {lo:g}")
            object.__setattr__(self, name, float(v))


@dataclass(frozen=True)
class ClassLatency:
    """Latency weights of one road class on a simulated road of ``length_km``.

    ``w`` is the all-vehicle plane (the paper's); ``w_truck`` and ``w_car`` the planes of
    delivering trucks and of nominal traffic fitted on the same runs (both or neither);
    ``planes``, ``truck_planes``, ``car_planes`` the convex piecewise-linear latency (a
    maximum of planes) of all vehicles, trucks and cars (each optional). Validated on
    construction (every plane three finite numbers >= 0 with ``w1 + w2 > 0``, ``length_km``
    finite and > 0); planes are kept as tuples of floats and ``fit`` deeply frozen.
    """

    name: str
    length_km: float
    w: Plane
    domain: FitDomain | None = None
    fit: Mapping[str, Any] = field(default_factory=dict)
    w_truck: Plane | None = None
    w_car: Plane | None = None
    planes: tuple[Plane, ...] | None = None
    truck_planes: tuple[Plane, ...] | None = None
    car_planes: tuple[Plane, ...] | None = None

    def __post_init__(self) -> None:
        problem = _class_problem(self)
        if problem:
            raise LatencyModelError(f"class {self.name!r}: {problem}")
        object.__setattr__(self, "length_km", float(self.length_km))
        object.__setattr__(self, "w", tuple(float(v) for v in self.w))
        for name in ("w_truck", "w_car"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        for name in PIECE_KEYS:
            if getattr(self, name) is not None:
                object.__setattr__(self, name, tuple(tuple(float(v) for v in p) for p in getattr(self, name)))
        object.__setattr__(self, "fit", freeze(dict(self.fit or {})))

    @property
    def w_per_km(self) -> np.ndarray:
        """Weights per km of road: ``w / length_km``."""
        return np.asarray(self.w, dtype=float) / self.length_km

    @property
    def max_truck_flow_veh_h_per_km(self) -> float | None:
        """The fit domain's truck flow per km of road (None without a domain): the
        calibration road's stop density, since every truck stops once on it."""
        if self.domain is None:
            return None
        per_km = self.domain.max_truck_flow_veh_h_per_km
        return per_km if per_km is not None else self.domain.max_truck_flow_veh_h / self.length_km

    def carries(self, kind: LatencyKind) -> bool:
        """Whether the class has the planes ``kind`` needs."""
        if kind.per_type:
            return self.w_truck is not None and self.w_car is not None
        if kind.is_cone:
            return self.planes is not None or (self.truck_planes is not None and self.car_planes is not None)
        return True

    def stop_h(self, kind: LatencyKind) -> float:
        """A delivering truck's extra free-flow time at its stop on the calibration road
        (the stop, braking, accelerating), hours, which ``kind`` charges once per edge: the
        trucks' minus the cars' latency at zero flow (``w0T - w0C``; for maxima of planes
        ``max_k w0T_k - max_k w0C_k``), >= 0; 0 for kinds that scale every weight by length."""
        if not kind.stop_per_edge:
            return 0.0
        trucks, cars = self.planes_of(kind)
        return max(0.0, max(p[0] for p in trucks) - max(p[0] for p in cars))

    def planes_of(self, kind: LatencyKind) -> tuple[tuple[Plane, ...], tuple[Plane, ...]]:
        """The trucks' and the cars' planes under ``kind`` (one plane each for an affine kind)."""
        if not self.carries(kind):
            raise LatencyModelError(f"class {self.name!r}: no planes for latency {kind.value!r} "
                                    f"(the class carries {', '.join(k.value for k in LatencyKind if self.carries(k))})",
                                    parameter="latency", value=kind.value)
        if kind.per_type:
            return (self.w_truck,), (self.w_car,)
        if kind.is_cone:
            return self.truck_planes or self.planes, self.car_planes or self.planes
        return (self.w,), (self.w,)


def _plane_problem(name: str, raw_w: Any) -> str:
    """What is wrong with one plane ``name`` ("" if nothing): 3 finite numbers >= 0, w1 + w2 > 0."""
    if isinstance(raw_w, (str, bytes)) or not hasattr(raw_w, "__len__") or len(raw_w) != 3 \
            or not all(_is_number(v) and math.isfinite(v) for v in raw_w):
        return f"{name} must be 3 finite numbers, got {raw_w!r}"
    w = [float(v) for v in raw_w]
    if min(w) < 0:
        return f"weights must be >= 0 (latency cannot fall with flow), got {name}={w}"
    if w[1] + w[2] <= 0:
        return f"w1 + w2 must be > 0 for a convex problem, got {name}={w}"
    return ""


def _class_problem(c: Any) -> str:
    """What is wrong with a class's weights ("" if nothing)."""
    if not isinstance(c.name, str) or not c.name:
        return f"the name must be a non-empty string, got {c.name!r}"
    problem = _plane_problem("w", c.w)
    if problem:
        return problem
    if (getattr(c, "w_truck", None) is None) != (getattr(c, "w_car", None) is None):
        return "w_truck and w_car come together (both planes of the same runs), got one of them"
    for name in ("w_truck", "w_car"):
        if getattr(c, name, None) is not None:
            problem = _plane_problem(name, getattr(c, name))
            if problem:
                return problem
    for name in PIECE_KEYS:
        ps = getattr(c, name, None)
        if ps is None:
            continue
        if isinstance(ps, (str, bytes)) or not hasattr(ps, "__len__") or len(ps) == 0:
            return f"{name} must be a non-empty list of planes [w0, w1, w2], got {ps!r}"
        for k, p in enumerate(ps):
            problem = _plane_problem(f"{name}[{k}]", p)
            if problem:
                return problem
    if not (_is_number(c.length_km) and math.isfinite(c.length_km) and c.length_km > 0):
        return f"length_km must be > 0, got {c.length_km!r}"
    if c.domain is not None and not isinstance(c.domain, FitDomain):
        return f"domain must be a FitDomain or None, got {c.domain!r}"
    if c.fit is not None and not isinstance(c.fit, Mapping):
        return f"fit must be a mapping, got {c.fit!r}"
    return ""


@dataclass(frozen=True)
class LatencyModel:
    """Per-class latency weights, validated on construction.

    The model is deeply frozen: ``classes`` is a read-only mapping of (frozen, validated)
    :class:`ClassLatency`, ``provenance`` and ``raw`` read-only copies (:func:`thaw` gives
    plain ones; :meth:`to_dict` the JSON document). A class can therefore not be replaced
    by one that was never checked (negative weights, say).

    Parameters
    ----------
    classes
        Road-class name -> :class:`ClassLatency`.
    provenance
        Where the weights come from (``source`` is ``"sumo-calibration"`` for the shipped
        model; anything else, for instance ``"test"``, is not presented as calibrated).
    source_path
        The file the model was read from, if any (for messages).
    """

    classes: Mapping[str, ClassLatency]
    provenance: Mapping[str, Any] = field(default_factory=dict)
    source_path: str | None = None
    raw: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)
    #: The latency the planner charges; None: the document's ``planner_latency``, else
    #: ``per-type`` where every class carries both planes, else ``paper`` (:attr:`latency`).
    selected: LatencyKind | None = None
    #: How the planner treats the fit domain; None: the document's ``planner_fit_domain``,
    #: else ``auto`` (:attr:`fit_domain`).
    selected_fit_domain: FitDomainUse | None = None

    def __post_init__(self) -> None:
        where = self.source_path or "latency model"
        if self.selected is not None and not isinstance(self.selected, LatencyKind):
            raise LatencyModelError(f"{where}: selected must be a LatencyKind or None, got {self.selected!r}",
                                    parameter="latency", value=self.selected)
        if self.selected_fit_domain is not None and not isinstance(self.selected_fit_domain, FitDomainUse):
            raise LatencyModelError(f"{where}: selected_fit_domain must be a FitDomainUse or None, got "
                                    f"{self.selected_fit_domain!r}", parameter="fit_domain",
                                    value=self.selected_fit_domain)
        if not isinstance(self.classes, Mapping) or not self.classes:
            raise LatencyModelError(f"{where}: no road classes")
        for name, c in self.classes.items():
            if not isinstance(c, ClassLatency):
                raise LatencyModelError(f"{where}: class {name!r} is {type(c).__name__}, expected a ClassLatency")
            problem = _class_problem(c)  # a ClassLatency checks itself; this names the file too
            if problem:
                raise LatencyModelError(f"{where}: class {name!r}: {problem}")
            if c.name != name:
                raise LatencyModelError(f"{where}: class {name!r} holds the weights of class {c.name!r}")
        if not isinstance(self.provenance, Mapping):
            raise LatencyModelError(f"{where}: provenance must be a mapping, got {self.provenance!r}")
        object.__setattr__(self, "classes", FrozenDict(self.classes))
        object.__setattr__(self, "provenance", freeze(self.provenance))
        object.__setattr__(self, "raw", freeze(self.raw or {}))
        self._check_carries(self.latency, where)

    def _check_carries(self, kind: LatencyKind, where: str) -> None:
        lacking = [n for n, c in self.classes.items() if not c.carries(kind)]
        if lacking:
            raise LatencyModelError(
                f"{where}: latency is {kind.value!r}, whose planes class(es) {lacking} do not carry "
                f"(the model carries {', '.join(k.value for k in self.kinds())})", parameter="latency",
                value=kind.value)

    # ------------------------------------------------------------------ the latency charged
    def kinds(self) -> tuple[LatencyKind, ...]:
        """The latency kinds every class of the model carries the planes of."""
        return tuple(k for k in LatencyKind if all(c.carries(k) for c in self.classes.values()))

    @property
    def default_latency(self) -> LatencyKind:
        """The document's ``planner_latency``, else ``per-type`` where every class carries both
        planes, else ``paper``."""
        named = self.raw.get("planner_latency") if self.raw else None
        if named is not None:
            return LatencyKind(named)
        return LatencyKind.PER_TYPE if LatencyKind.PER_TYPE in self.kinds() else LatencyKind.PAPER

    @property
    def latency(self) -> LatencyKind:
        """The latency the planner charges with this model."""
        return self.selected if self.selected is not None else self.default_latency

    @property
    def default_fit_domain(self) -> FitDomainUse:
        """The document's ``planner_fit_domain``, else ``auto``."""
        named = self.raw.get("planner_fit_domain") if self.raw else None
        return FitDomainUse(named) if named is not None else FitDomainUse.AUTO

    @property
    def fit_domain(self) -> FitDomainUse:
        """How the planner treats the fit domain with this model."""
        return self.selected_fit_domain if self.selected_fit_domain is not None else self.default_fit_domain

    def with_fit_domain(self, use: "FitDomainUse | str | None") -> "LatencyModel":
        """The same model with the fit domain used as ``use`` (a :class:`FitDomainUse` or its
        name; None: the model's default). Raises a :class:`LatencyModelError` naming
        ``fit_domain`` for an unknown name."""
        if use is None:
            return self
        return replace(self, selected_fit_domain=FitDomainUse.parse(use))

    def with_latency(self, latency: "LatencyKind | str | None") -> "LatencyModel":
        """The same model charging ``latency`` (a :class:`LatencyKind` or its name; None: the
        model's default).

        Raises
        ------
        LatencyModelError
            An unknown name, or a class without the planes it needs (naming ``latency``).
        """
        if latency is None:
            return self
        kind = LatencyKind.parse(latency)
        self._check_carries(kind, self.source_path or "latency model")
        return replace(self, selected=kind)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_weights(
        cls,
        weights: Mapping[str, tuple[float, float, float]],
        lengths_km: Mapping[str, float],
        provenance: Mapping[str, Any] | None = None,
        *,
        truck_weights: Mapping[str, tuple[float, float, float]] | None = None,
        car_weights: Mapping[str, tuple[float, float, float]] | None = None,
        planes: Mapping[str, Any] | None = None,
    ) -> "LatencyModel":
        """Build a model from plain weights (tests, what-if studies): the all-vehicle plane
        per class, optionally the trucks' and cars' planes (``truck_weights``, ``car_weights``)
        and the all-vehicle maximum of planes (``planes``: class -> list of planes)."""
        missing = [n for n in weights if n not in lengths_km]
        if missing:
            raise LatencyModelError(f"latency model: no length_km for class(es) {missing}")
        classes = {
            name: ClassLatency(name=name, length_km=lengths_km[name],
                               w=tuple(w) if isinstance(w, (list, tuple, np.ndarray)) else w,
                               **{k: (None if v.get(name) is None else tuple(map(tuple, v[name])) if k == "planes"
                                      else tuple(v[name]))
                                  for k, v in (("w_truck", truck_weights or {}), ("w_car", car_weights or {}),
                                               ("planes", planes or {}))})
            for name, w in weights.items()
        }
        return cls(classes=classes, provenance=dict(provenance or {"source": "user"}))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source_path: str | None = None) -> "LatencyModel":
        """Validate a parsed latency-model document (the schema in this module's docstring).

        Every field is checked for its type and range, unknown fields are refused (with the
        nearest valid name), and ``w_s`` (the weights in seconds, if given) must agree
        with ``w``. The message names the file and the field, on one line.
        """
        try:
            return cls._from_dict(data, source_path)
        except LatencyModelError as err:
            one_line(err)
            raise

    @classmethod
    def _from_dict(cls, data: Mapping[str, Any], source_path: str | None) -> "LatencyModel":
        where = source_path or "latency model"
        if not isinstance(data, Mapping):
            raise LatencyModelError(f"{where}: expected a JSON object")
        _known(where, "", data, TOP_KEYS)
        if data.get("schema") not in SCHEMAS:
            raise LatencyModelError(f"{where}: field 'schema' must be {SCHEMA!r} (or {SCHEMAS[0]!r}), "
                                    f"got {data.get('schema')!r}")
        v1 = data.get("schema") == SCHEMAS[0]
        if v1:
            for k in V2_TOP_KEYS:
                if k in data:
                    raise LatencyModelError(f"{where}: field {k!r} needs schema {SCHEMA!r}, the document says "
                                            f"{SCHEMAS[0]!r}")
        for key, kinds in (("planner_latency", LatencyKind), ("planner_fit_domain", FitDomainUse)):
            named = data.get(key)
            if named is not None and (not isinstance(named, str) or named not in {k.value for k in kinds}):
                raise LatencyModelError(f"{where}: field {key!r} is {named!r}, expected one of "
                                        f"{', '.join(k.value for k in kinds)}")
        units = data.get("units")
        if units is not None:
            if not isinstance(units, Mapping):
                raise LatencyModelError(f"{where}: field 'units' must be an object, got {units!r}")
            _known(where, "units.", units, tuple(UNITS))
            for k, v in units.items():
                if v != UNITS[k]:
                    raise LatencyModelError(f"{where}: field 'units.{k}' is {v!r}, expected {UNITS[k]!r} "
                                            "(the schema's only unit)")
        raw_classes = data.get("classes")
        if not isinstance(raw_classes, Mapping) or not raw_classes:
            raise LatencyModelError(f"{where}: field 'classes' must be a non-empty object")
        classes: dict[str, ClassLatency] = {}
        for name, c in raw_classes.items():
            if v1 and isinstance(c, Mapping):
                for k in V2_CLASS_KEYS:
                    if k in c:
                        raise LatencyModelError(f"{where}: field 'classes.{name}.{k}' needs schema {SCHEMA!r}, the "
                                                f"document says {SCHEMAS[0]!r}")
            classes[name] = _class_from_dict(where, name, c)
        prov = data.get("provenance") or {}
        if not isinstance(prov, Mapping):
            raise LatencyModelError(f"{where}: field 'provenance' must be an object")
        return cls(classes=classes, provenance=dict(prov), source_path=source_path, raw=dict(data))

    @classmethod
    def load(cls, path: str | Path) -> "LatencyModel":
        """Read and validate a latency-model JSON file."""
        try:
            return cls._load(path)
        except LatencyModelError as err:
            one_line(err)
            raise

    @classmethod
    def _load(cls, path: str | Path) -> "LatencyModel":
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as err:
            raise LatencyModelError(f"{p}: cannot read latency model ({err.strerror})") from err
        except UnicodeDecodeError as err:
            raise LatencyModelError(f"{p}: not UTF-8 text (byte {err.start}: {err.reason}); "
                                    "a latency model is a UTF-8 JSON file") from err
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise LatencyModelError(f"{p}: line {err.lineno}: not valid JSON ({err.msg})") from err
        except RecursionError as err:
            raise LatencyModelError(f"{p}: not a latency model (JSON nested too deeply)") from err
        return cls.from_dict(data, source_path=str(p))

    # ------------------------------------------------------------------ use
    @property
    def is_calibrated(self) -> bool:
        """True when the weights come from a SUMO calibration run."""
        return self.provenance.get("source") == "sumo-calibration"

    def class_names(self) -> tuple[str, ...]:
        return tuple(self.classes)

    def edge_weights(self, class_names: tuple[str, ...], edge_class: np.ndarray, length_km: np.ndarray) -> np.ndarray:
        """Per-edge weights, shape (n_edges, 3): the class weights scaled by ``len_e / L_class``.

        Parameters
        ----------
        class_names
            Names of the network's classes; ``edge_class`` indexes into it.
        edge_class
            Integer class index per edge.
        length_km
            Edge lengths, km.
        """
        missing = [c for c in class_names if c not in self.classes]
        if missing:
            raise LatencyModelError(
                f"{self.source_path or 'latency model'}: no weights for road class(es) {missing}; "
                f"the model has {sorted(self.classes)}"
            )
        # w_per_km of every class at once (two arrays, not one per class; the same bits)
        classes = [self.classes[c] for c in class_names]
        per_km = (np.array([c.w for c in classes], dtype=float).reshape(len(classes), 3)
                  / np.array([c.length_km for c in classes], dtype=float)[:, None])
        with np.errstate(over="ignore"):
            w = per_km[edge_class] * np.asarray(length_km, dtype=float)[:, None]
        if not np.isfinite(w).all():
            e = int(np.flatnonzero(~np.all(np.isfinite(w), axis=1))[0])
            c = class_names[int(edge_class[e])]
            raise LatencyModelError(
                f"{self.source_path or 'latency model'}: class {c!r}: weights {list(self.classes[c].w)} on a "
                f"{float(np.asarray(length_km)[e]):g} km edge (edge {e}) overflow (expected weights and lengths "
                "whose product is finite)")
        return w

    def edge_latency(self, class_names: tuple[str, ...], edge_class: np.ndarray,
                     length_km: np.ndarray, *, weights: np.ndarray | None = None) -> EdgeLatency:
        """Per-edge planes of delivering trucks and nominal traffic under :attr:`latency`,
        scaled by ``len_e / L_class`` (arguments as for :meth:`edge_weights`; ``weights``:
        what :meth:`edge_weights` returned for them, if the caller has it, so that every
        plan does not compute and check the all-vehicle planes twice)."""
        kind = self.latency
        if weights is None:
            weights = self.edge_weights(class_names, edge_class, length_km)  # also checks classes and overflow
        if kind is LatencyKind.PAPER:
            return EdgeLatency.of_weights(weights)
        length = np.asarray(length_km, dtype=float)
        out = []
        for t in (0, 1):
            per_class = [np.asarray(self.classes[c].planes_of(kind)[t], dtype=float) / self.classes[c].length_km
                         for c in class_names]
            k = max(len(p) for p in per_class)
            # a class with fewer planes repeats its last one (the maximum is unchanged)
            stack = np.stack([np.concatenate([p, np.repeat(p[-1:], k - len(p), axis=0)]) for p in per_class])
            with np.errstate(over="ignore"):
                w = stack[edge_class] * length[:, None, None]
            if not np.all(np.isfinite(w)):
                e = int(np.flatnonzero(~np.all(np.isfinite(w), axis=(1, 2)))[0])
                raise LatencyModelError(
                    f"{self.source_path or 'latency model'}: class {class_names[int(edge_class[e])]!r}: the "
                    f"{('trucks', 'cars')[t]}' planes on a {float(length[e]):g} km edge (edge {e}) overflow "
                    "(expected weights and lengths whose product is finite)")
            if kind.truck_flow_per_edge:  # w1 x once per edge: the class's w1, not scaled by length
                lc = np.array([self.classes[c].length_km for c in class_names])[edge_class]
                w[:, :, 1] = stack[edge_class][:, :, 1] * lc[:, None]
            out.append(w)
        if kind.stop_per_edge:
            # w0_e = (w0T - d) len_e / L + d: the stop d once per edge. A maximum's lower
            # planes may start below d and so go negative on long edges: kept as they are,
            # the maximum (>= its top plane, >= d at zero flow) is what is charged
            cls = [self.classes[c] for c in class_names]
            stop_h = np.array([c.stop_h(kind) for c in cls])[edge_class]
            ratio = length / np.array([c.length_km for c in cls])[edge_class]
            out[0][:, :, 0] += (stop_h * (1.0 - ratio))[:, None]
            if kind.per_type:
                out[0][:, :, 0] = np.maximum(out[0][:, :, 0], 0.0)  # round-off where d == w0T
        return EdgeLatency(kind, out[0], out[1])

    def to_dict(self) -> dict[str, Any]:
        """The JSON document (the original one when read from file, else rebuilt): a plain,
        mutable copy. A latency selected other than the document's default is written as its
        ``planner_latency`` (schema /2)."""
        if self.raw:
            doc = thaw(self.raw)
        else:
            doc = {
                "schema": SCHEMA,
                "units": dict(UNITS),
                "classes": {n: _class_to_dict(c) for n, c in self.classes.items()},
                "provenance": thaw(self.provenance),
            }
        chosen = {}
        if self.selected is not None and self.selected is not self.default_latency:
            chosen["planner_latency"] = self.selected.value
        if self.selected_fit_domain is not None and self.selected_fit_domain is not self.default_fit_domain:
            chosen["planner_fit_domain"] = self.selected_fit_domain.value
        if chosen:
            doc["schema"] = SCHEMA
            doc = {k: doc[k] for k in ("schema", "units") if k in doc} | {k: doc[k] for k in V2_TOP_KEYS if k in doc} \
                | chosen | {k: v for k, v in doc.items() if k not in ("schema", "units") + V2_TOP_KEYS}
        return doc


#: What ``str.splitlines`` breaks lines at.
_LINE_BREAKS = "\r\n\v\f\x1c\x1d\x1e\x85\u2028\u2029"


def one_line(err: BaseException) -> None:
    """Escape the line breaks in ``err``'s message in place (a file name or a key read from a
    file may hold them), so that the message stays one line."""
    msg = str(err)
    breaks = [c for c in _LINE_BREAKS if c in msg]
    if breaks:
        for c in breaks:
            msg = msg.replace(c, repr(c)[1:-1])
        err.args = (msg,)


def _is_number(v: Any) -> bool:
    """A real number (JSON int or float, or a numpy scalar), not a bool or a string."""
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def _known(where: str, prefix: str, data: Mapping[str, Any], keys: tuple[str, ...]) -> None:
    """Refuse a field of ``data`` that is not one of ``keys``, suggesting the nearest."""
    for k in data:
        if k not in keys:
            near = difflib.get_close_matches(str(k), keys, n=1)
            hint = f"did you mean {near[0]!r}? " if near else ""
            raise LatencyModelError(f"{where}: unknown field {prefix + str(k)!r} ({hint}expected {', '.join(keys)})")


def _number(where: str, field_name: str, v: Any, *, minimum: float | None = None, strict: bool = False,
            optional: bool = False) -> float | None:
    if v is None and optional:
        return None
    if not (_is_number(v) and math.isfinite(v)) or minimum is not None and (v <= minimum if strict else v < minimum):
        bound = "" if minimum is None else f" {'>' if strict else '>='} {minimum:g}"
        raise LatencyModelError(f"{where}: field {field_name!r} is {v!r}, expected a finite number{bound}")
    return float(v)


def _class_to_dict(c: ClassLatency) -> dict[str, Any]:
    """A class's entry of the document (a model built in code)."""
    d: dict[str, Any] = {"length_km": c.length_km, "w": list(c.w)}
    if c.w_truck is not None:
        d["w_truck"], d["w_car"] = list(c.w_truck), list(c.w_car)
    if c.fit:
        d["fit"] = thaw(c.fit)
    pieces = {k: [list(p) for p in getattr(c, k)] for k in PIECE_KEYS if getattr(c, k) is not None}
    if pieces:
        d["piecewise"] = pieces
    return d


def _class_from_dict(where: str, name: Any, c: Any) -> ClassLatency:
    """One entry of ``classes``, checked field by field."""
    if not isinstance(name, str) or not name:
        raise LatencyModelError(f"{where}: class name {name!r} must be a non-empty string")
    if not isinstance(c, Mapping):
        raise LatencyModelError(f"{where}: classes.{name} must be an object")
    _known(where, f"classes.{name}.", c, CLASS_KEYS)
    for key in ("length_km", "w"):
        if key not in c:
            raise LatencyModelError(f"{where}: classes.{name}: missing field {key!r}")
    raw_w = c["w"]
    # a string is iterable ("123" would read as [1, 2, 3]) and a bool is a number to float()
    if not isinstance(raw_w, (list, tuple)) or not all(_is_number(v) for v in raw_w) \
            or not _is_number(c["length_km"]):
        raise LatencyModelError(
            f"{where}: classes.{name}: 'length_km' must be a number and 'w' a list of numbers, "
            f"got length_km={c['length_km']!r}, w={raw_w!r}"
        )
    if len(raw_w) != 3:
        raise LatencyModelError(f"{where}: classes.{name}.w must have 3 numbers [w0, w1, w2], got {len(raw_w)}")
    w = tuple(float(v) for v in raw_w)
    length_km = float(c["length_km"])
    typed = {}
    for key in V2_CLASS_KEYS:
        v = c.get(key)
        if v is None:
            typed[key] = None
        elif not isinstance(v, (list, tuple)) or len(v) != 3 or not all(_is_number(x) for x in v):
            raise LatencyModelError(f"{where}: classes.{name}.{key} must be 3 numbers [w0, w1, w2], got {v!r}")
        else:
            typed[key] = tuple(float(x) for x in v)
    pieces = {k: None for k in PIECE_KEYS}
    if c.get("piecewise") is not None:
        pieces = _check_piecewise(where, name, c["piecewise"])
    # the checks of a ClassLatency, with the file named
    problem = _class_problem(SimpleNamespace(name=name, length_km=length_km, w=w, domain=None, fit={}, **typed,
                                             **pieces))
    if problem:
        raise LatencyModelError(f"{where}: class {name!r}: {problem}")
    if c.get("w_s") is not None:
        _check_w_s(where, name, c["w_s"], w)
    fit = c.get("fit") or {}
    if not isinstance(fit, Mapping):
        raise LatencyModelError(f"{where}: classes.{name}.fit must be an object, got {fit!r}")
    f = f"classes.{name}.fit."
    _number(where, f + "r2", fit.get("r2"), optional=True)
    _number(where, f + "rmse_h", fit.get("rmse_h"), minimum=0.0, optional=True)
    n_points = fit.get("n_points")
    if n_points is not None and (not isinstance(n_points, int) or isinstance(n_points, bool) or n_points < 0):
        raise LatencyModelError(f"{where}: field {f + 'n_points'!r} is {n_points!r}, expected an integer >= 0")
    domain = None
    dom = fit.get("domain")
    if dom is not None and not isinstance(dom, Mapping):
        raise LatencyModelError(f"{where}: classes.{name}.fit.domain must be an object, got {dom!r}")
    if isinstance(dom, Mapping):
        d = f + "domain."
        _known(where, d, dom, DOMAIN_KEYS)
        if not all(_is_number(dom.get(k)) for k in DOMAIN_KEYS[:2]):
            raise LatencyModelError(
                f"{where}: classes.{name}.fit.domain needs numbers max_total_flow_veh_h and max_truck_flow_veh_h, "
                f"got {dom.get('max_total_flow_veh_h')!r} and {dom.get('max_truck_flow_veh_h')!r}")
        vals = {k: _number(where, d + k, dom.get(k), minimum=0.0, strict=k != "free_flow_latency_h",
                           optional=k not in DOMAIN_KEYS[:2]) for k in DOMAIN_KEYS}
        domain = FitDomain(max_total_flow_veh_h=vals["max_total_flow_veh_h"],
                           max_truck_flow_veh_h=vals["max_truck_flow_veh_h"],
                           latency_multiple=vals["latency_multiple"],
                           free_flow_latency_h=vals["free_flow_latency_h"],
                           max_truck_flow_veh_h_per_km=vals["max_truck_flow_veh_h_per_km"])
    return ClassLatency(name=name, length_km=length_km, w=w, domain=domain, fit=dict(fit), **typed, **pieces)


def _check_w_s(where: str, name: str, w_s: Any, w: tuple[float, float, float]) -> None:
    """``w_s`` (the weights in seconds, rounded) must be an object that agrees with ``w``."""
    f = f"classes.{name}.w_s"
    if not isinstance(w_s, Mapping):
        raise LatencyModelError(f"{where}: field {f!r} must be an object of {', '.join(W_S_KEYS)}, got {w_s!r}")
    _known(where, f + ".", w_s, W_S_KEYS)
    for key, wi in zip(W_S_KEYS, w):
        if key not in w_s:
            continue
        v = _number(where, f"{f}.{key}", w_s[key], minimum=0.0)
        if not math.isclose(v, wi * 3600.0, rel_tol=1e-4, abs_tol=1e-9):
            raise LatencyModelError(f"{where}: field '{f}.{key}' is {v!r} s but w gives {wi * 3600.0!r} s "
                                    "(expected the two to agree; w is in hours)")


def _check_piecewise(where: str, name: str, pw: Any) -> dict[str, tuple[Plane, ...] | None]:
    """The planes of ``piecewise`` (all vehicles, trucks, cars; None where absent), each a
    list of [w0, w1, w2] of finite numbers >= 0 (their convexity is the class's check)."""
    f = f"classes.{name}.piecewise"
    if not isinstance(pw, Mapping):
        raise LatencyModelError(f"{where}: field {f!r} must be an object, got {pw!r}")
    out: dict[str, tuple[Plane, ...] | None] = {}
    for key in PIECE_KEYS:
        planes = pw.get(key)
        if planes is not None and (not isinstance(planes, list) or not planes or not all(
                isinstance(p, list) and len(p) == 3 and all(_is_number(v) and math.isfinite(v) and v >= 0 for v in p)
                for p in planes)):
            raise LatencyModelError(f"{where}: field '{f}.{key}' must be a non-empty list of [w0, w1, w2] of finite "
                                    "numbers >= 0")
        out[key] = None if planes is None else tuple(tuple(float(v) for v in p) for p in planes)
    if (out["truck_planes"] is None) != (out["car_planes"] is None):
        raise LatencyModelError(f"{where}: fields '{f}.truck_planes' and '{f}.car_planes' come together, got one")
    return out


def default_latency_model() -> LatencyModel:
    """The package's default model: the project's own SUMO calibration (``--grid default``).

    Raises
    ------
    LatencyModelError
        If the package was built without its calibrated model.
    """
    ref = resources.files("bimodal") / "data" / DEFAULT_MODEL_RESOURCE
    if not ref.is_file():
        raise LatencyModelError(
            "the package's default latency model (bimodal/data/latency-model.json) is missing; "
            "run 'bimodal calibrate --grid default --out src/bimodal/data/latency-model.json' or pass latency_model"
        )
    with resources.as_file(ref) as p:
        return LatencyModel.load(p)
