"""Edge latency models: per-class affine weights fitted with SUMO (SPEC sections 2 and 6).

A latency model maps a road class to the weights ``w = (w0, w1, w2)`` of

    l(x) = w0 + w1 * x + w2 * (x + f0)        [hours]

on a simulated road of length ``length_km``; an edge of length ``len_e`` uses
``w * len_e / length_km``. Units: ``w0`` in hours, ``w1`` and ``w2`` in hours per veh/h.

The model is stored as JSON (schema ``bimodal.latency-model/1``)::

    {
      "schema": "bimodal.latency-model/1",
      "units": {...},
      "classes": {
        "two-lane": {
          "length_km": 0.5,
          "w": [w0_h, w1_h_per_veh_h, w2_h_per_veh_h],
          "fit": {"r2": .., "rmse_h": .., "n_points": ..,
                  "domain": {"max_total_flow_veh_h": .., "max_truck_flow_veh_h": ..,
                             "latency_multiple": 2.0, "free_flow_latency_h": ..}},
          "piecewise": {"planes": [[w0, w1, w2], ...], "r2": ..}     # optional
        },
        ...
      },
      "provenance": {"source": "sumo-calibration", ...}
    }

Only ``length_km`` and ``w`` are required per class; ``fit`` (with its domain) is what lets
the planner flag edges whose flows leave the fitted regime.
"""

from __future__ import annotations

import json
import numbers
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .errors import LatencyModelError

__all__ = [
    "SCHEMA",
    "ClassLatency",
    "FitDomain",
    "LatencyModel",
    "default_latency_model",
    "DEFAULT_MODEL_RESOURCE",
]

SCHEMA = "bimodal.latency-model/1"
DEFAULT_MODEL_RESOURCE = "latency-model.json"

UNITS = {
    "length_km": "km",
    "w0": "h",
    "w1": "h per veh/h of stopping-truck flow",
    "w2": "h per veh/h of total flow (trucks + nominal)",
}


@dataclass(frozen=True)
class FitDomain:
    """The flows a class's fit was made on; outside it the plan extrapolates the fit."""

    max_total_flow_veh_h: float
    max_truck_flow_veh_h: float
    latency_multiple: float | None = None
    free_flow_latency_h: float | None = None


@dataclass(frozen=True)
class ClassLatency:
    """Affine latency weights of one road class on a simulated road of ``length_km``."""

    name: str
    length_km: float
    w: tuple[float, float, float]
    domain: FitDomain | None = None
    fit: Mapping[str, Any] = field(default_factory=dict)

    @property
    def w_per_km(self) -> np.ndarray:
        """Weights per km of road: ``w / length_km``."""
        return np.asarray(self.w, dtype=float) / self.length_km


