"""Fits of the sweep data (SPEC section 6) and the latency-model JSON.

Per class, the plane ``l = w0 + w1 * truck_flow + w2 * total_flow`` (hours, veh/h) is fitted
by nonnegative least squares on the *fit domain*: the points whose mean latency is below
``latency_multiple`` x the free-flow latency, that are not distorted by teleports or
collisions and whose latency is not a lower bound (vehicles left at the simulation cap, or
a point stopped early once its latency was proven outside the domain; such a bound must lie
at or above the domain's limit, else the fit refuses the sweep).
The free-flow latency is the median measured latency over the ratios at the lowest total
flow. A convex piecewise-linear model (the maximum of a few planes, every weight >= 0) is
fitted on the same points.

Per vehicle type (SPEC section 9), the trucks' plane and the cars' plane are fitted on the
same points to the trucks-only and cars-only mean latencies of each run, by nonnegative
least squares weighted by the number of trucks (cars) of the run: a run's mean over n
vehicles has a variance falling as 1/n, and a run without trucks says nothing of them. The
convex piecewise-linear model is fitted per vehicle type the same way.

Which latency the written model makes the planner charge is the fit's :class:`Shape`:
``plane`` the per-type planes (the paper's all-vehicle plane stays in the model, selectable),
``max-of-planes`` the maxima of planes per vehicle type (a cone program).
"""

from __future__ import annotations

import enum
import json
import math
import re
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from scipy.optimize import nnls

from ..errors import InputError
from ..fileio import atomic_write_text
from ..latency import SCHEMA, UNITS, LatencyKind, LatencyModel

__all__ = ["Shape", "PlaneFit", "PiecewiseFit", "TypeFit", "ClassFit", "fit_type", "planner_latency", "fit_plane", "fit_max_of_planes", "check_latency_multiple", "free_flow_latency_h", "fit_class", "model_document", "write_model"]


class Shape(enum.Enum):
    """The latency a calibrated model makes the planner charge (``bimodal calibrate --shape``)."""

    PLANE = "plane"                   # one plane per vehicle type (per-type; SPEC section 9)
    MAX_OF_PLANES = "max-of-planes"   # a maximum of planes per vehicle type (SPEC section 9)

    @classmethod
    def parse(cls, value: "Shape | str") -> "Shape":
        if isinstance(value, cls):
            return value
        try:
            return cls(value)
        except ValueError:
            raise InputError(f"shape: expected one of {', '.join(k.value for k in cls)}, got {value!r}",
                             parameter="shape", value=value) from None


@dataclass(frozen=True)
class PlaneFit:
    """A nonnegative least-squares plane ``w0 + w1 * truck + w2 * total`` (hours)."""

    w: np.ndarray  # (3,)
    r2: float
    rmse_h: float
    residuals_h: np.ndarray  # observed - fitted, on the points it was fitted to

    def predict(self, truck_flow: np.ndarray, total_flow: np.ndarray) -> np.ndarray:
        return self.w[0] + self.w[1] * np.asarray(truck_flow) + self.w[2] * np.asarray(total_flow)


@dataclass(frozen=True)
class PiecewiseFit:
    """A convex piecewise-linear model: the maximum of ``planes`` (each weight >= 0)."""

    planes: np.ndarray  # (k, 3)
    r2: float
    rmse_h: float

    def predict(self, truck_flow: np.ndarray, total_flow: np.ndarray) -> np.ndarray:
        X = _design(truck_flow, total_flow)
        return (X @ self.planes.T).max(axis=1)


def _design(truck_flow, total_flow) -> np.ndarray:
    t = np.asarray(truck_flow, dtype=float)
    return np.column_stack([np.ones_like(t), t, np.asarray(total_flow, dtype=float)])


def _stats(y: np.ndarray, yhat: np.ndarray) -> tuple[float, float]:
    res = y - yhat
    sst = float(((y - y.mean()) ** 2).sum())
    sse = float((res**2).sum())
    r2 = 1.0 - sse / sst if sst > 0 else (1.0 if sse == 0 else 0.0)
    return r2, math.sqrt(sse / len(y))


