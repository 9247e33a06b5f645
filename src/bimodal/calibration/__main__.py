"""``python -m bimodal.calibration``: the calibrate command without the package CLI."""

from __future__ import annotations

import argparse
import signal
import sys


def main(argv: list[str] | None = None) -> int:
    from ..errors import BimodalError
    from . import GRID_CHOICES, ROAD_CHOICES, calibrate

    ap = argparse.ArgumentParser(prog="python -m bimodal.calibration", description="SUMO calibration of the latency model")
    ap.add_argument("--road", default="all", choices=ROAD_CHOICES)
    ap.add_argument("--grid", default="default", choices=GRID_CHOICES)
    ap.add_argument("--ratios", type=int, default=None)
    ap.add_argument("--flow-step", type=float, default=None, dest="flow_step_veh_h")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--cache", default=None, dest="cache_dir")
    ap.add_argument("--out", default=None)
    ap.add_argument("--plots", default=None, dest="plots_dir")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)

    # SIGTERM -> KeyboardInterrupt, so the worker pool is shut down on the way out
    def _term(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _term)
    try:
        res = calibrate(a.road, a.grid, a.ratios, a.flow_step_veh_h, a.seed, a.workers, a.scheduler, a.cache_dir,
                        a.out, a.plots_dir, progress=not a.no_progress)
    except BimodalError as err:
        print(f"error: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print("interrupted; finished points are cached, rerun to resume", file=sys.stderr)
        return 130
    for name, f in res.fits.items():
        w = f.plane.w * 3600
        print(f"{name}: w0={w[0]:.2f} s  w1={w[1]:.4f} s/(veh/h)  w2={w[2]:.5f} s/(veh/h)  "
              f"R2={f.plane.r2:.3f}  RMSE={f.plane.rmse_h * 3600:.2f} s  n={int(f.in_domain.sum())}/{len(f.in_domain)}  "
              f"piecewise R2={f.piecewise.r2:.3f}")
    print(f"{res.n_computed} points simulated, {res.n_cached} from cache, {res.wall_s:.1f} s"
          + (f"; model written to {res.out}" if res.out else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
