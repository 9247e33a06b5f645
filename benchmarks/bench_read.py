"""Reading benchmark: the TNTP and GMNS readers against themselves before the block readers.

Usage (after ``bench_scale.py`` has written the grid files into ``--work``)::

    .venv/bin/python benchmarks/bench_read.py [--work /tmp/bimodal_bench_scale] [--before 75543a1]

The peer is the same module at commit ``--before`` (a Python object per line, csv.DictReader
rows), loaded from git into this process and run on the same files in the same run: the
1M-link grid's TNTP files (net, node, flow) and the 200k grid's GMNS files. Prints both
times, the ratio, and whether the arrays are identical.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import bimodal.gmns
import bimodal.tntp

REPO = Path(__file__).resolve().parent.parent


def old(module: str, commit: str):
    """``bimodal.<module>`` as it was at ``commit``."""
    src = subprocess.run(["git", "-C", str(REPO), "show", f"{commit}:src/bimodal/{module}.py"], capture_output=True,
                         text=True, check=True).stdout
    name = f"bimodal._{module}_{commit}"
    mod = importlib.util.module_from_spec(importlib.util.spec_from_loader(name, loader=None))
    mod.__package__ = "bimodal"
    sys.modules[name] = mod
    exec(compile(src, name, "exec"), mod.__dict__)
    return mod


def timed(f):
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = f()
    return r, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/bimodal_bench_scale"))
    ap.add_argument("--before", default="75543a1")
    a = ap.parse_args()
    t = a.work / "1m-tntp"
    g = a.work / "200k-gmns"
    if not (t / "grid_net.tntp").exists() or not (g / "link.csv").exists():
        sys.path.insert(0, str(REPO / "benchmarks"))
        from bench_scale import write_grid_files

        write_grid_files(500, t, "tntp")
        write_grid_files(224, g, "gmns")
    cases = (
        ("TNTP net + node + flow, 998,000 links", bimodal.tntp, old("tntp", a.before),
         lambda m: m.load_tntp(t / "grid_net.tntp", nodes=t / "grid_node.tntp", flows=t / "grid_flow.tntp")),
        ("GMNS node.csv + link.csv, 199,808 links", bimodal.gmns, old("gmns", a.before),
         lambda m: m.read_gmns(g / "node.csv", g / "link.csv")),
    )
    for label, new, before, call in cases:
        x, tx = timed(lambda: call(before))
        y, ty = timed(lambda: call(new))
        same = all(np.array_equal(getattr(x, f), getattr(y, f), equal_nan=True)
                   for f in ("init_node", "term_node", "capacity", "length", "free_flow_time", "flow", "node_ids",
                             "node_xy") if getattr(x, f) is not None)
        print(f"{label}: before ({a.before}) {tx:.2f} s, now {ty:.2f} s: {tx / ty:.1f}x faster; same arrays: {same}")


if __name__ == "__main__":
    main()
