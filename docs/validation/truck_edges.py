"""Per edge of one validated plan: the trucks' predicted edge time under two latency kinds
against SUMO's, by class and length (docs/validation.md "In the fit domain").

    .venv/bin/python docs/validation/truck_edges.py docs/validation/in-domain/links "sioux-falls gamma=0 no drones"

Reads the report folder's ``edges.csv`` (simulated truck times per edge, the plan's flows;
written by ``docs/validation/issue13.sh``, not kept in git: run it first, from its cache it
takes about half a minute) and the shipped model's trucks' planes.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

from bimodal.latency import LatencyKind, default_latency_model

KINDS = (LatencyKind.PER_TYPE_EDGE_STOP, LatencyKind.PER_TYPE_EDGE_STOP_FLOW)


def main(folder: str, plan: str) -> None:
    model = default_latency_model()
    rows = [r for r in csv.DictReader(open(Path(folder) / "edges.csv", encoding="utf-8"))
            if r["plan"] == plan and r["simulated_truck_s"]]
    if not rows:
        sys.exit(f"no edge with trucks of plan {plan!r} in {folder}/edges.csv")
    print(f"{plan}: trucks' edge time, predicted / simulated (s)")
    print("class       km     trucks/h  nominal  simulated  " + "  ".join(f"{k.value:>24s}" for k in KINDS))
    for r in sorted(rows, key=lambda r: (r["class"], float(r["length_km"]))):
        name, ln = r["class"], float(r["length_km"])
        x, f0, sim = float(r["truck_flow_veh_h"]), float(r["nominal_flow_veh_h"]), float(r["simulated_truck_s"])
        cells = []
        for k in KINDS:
            lat = model.with_latency(k).edge_latency((name,), np.zeros(1, dtype=np.int64), np.array([ln]))
            pred = float(lat.truck_h(np.array([x]), np.array([f0]))[0]) * 3600.0
            cells.append(f"{pred:8.1f} ({100 * (pred / sim - 1):+6.1f} %)")
        print(f"{name:10s} {ln:5.2f} {x:10.1f} {f0:8.0f} {sim:10.1f}  " + "  ".join(f"{c:>24s}" for c in cells))


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