def _nnls_scaled(X: np.ndarray, y: np.ndarray, sqrt_w: np.ndarray | None = None) -> np.ndarray:
    # scale columns so the flows (~1e3) and the intercept (1) are comparable; w >= 0 is
    # invariant under positive column scaling. sqrt_w: row weights (weighted least squares)
    if sqrt_w is not None:
        X, y = X * sqrt_w[:, None], y * sqrt_w
    s = np.maximum(np.abs(X).max(axis=0), 1e-12)
    w, _ = nnls(X / s, y)
    return w / s


def _sqrt_weights(weights: np.ndarray | None, n: int) -> np.ndarray | None:
    if weights is None:
        return None
    w = np.asarray(weights, dtype=float)
    if w.shape != (n,) or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise InputError(f"weights: expected {n} finite numbers >= 0, got shape {w.shape}", parameter="weights")
    return np.sqrt(w)


def fit_plane(truck_flow: np.ndarray, total_flow: np.ndarray, latency_h: np.ndarray,
              weights: np.ndarray | None = None) -> PlaneFit:
    """Nonnegative least squares plane through ``latency_h`` over the two flows (weighted by
    ``weights`` per point, if given; R^2 and RMSE unweighted)."""
    y = np.asarray(latency_h, dtype=float)
    if y.size < 3:
        raise InputError(f"plane fit: need at least 3 points, got {y.size}")
    X = _design(truck_flow, total_flow)
    w = _nnls_scaled(X, y, _sqrt_weights(weights, y.size))
    yhat = X @ w
    r2, rmse = _stats(y, yhat)
    return PlaneFit(w=w, r2=r2, rmse_h=rmse, residuals_h=y - yhat)


