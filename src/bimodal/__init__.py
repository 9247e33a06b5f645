"""bimodal: congestion-aware truck and drone parcel delivery planning.

The public API, imported lazily so that ``import bimodal`` stays cheap::

    from bimodal import load_scenario, default_latency_model, plan
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "BimodalError": "errors",
    "InputError": "errors",
    "DataError": "errors",
    "InfeasibleError": "errors",
    "SolverError": "errors",
    "SumoError": "errors",
    "LatencyModelError": "errors",
    "RoadNetwork": "network",
    "Scenario": "scenario",
    "load_scenario": "scenario",
    "builtin_scenarios": "scenario",
    "LatencyModel": "latency",
    "LatencyKind": "latency",
    "FitDomainUse": "latency",
    "default_latency_model": "latency",
    "DeliveryProblem": "problem",
    "build_problem": "problem",
    "plan": "planner",
    "run_grid": "planner",
    "run_budgets": "planner",
    "site_hubs": "siting",
    "solve_problem": "planner",
    "Plan": "results",
    "Metrics": "metrics",
    "LinkForm": "formulation",
    "AllPaths": "formulation",
    "KShortestPaths": "formulation",
    "GivenPaths": "formulation",
    "PathWriting": "formulation",
    "Verification": "verification",
    "QP": "solvers",
    "QPSolution": "solvers",
    "solve_qp": "solvers",
    "available_solvers": "solvers",
    "PathSet": "paths",
    "enumerate_paths": "paths",
    "k_shortest_paths": "paths",
    "count_paths": "paths",
    "PathLimitError": "paths",
    "PathFlows": "decomposition",
    "decompose_flows": "decomposition",
    "QPWorkspace": "solvers",
    "load_dataset": "datasets",
    "list_datasets": "datasets",
    "load_tntp": "tntp",
    "reproduce": "reproduce",
    "calibrate": "calibration",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str) -> Any:
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'bimodal' has no attribute {name!r}") from None
    return getattr(importlib.import_module(f".{module}", __name__), name)


def __dir__() -> list[str]:
    return __all__
