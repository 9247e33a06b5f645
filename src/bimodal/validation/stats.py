"""The statistics of a validation: t-intervals over seeds, accuracy of predicted vs simulated."""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

__all__ = ["t_interval", "accuracy"]


def t_interval(values: Sequence[float], level: float = 0.95) -> dict[str, Any]:
    """Mean and the half-width of the two-sided Student-t interval over ``values`` (None when n < 2)."""
    from scipy.stats import t as student

    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    n = int(v.size)
    if n == 0:
        return {"n": 0, "mean": None, "half_width": None, "low": None, "high": None}
    mean = float(v.mean())
    if n < 2:
        return {"n": 1, "mean": mean, "half_width": None, "low": None, "high": None}
    hw = float(student.ppf(0.5 + level / 2, n - 1) * v.std(ddof=1) / math.sqrt(n))
    return {"n": n, "mean": mean, "half_width": hw, "low": mean - hw, "high": mean + hw}


def accuracy(pred: np.ndarray, sim: np.ndarray) -> dict[str, Any]:
    """Bias (s, %), MAPE (%) and R^2 of ``pred`` against ``sim`` over the finite pairs."""
    p, s = np.asarray(pred, dtype=float), np.asarray(sim, dtype=float)
    ok = np.isfinite(p) & np.isfinite(s) & (s > 0)
    p, s = p[ok], s[ok]
    if p.size == 0:
        return {"n_edges": 0, "bias_s": None, "bias_pct": None, "mape_pct": None, "r2": None}
    ss_tot = float(((s - s.mean()) ** 2).sum())
    ss_res = float(((p - s) ** 2).sum())
    return {"n_edges": int(p.size), "bias_s": float((p - s).mean()),
            "bias_pct": float(100 * (p - s).sum() / s.sum()),
            "mape_pct": float(100 * np.mean(np.abs(p - s) / s)),
            "r2": float(1 - ss_res / ss_tot) if ss_tot > 0 else None}