def fit_max_of_planes(
    truck_flow: np.ndarray, total_flow: np.ndarray, latency_h: np.ndarray, k: int = 3, iters: int = 50, restarts: int = 8, seed: int = 0,
    weights: np.ndarray | None = None,
) -> PiecewiseFit:
    """Convex piecewise-linear fit ``max_j (w_j . [1, truck, total])`` with every ``w_j >= 0``.

    Alternating minimisation (Magnani and Boyd's heuristic): assign each point to its
    maximal plane, refit each plane by NNLS on its points, repeat; several starts (split
    by total flow, then random partitions), the best kept. Never worse than one plane.
    ``weights`` weigh the points' squared errors (R^2 and RMSE unweighted).
    """
    y = np.asarray(latency_h, dtype=float)
    X = _design(truck_flow, total_flow)
    n = len(y)
    sw = _sqrt_weights(weights, n)
    sw2 = np.ones(n) if sw is None else sw**2
    one = _nnls_scaled(X, y, sw)
    best_planes, best_sse = one[None, :], float((sw2 * (X @ one - y) ** 2).sum())
    if n < 3 * k:
        r2, rmse = _stats(y, X @ one)
        return PiecewiseFit(planes=best_planes, r2=r2, rmse_h=rmse)
    rng = np.random.default_rng(seed)
    starts = [np.minimum((np.argsort(np.argsort(X[:, 2] + 1e-9 * X[:, 1])) * k) // n, k - 1)]
    starts += [rng.integers(0, k, n) for _ in range(restarts - 1)]
    for labels in starts:
        planes = None
        for _ in range(iters):
            ps = []
            for j in range(k):
                m = labels == j
                if m.sum() >= 3:
                    ps.append(_nnls_scaled(X[m], y[m], None if sw is None else sw[m]))
            if not ps:
                break
            new_planes = np.array(ps)
            new_labels = np.argmax(X @ new_planes.T, axis=1)
            if planes is not None and new_planes.shape == planes.shape and np.array_equal(new_labels, labels):
                planes = new_planes
                break
            planes, labels = new_planes, new_labels
        if planes is None:
            continue
        sse = float((sw2 * ((X @ planes.T).max(axis=1) - y) ** 2).sum())
        if sse < best_sse:
            best_planes, best_sse = planes, sse
    # drop planes that are never the maximum
    active = np.unique(np.argmax(X @ best_planes.T, axis=1))
    best_planes = best_planes[active]
    r2, rmse = _stats(y, (X @ best_planes.T).max(axis=1))
    return PiecewiseFit(planes=best_planes, r2=r2, rmse_h=rmse)


#: vehicle type -> (the record's mean latency, the record's vehicle count)
TYPE_FIELDS = {"truck": ("truck_latency_s", "n_trucks"), "car": ("car_latency_s", "n_cars")}


@dataclass(frozen=True)
class TypeFit:
    """The plane and the maximum of planes of one vehicle type's mean latency (hours)."""

    plane: PlaneFit
    piecewise: PiecewiseFit
    in_fit: np.ndarray   # bool per point of the class: in the domain and with such vehicles
    n_vehicles: np.ndarray  # per point of the fit: the weights


@dataclass(frozen=True)
class ClassFit:
    """Everything fitted for one road class."""

    road: str
    length_km: float
    ratio: np.ndarray
    total_flow_veh_h: np.ndarray
    truck_flow_veh_h: np.ndarray
    latency_h: np.ndarray
    in_domain: np.ndarray  # bool per point
    excluded_reason: list[str]
    free_flow_latency_h: float
    latency_multiple: float
    plane: PlaneFit
    piecewise: PiecewiseFit
    plane_all: PlaneFit  # the plane over every valid point, for comparison
    piecewise_all: PiecewiseFit
    extra: dict[str, Any] = field(default_factory=dict)
    #: per vehicle type (SPEC section 9), on the domain's points with such vehicles: None
    #: when fewer than 3 points have any
    types: Mapping[str, "TypeFit"] = field(default_factory=dict)

    @property
    def domain(self) -> dict[str, float]:
        m = self.in_domain
        return {
            "max_total_flow_veh_h": float(self.total_flow_veh_h[m].max()),
            "max_truck_flow_veh_h": float(self.truck_flow_veh_h[m].max()),
            "latency_multiple": float(self.latency_multiple),
            "free_flow_latency_h": float(self.free_flow_latency_h),
            "max_total_flow_veh_h_per_km": float(self.total_flow_veh_h[m].max() / self.length_km),
            "max_truck_flow_veh_h_per_km": float(self.truck_flow_veh_h[m].max() / self.length_km),
        }


def check_latency_multiple(latency_multiple: float) -> float:
    """The fit domain's multiple of the free-flow latency, validated (a number > 1)."""
    if not (isinstance(latency_multiple, (int, float)) and not isinstance(latency_multiple, bool)
            and math.isfinite(latency_multiple) and latency_multiple > 1):
        raise InputError(f"latency_multiple: expected a number > 1, got {latency_multiple!r}",
                         parameter="latency_multiple", value=latency_multiple)
    return float(latency_multiple)


def free_flow_latency_h(records: Sequence[Mapping[str, Any]]) -> float:
    """The fit's free-flow latency, hours: median measured latency over the ratios at the lowest total flow."""
    recs = [r for r in records if r.get("latency_s") is not None]
    if not recs:
        raise InputError("free-flow latency: no point with vehicles")
    fmin = min(r["total_flow_veh_h"] for r in recs)
    return float(np.median(np.array([r["latency_s"] for r in recs if r["total_flow_veh_h"] == fmin], dtype=float) / 3600.0))


def fit_class(road: str, length_km: float, records: Sequence[Mapping[str, Any]], latency_multiple: float = 2.0, pieces: int = 3) -> ClassFit:
    """Fit one class's sweep records (latencies in seconds) as described in the module docstring."""
    check_latency_multiple(latency_multiple)
    recs = [r for r in records if r.get("latency_s") is not None]
    if len(recs) < 3:
        raise InputError(f"{road}: need at least 3 points with vehicles to fit, got {len(recs)}")
    recs.sort(key=lambda r: (r["ratio"], r["total_flow_veh_h"]))
    ratio = np.array([r["ratio"] for r in recs], dtype=float)
    total = np.array([r["total_flow_veh_h"] for r in recs], dtype=float)
    truck = ratio * total
    lat_h = np.array([r["latency_s"] for r in recs], dtype=float) / 3600.0
    free = free_flow_latency_h(recs)
    reasons = []
    limit_h = latency_multiple * free
    stopped = [r for r, l in zip(recs, lat_h) if r.get("stopped_early_s") is not None and not l >= limit_h]
    if stopped:
        r = stopped[0]
        raise InputError(
            f"{road}: {len(stopped)} point(s) were stopped early at a latency lower bound below the fit domain's limit "
            f"{latency_multiple:g} x free-flow = {limit_h * 3600:.1f} s (e.g. ratio {r['ratio']:g}, flow "
            f"{r['total_flow_veh_h']:g} veh/h: >= {r['latency_s']:.1f} s), so whether they belong to the domain is "
            f"unknown (the sweep stopped them for another latency_multiple); rerun the sweep with the same "
            f"latency_multiple, or with --no-early-stop"
        )
    for r, l in zip(recs, lat_h):
        if r.get("distorted"):
            reasons.append("distorted by teleports/collisions")
        elif r.get("stopped_early_s") is not None:
            reasons.append(f"stopped early: latency lower bound >= {latency_multiple:g} x free-flow")
        elif r.get("latency_lower_bound"):
            reasons.append("vehicles unfinished at the cap (latency is a lower bound)")
        elif not l < latency_multiple * free:
            reasons.append(f"latency >= {latency_multiple:g} x free-flow")
        else:
            reasons.append("")
    dom = np.array([not s for s in reasons])
    if dom.sum() < 3:
        raise InputError(f"{road}: only {int(dom.sum())} points in the fit domain; lower the flows or raise latency_multiple")
    plane = fit_plane(truck[dom], total[dom], lat_h[dom])
    pw = fit_max_of_planes(truck[dom], total[dom], lat_h[dom], k=pieces)
    # the whole-grid comparison fit: every point measured to the end (not distorted, not stopped early)
    valid = np.array([not r.get("distorted") and r.get("stopped_early_s") is None for r in recs])
    plane_all = fit_plane(truck[valid], total[valid], lat_h[valid])
    pw_all = fit_max_of_planes(truck[valid], total[valid], lat_h[valid], k=pieces)
    types = {t: tf for t in TYPE_FIELDS if (tf := fit_type(t, recs, dom, truck, total, pieces)) is not None}
    return ClassFit(road, float(length_km), ratio, total, truck, lat_h, dom, reasons, free, float(latency_multiple),
                    plane, pw, plane_all, pw_all, types=types)


def fit_type(vehicle: str, records: Sequence[Mapping[str, Any]], in_domain: np.ndarray, truck_flow: np.ndarray,
             total_flow: np.ndarray, pieces: int = 3) -> TypeFit | None:
    """One vehicle type's plane and maximum of planes on the domain's points that have such
    vehicles, weighted by their number (None if fewer than 3 such points).

    ``records`` are the class's point records in the order of ``in_domain`` and the flows.
    """
    lat_key, n_key = TYPE_FIELDS[vehicle]
    lat = np.array([np.nan if r.get(lat_key) is None else r[lat_key] for r in records], dtype=float) / 3600.0
    n = np.array([r.get(n_key) or 0 for r in records], dtype=float)
    use = in_domain & np.isfinite(lat) & (n > 0)
    if use.sum() < 3:
        return None
    plane = fit_plane(truck_flow[use], total_flow[use], lat[use], weights=n[use])
    pw = fit_max_of_planes(truck_flow[use], total_flow[use], lat[use], k=pieces, weights=n[use])
    return TypeFit(plane, pw, use, n[use])


def _r(x: float, nd: int = 6) -> float:
    return float(f"{x:.{nd}g}")


def _type_fit_doc(tf: TypeFit) -> dict[str, Any]:
    return {"method": "nonnegative least squares on the fit domain, weighted by the run's vehicles of the type",
            "r2": float(tf.plane.r2), "rmse_h": float(tf.plane.rmse_h), "rmse_s": _r(tf.plane.rmse_h * 3600),
            "n_points": int(tf.in_fit.sum()), "n_vehicles": int(tf.n_vehicles.sum())}


def planner_latency(fits: Mapping[str, ClassFit], shape: Shape) -> LatencyKind:
    """The latency a model of these fits makes the planner charge: per-type planes (``plane``)
    or per-type maxima of planes, the paper's plane where some class lacks a type's fit."""
    if not all(set(f.types) == set(TYPE_FIELDS) for f in fits.values()):
        return LatencyKind.MAX_OF_PLANES if shape is Shape.MAX_OF_PLANES else LatencyKind.PAPER
    # one plane: the trucks' stop charged once per edge (what SUMO measured on a network,
    # docs/validation.md); the per-length SPEC 9 planes stay selectable as ``per-type``
    return LatencyKind.MAX_OF_PLANES_EDGE_STOP if shape is Shape.MAX_OF_PLANES else LatencyKind.PER_TYPE_EDGE_STOP


def model_document(fits: Mapping[str, ClassFit], provenance: Mapping[str, Any],
                   shape: Shape | str = Shape.PLANE) -> dict[str, Any]:
    """The latency-model JSON document (schema of :mod:`bimodal.latency`): per class the
    all-vehicle plane, the trucks' and the cars' planes, their maxima of planes with the fit
    domain, and the latency the planner charges (``shape``, :func:`planner_latency`)."""
    shape = Shape.parse(shape)
    both = all(set(f.types) == set(TYPE_FIELDS) for f in fits.values())
    classes = {}
    for name, f in fits.items():
        m = f.in_domain
        res = f.plane.residuals_h
        typed = {}
        if both:
            typed = {"w_truck": [float(v) for v in f.types["truck"].plane.w],
                     "w_car": [float(v) for v in f.types["car"].plane.w]}
        classes[name] = {
            "length_km": f.length_km,
            "w": [float(v) for v in f.plane.w],
            **typed,
            "w_s": {"w0_s": _r(f.plane.w[0] * 3600), "w1_s_per_veh_h": _r(f.plane.w[1] * 3600), "w2_s_per_veh_h": _r(f.plane.w[2] * 3600)},
            "fit": {
                "method": "nonnegative least squares on the fit domain",
                "r2": float(f.plane.r2),
                "rmse_h": float(f.plane.rmse_h),
                "rmse_s": _r(f.plane.rmse_h * 3600),
                "n_points": int(m.sum()),
                "n_points_total": int(len(m)),
                "n_excluded": {k: int(sum(1 for s in f.excluded_reason if s == k)) for k in sorted(set(f.excluded_reason)) if k},
                "domain": f.domain,
                "residuals": {
                    "max_abs_h": float(np.abs(res).max()),
                    "quantiles_h": {q: float(np.quantile(res, float(q))) for q in ("0.05", "0.5", "0.95")},
                    "ratio": [_r(v) for v in f.ratio[m]],
                    "total_flow_veh_h": [_r(v) for v in f.total_flow_veh_h[m]],
                    "residual_h": [_r(v, 5) for v in res],
                },
                "all_points_plane": {"w": [float(v) for v in f.plane_all.w], "r2": float(f.plane_all.r2), "rmse_h": float(f.plane_all.rmse_h),
                                     "n_points": int(len(f.plane_all.residuals_h)),
                                     "on": "every point simulated to the end and not distorted"},
                **{t: _type_fit_doc(tf) for t, tf in f.types.items()},
            },
            "piecewise": {
                "form": "max over planes of w0 + w1*x + w2*(x + f0), every weight >= 0 (convex)",
                "planes": [[float(v) for v in p] for p in f.piecewise.planes],
                **({"truck_planes": [[float(v) for v in p] for p in f.types["truck"].piecewise.planes],
                    "car_planes": [[float(v) for v in p] for p in f.types["car"].piecewise.planes],
                    "truck_r2": float(f.types["truck"].piecewise.r2),
                    "car_r2": float(f.types["car"].piecewise.r2)} if both else {}),
                "r2": float(f.piecewise.r2),
                "rmse_h": float(f.piecewise.rmse_h),
                "fitted_on": "fit domain",
                "domain": f.domain,
                "all_points": {"planes": [[float(v) for v in p] for p in f.piecewise_all.planes],
                               "r2": float(f.piecewise_all.r2), "rmse_h": float(f.piecewise_all.rmse_h)},
            },
        }
    return {
        "schema": SCHEMA,
        "units": dict(UNITS),
        "planner_latency": planner_latency(fits, shape).value,
        "classes": classes,
        "provenance": {"source": "sumo-calibration", "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                       **dict(provenance)},
    }


def write_model(doc: Mapping[str, Any], path: str | Path) -> LatencyModel:
    """Validate ``doc`` as a latency model and write it atomically to ``path``."""
    model = LatencyModel.from_dict(doc, source_path=str(path))
    atomic_write_text(path, _dumps(doc), parameter="out")
    return model


_NUM_LIST = re.compile(r"\[\s*(-?[0-9][-0-9.eE+]*(?:,\s*-?[0-9][-0-9.eE+]*)*)\s*\]")


def _dumps(doc: Mapping[str, Any]) -> str:
    """Indented JSON with lists of numbers on one line (residual arrays stay readable)."""
    text = json.dumps(doc, indent=1)
    return _NUM_LIST.sub(lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]", text) + "\n"
