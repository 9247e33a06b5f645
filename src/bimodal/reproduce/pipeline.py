"""``bimodal reproduce``: solve the studies, judge the claims, write the documents."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

from ..latency import LatencyModel, default_latency_model
from .claims import evaluate_claims
from .documents import Reproduction, _is_default_model, _prepare_target, write_reproduction
from .studies import run_studies

__all__ = ["reproduce"]


def reproduce(
    out_dir: str | Path,
    *,
    latency_model: LatencyModel | None = None,
    data_dir: str | Path | None = None,
    solver: str = "clarabel",
    sweep_points: int = 11,
    progress: Callable[[str], Any] | None = print,
) -> Reproduction:
    """Run the paper's two studies and write the reproduction into ``out_dir`` (atomically).

    Parameters
    ----------
    out_dir
        Output folder; replaced as a whole if it holds a previous reproduction.
    latency_model
        Default: the package's SUMO-calibrated model (:func:`~bimodal.latency.default_latency_model`).
        The studies charge its all-vehicle plane, the paper's latency (SPEC section 2), whatever
        the model's default: the reproduction stays the paper's.
    data_dir
        Folder laid out like the TransportationNetworks repository.
    solver
        QP backend.
    sweep_points
        Gammas over [0, 1] for the trade-off curves.
    progress
        Called with a line per study and, at the end, the tables side by side with the
        paper's and the claims (None: silent).

    Raises
    ------
    LatencyModelError
        No model passed and the package's default model is missing.
    InputError
        ``out_dir`` exists and is neither empty nor a previous reproduction, or cannot be
        written (checked before solving).
    """
    out = Path(out_dir)
    _prepare_target(out.absolute())  # fail before solving, not after
    is_default = latency_model is None
    # the paper's model as the paper plans with it: one plane, extrapolated wherever the flows go
    model = (default_latency_model() if latency_model is None else latency_model).with_latency("paper") \
        .with_fit_domain("extrapolate")
    if not is_default:
        is_default = _is_default_model(model)
    results = run_studies(model, data_dir=data_dir, solver=solver, sweep_points=sweep_points, progress=progress)
    claims = evaluate_claims(results)
    rep = write_reproduction(results, claims, out, latency_model=model, solver=solver, is_default_model=is_default)
    if progress is not None:
        progress(rep.summary())
        progress(f"wrote {len(rep.files)} files into {rep.out_dir}")
    return rep
