"""The latency models a validation compares, each a list of planes per vehicle type and class.

A candidate model predicts, for a plan's truck flows x (veh/h) and the nominal flows f0,
the latency of a delivering truck and of a nominal vehicle (a car) on every edge:

    l^v_e(x) = max_k (w0_k + w1_k x + w2_k (x + f0)) * len_e / length_km(class of e)

for v in {car, truck} and the planes k of the class (SPEC sections 2 and 9). The paper's
model has one plane per class, the same for both vehicle types; the per-vehicle-type model
a trucks' and a cars' plane; max-of-planes several planes of all vehicles. From them:

* the edge time of all vehicles, the flow-weighted mean ``(x l^T + f0 l^C) / (x + f0)``
  (what SUMO's all-vehicle ``edgeData`` averages);
* societal latency ``LS = sum_e f0_e l^C_e / beta`` and parcel latency
  ``L = (m sum_e x_e l^T_e + LA) / D`` with the plan's own drone latency LA (drones do not
  depend on the road model); for the paper's plane this is :func:`bimodal.metrics.compute_metrics`.

:func:`candidate_models` lists the candidates a latency-model document carries: a model is
one entry of that list, so a new one needs only its planes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import InputError
from ..metrics import MIN_PER_H

__all__ = ["CandidateModel", "Prediction", "candidate_models", "models_to_compare", "predict", "MODEL_VEHICLE_TYPES",
           "EDGE_STOP_KEY", "EDGE_STOP_FLOW_KEY", "MOP_EDGE_STOP_KEY", "stop_per_edge"]

#: the vehicle types a candidate has planes for; "all" is their flow-weighted mean
MODEL_VEHICLE_TYPES = ("car", "truck")


def _planes(v: Any, where: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.ndim == 1:
        a = a[None, :]
    # (a maximum's lower planes may have w0 < 0: a stop moved to once per edge shifts every
    # intercept by the same amount; the top intercept, the latency at zero flow, stays >= 0)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 1 or not np.all(np.isfinite(a)) or np.any(a[:, 1:] < 0) \
            or a[:, 0].max() < 0 or np.any(a[:, 1] + a[:, 2] <= 0):
        raise InputError(f"{where}: expected planes [w0, w1, w2] of finite numbers, w1, w2 >= 0 with w1 + w2 > 0 "
                         f"and the largest w0 >= 0, got {v!r}", parameter="models", value=str(v))
    return a


@dataclass(frozen=True)
class CandidateModel:
    """One latency model to compare: per vehicle type (car, truck) and road class, its planes.

    Attributes
    ----------
    key
        Short name (``plane``, ``per-type``, ``max-of-planes``, ...), unique in a comparison.
    title
        What it is, for the report.
    length_km
        Class -> the length the planes are per (as in the latency-model document).
    planes_h
        Vehicle type -> class -> array (K, 3) of planes [w0 h, w1 h per veh/h, w2 h per veh/h].
    """

    key: str
    title: str
    length_km: Mapping[str, float]
    planes_h: Mapping[str, Mapping[str, np.ndarray]]
    #: vehicle type -> class -> hours added once per edge, not scaled by length (a truck's stop)
    per_edge_h: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    #: whether the truck-flow terms (w1 x) are charged once per edge, not scaled by length
    w1_per_edge: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.key, str) or not self.key:
            raise InputError(f"models: a model's key must be a non-empty string, got {self.key!r}",
                             parameter="models", value=self.key)
        missing = [v for v in MODEL_VEHICLE_TYPES if v not in self.planes_h]
        if missing:
            raise InputError(f"models: model {self.key!r} has no planes for {', '.join(missing)}",
                             parameter="models", value=self.key)
        planes = {}
        for v in MODEL_VEHICLE_TYPES:
            planes[v] = {}
            for c, p in self.planes_h[v].items():
                if c not in self.length_km or not float(self.length_km[c]) > 0:
                    raise InputError(f"models: model {self.key!r}, class {c!r}: no length_km > 0",
                                     parameter="models", value=self.key)
                a = _planes(p, f"models: model {self.key!r}, {v}, class {c!r}")
                a.setflags(write=False)
                planes[v][c] = a
        object.__setattr__(self, "planes_h", planes)
        extra = {}
        for v, per in (self.per_edge_h or {}).items():
            if v not in MODEL_VEHICLE_TYPES:
                raise InputError(f"models: model {self.key!r}: per_edge_h for unknown vehicle type {v!r}",
                                 parameter="models", value=self.key)
            for c, h in per.items():
                if not (isinstance(h, (int, float)) and np.isfinite(h) and h >= 0):
                    raise InputError(f"models: model {self.key!r}, {v}, class {c!r}: per_edge_h must be a finite "
                                     f"number >= 0, got {h!r}", parameter="models", value=self.key)
            extra[v] = {c: float(h) for c, h in per.items()}
        object.__setattr__(self, "per_edge_h", extra)
        object.__setattr__(self, "length_km", {c: float(L) for c, L in self.length_km.items()})

    @property
    def n_planes(self) -> int:
        """The most planes any class and vehicle type has (1: affine)."""
        return max(a.shape[0] for per in self.planes_h.values() for a in per.values())

    def edge_latency_h(self, network, x_veh_h: np.ndarray) -> dict[str, np.ndarray]:
        """Per edge, hours: ``car``, ``truck`` and ``all`` (their flow-weighted mean)."""
        x = np.asarray(x_veh_h, dtype=float)
        f0 = np.asarray(network.nominal_flow_veh_h, dtype=float)
        feats = np.stack([np.ones_like(x), x, x + f0], axis=1)  # (n_edges, 3)
        out: dict[str, np.ndarray] = {}
        for v in MODEL_VEHICLE_TYPES:
            lat = np.full(x.size, np.nan)
            for c, name in enumerate(network.class_names):
                sel = np.asarray(network.edge_class) == c
                if not sel.any():
                    continue
                if name not in self.planes_h[v]:
                    raise InputError(f"models: model {self.key!r} has no planes for road class {name!r}",
                                     parameter="models", value=self.key)
                scale = np.asarray(network.length_km, dtype=float)[sel] / self.length_km[name]
                # each plane's terms scaled by length, but w1 x once per edge where w1_per_edge
                f = feats[sel] * np.stack([scale, np.ones_like(scale) if self.w1_per_edge else scale, scale], axis=1)
                lat[sel] = (f @ self.planes_h[v][name].T).max(axis=1) + self.per_edge_h.get(v, {}).get(name, 0.0)
            out[v] = lat
        total = x + f0
        with np.errstate(invalid="ignore", divide="ignore"):
            mixed = (x * out["truck"] + f0 * out["car"]) / total
        out["all"] = np.where(total > 0, mixed, out["car"])
        return out


@dataclass(frozen=True)
class Prediction:
    """What one candidate predicts for one plan: edge times (s) per vehicle type, the two latencies."""

    model: str
    edge_s: Mapping[str, np.ndarray]
    societal_min: float
    parcel_min: float


def predict(model: CandidateModel, plan) -> Prediction:
    """``model``'s prediction for ``plan``'s flows (x from the plan; LA, m, D, beta from it)."""
    sc = plan.scenario
    net = sc.network
    x = np.asarray(plan.x_veh_h, dtype=float)
    lat = model.edge_latency_h(net, x)
    f0 = np.asarray(net.nominal_flow_veh_h, dtype=float)
    societal = float(f0 @ lat["car"]) / sc.beta_veh_h * MIN_PER_H
    D = float(sc.total_demand_parcels_h)
    lr = sc.parcels_per_truck * float(x @ lat["truck"])
    parcel = (lr + plan.metrics.drone_latency_total_h) / D * MIN_PER_H if D > 0 else float("nan")
    return Prediction(model.key, {k: v * 3600.0 for k, v in lat.items()}, societal, float(parcel))


def _doc_planes(c: Mapping[str, Any], *keys: str):
    """``c[keys[0]][keys[1]]...`` or None."""
    for k in keys:
        if not isinstance(c, Mapping) or c.get(k) is None:
            return None
        c = c[k]
    return c


#: (key, title, how to find its car planes, its truck planes) in a latency-model document's
#: class; a candidate is listed when every class has both. The order is the report's.
CANDIDATES: tuple[tuple[str, str, tuple[str, ...], tuple[str, ...]], ...] = (
    ("plane", "the paper's plane: one all-vehicle plane per class for trucks and cars", ("w",), ("w",)),
    ("per-type", "per vehicle type: a trucks' and a cars' plane per class (SPEC section 9)",
     ("w_car",), ("w_truck",)),
    ("max-of-planes", "max of all-vehicle planes per class (SPEC section 9)",
     ("piecewise", "planes"), ("piecewise", "planes")),
    ("per-type max-of-planes", "max of planes per vehicle type and class (SPEC section 9)",
     ("piecewise", "car_planes"), ("piecewise", "truck_planes")),
)


#: the key of :func:`stop_per_edge`'s candidate: the planner's ``--latency`` of the same model
EDGE_STOP_KEY = "per-type-edge-stop"
#: the same with the truck-flow terms once per edge too
EDGE_STOP_FLOW_KEY = "per-type-edge-stop-flow"
#: the same of the per-type maxima of planes
MOP_EDGE_STOP_KEY = "max-of-planes-edge-stop"


def candidate_models(latency_model) -> list[CandidateModel]:
    """The candidates ``latency_model`` (a :class:`~bimodal.latency.LatencyModel`) carries, in
    the order of :data:`CANDIDATES`: always the paper's plane, the others where every class
    has their planes."""
    doc = latency_model.to_dict()
    classes = doc["classes"]
    lengths = {n: float(c["length_km"]) for n, c in classes.items()}
    out = []
    for key, title, car_keys, truck_keys in CANDIDATES:
        car = {n: _doc_planes(c, *car_keys) for n, c in classes.items()}
        truck = {n: _doc_planes(c, *truck_keys) for n, c in classes.items()}
        if any(v is None for v in (*car.values(), *truck.values())):
            continue
        out.append(CandidateModel(key, title, lengths, {"car": car, "truck": truck}))
        if key == "per-type":
            out.append(stop_per_edge(out[-1]))
            out.append(stop_per_edge(out[-2], key=EDGE_STOP_FLOW_KEY))
        elif key == "per-type max-of-planes":
            out.append(stop_per_edge(out[-1], key=MOP_EDGE_STOP_KEY))
    return out


#: the titles of :func:`stop_per_edge`'s candidates
_EDGE_STOP_TITLES = {
    EDGE_STOP_KEY: "per vehicle type with the trucks' extra free-flow time (w0T - w0C: stop, braking, "
                   "acceleration) once per edge, not per km (--latency per-type-edge-stop)",
    MOP_EDGE_STOP_KEY: "per-type maxima of planes with the trucks' stop (max_k w0T_k - max_k w0C_k) once per "
                       "edge (--latency max-of-planes-edge-stop)",
    EDGE_STOP_FLOW_KEY: "per-type-edge-stop with the truck-flow terms (w1T x, w1C x: the delay stopping trucks "
                        "cause) once per edge too (--latency per-type-edge-stop-flow)",
}


def stop_per_edge(per_type: CandidateModel, key: str = EDGE_STOP_KEY) -> CandidateModel:
    """The candidate ``key`` (:data:`EDGE_STOP_KEY`, :data:`EDGE_STOP_FLOW_KEY` or :data:`MOP_EDGE_STOP_KEY`) from a
    per-type one (its planes or maxima of planes): the trucks' extra free-flow time on the
    calibration road, their latency at zero flow minus the cars' (``w0T - w0C``; for maxima
    ``max_k w0T_k - max_k w0C_k``: the stop, braking and acceleration), charged once per
    edge instead of per km; the rest of the trucks' planes scales with length as before.
    What the planner charges under ``--latency`` ``key``
    (:meth:`bimodal.latency.ClassLatency.stop_h`)."""
    truck, extra = {}, {}
    for c, p in per_type.planes_h["truck"].items():
        d0 = max(0.0, float(p[:, 0].max() - per_type.planes_h["car"][c][:, 0].max()))
        q = p.copy()
        q[:, 0] -= d0
        truck[c], extra[c] = q, d0
    return CandidateModel(key, _EDGE_STOP_TITLES[key], per_type.length_km,
                          {"car": per_type.planes_h["car"], "truck": truck}, {"truck": extra},
                          w1_per_edge=key == EDGE_STOP_FLOW_KEY)


def check_models(models: Sequence[CandidateModel]) -> list[CandidateModel]:
    """``models`` as a list of distinct-keyed :class:`CandidateModel` (refused otherwise)."""
    models = list(models)
    if not models or not all(isinstance(m, CandidateModel) for m in models):
        raise InputError("models: expected a non-empty list of CandidateModel", parameter="models")
    keys = [m.key for m in models]
    if len(set(keys)) != len(keys):
        raise InputError(f"models: keys must be distinct, got {keys}", parameter="models", value=str(keys))
    return models


def _same(a: CandidateModel, b: CandidateModel) -> bool:
    if a.length_km != b.length_km or a.per_edge_h != b.per_edge_h or a.w1_per_edge != b.w1_per_edge:
        return False
    for v in MODEL_VEHICLE_TYPES:
        if a.planes_h[v].keys() != b.planes_h[v].keys():
            return False
        for c, p in a.planes_h[v].items():
            q = b.planes_h[v][c]
            if p.shape != q.shape or not np.array_equal(p, q):
                return False
    return True


def models_to_compare(plan_model, others: Sequence = ()) -> list[CandidateModel]:
    """The candidates of the plans' latency model, then those of ``others`` (latency models or
    their files) that are not already listed, keyed ``<file stem>: <key>``."""
    from dataclasses import replace

    from ..latency import LatencyModel

    out = candidate_models(plan_model)
    for k, m in enumerate(others):
        lm = m if isinstance(m, LatencyModel) else LatencyModel.load(m)
        name = Path(lm.source_path).stem if lm.source_path else f"model {k + 1}"
        for c in candidate_models(lm):
            if not any(_same(c, d) for d in out):
                out.append(replace(c, key=f"{name}: {c.key}"))
    return check_models(out)