@dataclass(frozen=True)
class LatencyModel:
    """Per-class latency weights, validated on construction.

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

    def __post_init__(self) -> None:
        where = self.source_path or "latency model"
        if not self.classes:
            raise LatencyModelError(f"{where}: no road classes")
        for name, c in self.classes.items():
            w = np.asarray(c.w, dtype=float)
            if w.shape != (3,) or not np.all(np.isfinite(w)):
                raise LatencyModelError(f"{where}: class {name!r}: w must be 3 finite numbers, got {c.w!r}")
            if np.any(w < 0):
                raise LatencyModelError(
                    f"{where}: class {name!r}: weights must be >= 0 (latency cannot fall with flow), got w={w.tolist()}"
                )
            if w[1] + w[2] <= 0:
                raise LatencyModelError(
                    f"{where}: class {name!r}: w1 + w2 must be > 0 for a convex problem, got w={w.tolist()}"
                )
            if not (np.isfinite(c.length_km) and c.length_km > 0):
                raise LatencyModelError(f"{where}: class {name!r}: length_km must be > 0, got {c.length_km!r}")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_weights(
        cls,
        weights: Mapping[str, tuple[float, float, float]],
        lengths_km: Mapping[str, float],
        provenance: Mapping[str, Any] | None = None,
    ) -> "LatencyModel":
        """Build a model from plain weights (tests, what-if studies)."""
        classes = {
            name: ClassLatency(name=name, length_km=float(lengths_km[name]), w=tuple(float(v) for v in w))
            for name, w in weights.items()
        }
        return cls(classes=classes, provenance=dict(provenance or {"source": "user"}))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source_path: str | None = None) -> "LatencyModel":
        """Validate a parsed latency-model document."""
        where = source_path or "latency model"
        if not isinstance(data, Mapping):
            raise LatencyModelError(f"{where}: expected a JSON object")
        if data.get("schema") != SCHEMA:
            raise LatencyModelError(f"{where}: field 'schema' must be {SCHEMA!r}, got {data.get('schema')!r}")
        raw_classes = data.get("classes")
        if not isinstance(raw_classes, Mapping) or not raw_classes:
            raise LatencyModelError(f"{where}: field 'classes' must be a non-empty object")
        classes: dict[str, ClassLatency] = {}
        for name, c in raw_classes.items():
            if not isinstance(c, Mapping):
                raise LatencyModelError(f"{where}: classes.{name} must be an object")
            for key in ("length_km", "w"):
                if key not in c:
                    raise LatencyModelError(f"{where}: classes.{name}: missing field {key!r}")
            raw_w = c["w"]
            # a string is iterable ("123" would read as [1, 2, 3]) and a bool is a number to float()
            if not isinstance(raw_w, (list, tuple, np.ndarray)) or not all(_is_number(v) for v in raw_w) \
                    or not _is_number(c["length_km"]):
                raise LatencyModelError(
                    f"{where}: classes.{name}: 'length_km' must be a number and 'w' a list of numbers, "
                    f"got length_km={c['length_km']!r}, w={raw_w!r}"
                )
            length_km = float(c["length_km"])
            w = tuple(float(v) for v in raw_w)
            if len(w) != 3:
                raise LatencyModelError(f"{where}: classes.{name}.w must have 3 numbers [w0, w1, w2], got {len(w)}")
            fit = c.get("fit") or {}
            if not isinstance(fit, Mapping):
                raise LatencyModelError(f"{where}: classes.{name}.fit must be an object, got {fit!r}")
            domain = None
            dom = fit.get("domain")
            if dom is not None and not isinstance(dom, Mapping):
                raise LatencyModelError(f"{where}: classes.{name}.fit.domain must be an object, got {dom!r}")
            if isinstance(dom, Mapping):
                try:
                    domain = FitDomain(
                        max_total_flow_veh_h=float(dom["max_total_flow_veh_h"]),
                        max_truck_flow_veh_h=float(dom["max_truck_flow_veh_h"]),
                        latency_multiple=None if dom.get("latency_multiple") is None else float(dom["latency_multiple"]),
                        free_flow_latency_h=None
                        if dom.get("free_flow_latency_h") is None
                        else float(dom["free_flow_latency_h"]),
                    )
                except (KeyError, TypeError, ValueError) as err:
                    raise LatencyModelError(
                        f"{where}: classes.{name}.fit.domain needs numbers max_total_flow_veh_h and max_truck_flow_veh_h"
                    ) from err
            classes[name] = ClassLatency(name=name, length_km=length_km, w=w, domain=domain, fit=dict(fit))
        prov = data.get("provenance") or {}
        if not isinstance(prov, Mapping):
            raise LatencyModelError(f"{where}: field 'provenance' must be an object")
        return cls(classes=classes, provenance=dict(prov), source_path=source_path, raw=dict(data))

    @classmethod
    def load(cls, path: str | Path) -> "LatencyModel":
        """Read and validate a latency-model JSON file."""
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as err:
            raise LatencyModelError(f"{p}: cannot read latency model ({err.strerror})") from err
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise LatencyModelError(f"{p}: line {err.lineno}: not valid JSON ({err.msg})") from err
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
        per_km = np.stack([self.classes[c].w_per_km for c in class_names])  # (n_classes, 3)
        return per_km[edge_class] * np.asarray(length_km, dtype=float)[:, None]

    def to_dict(self) -> dict[str, Any]:
        """The JSON document (the original one when read from file, else rebuilt)."""
        if self.raw:
            return dict(self.raw)
        return {
            "schema": SCHEMA,
            "units": UNITS,
            "classes": {
                n: {"length_km": c.length_km, "w": list(c.w), **({"fit": dict(c.fit)} if c.fit else {})}
                for n, c in self.classes.items()
            },
            "provenance": dict(self.provenance),
        }


def _is_number(v: Any) -> bool:
    """A real number (JSON int or float, or a numpy scalar), not a bool or a string."""
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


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
            "run 'bimodal calibrate --grid default --out src/bimodal/data/latency-model.json' or pass --latency-model FILE"
        )
    with resources.as_file(ref) as p:
        return LatencyModel.load(p)
