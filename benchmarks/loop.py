"""The control loop at 1 kHz in real time on the simulated rig, beside a bare timing loop.

Goals (issue 4): p99 period error ≤ 100 µs, no overruns on an idle machine, loop p99 within 2× the
bare loop's. The bare loop is the same sleep-then-spin pacing (labrig.loop.WallClock) doing
nothing else, measured in the same run: the machine's own limit.
Run: python benchmarks/loop.py [--seconds 10] [--rig steel-beam] [--json] [--no-record]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from labrig import config
from labrig.control import design
from labrig.loop import SlewLoop, SlewOptions, WallClock
from labrig.rig import build_rig


def bare_loop(seconds: float, dt: float) -> np.ndarray:
    clock = WallClock()
    n = int(round(seconds / dt))
    err = np.empty(n)
    deadline = clock.now() + dt
    for k in range(n):
        clock.wait_until(deadline)
        err[k] = clock.now() - deadline
        deadline += dt
    return np.abs(err) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rig", default="steel-beam")
    ap.add_argument("--no-record", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    dt = 1e-3
    bare = bare_loop(args.seconds, dt)
    cfg = config.load(args.rig)
    with tempfile.TemporaryDirectory() as tmp:
        opts = SlewOptions(target=cfg.controller.slew_angle, duration=args.seconds, realtime=True,
                           record_root=None if args.no_record else Path(tmp), install_signals=False,
                           overrun_limit=10**9)
        t0 = time.perf_counter()
        res = SlewLoop(build_rig(cfg), design(cfg), opts).run()
        wall = time.perf_counter() - t0
    loop = res.summary["loop"]
    out = {"p50_period_error_us": loop["period_error_us"]["p50"], "p99_period_error_us": loop["period_error_us"]["p99"],
           "max_period_error_us": loop["period_error_us"]["max"], "overruns": loop["overruns"],
           "ticks": loop["ticks"], "compute_us_p50": loop["compute_us"]["p50"],
           "compute_us_p99": loop["compute_us"]["p99"], "bare_p50_period_error_us": float(np.percentile(bare, 50)),
           "bare_p99_period_error_us": float(np.percentile(bare, 99)),
           "bare_max_period_error_us": float(bare.max()), "recording": not args.no_record, "wall_s": wall}
    out["p99_ratio_vs_bare"] = out["p99_period_error_us"] / max(out["bare_p99_period_error_us"], 1e-9)
    if args.json:
        print(json.dumps(out))
        return
    print(f"{'':<22}{'p50 µs':>10}{'p99 µs':>10}{'max µs':>10}")
    print(f"{'bare sleep+spin':<22}{out['bare_p50_period_error_us']:>10.1f}{out['bare_p99_period_error_us']:>10.1f}"
          f"{out['bare_max_period_error_us']:>10.0f}")
    print(f"{'control loop':<22}{out['p50_period_error_us']:>10.1f}{out['p99_period_error_us']:>10.1f}"
          f"{out['max_period_error_us']:>10.0f}")
    print(f"ticks {out['ticks']}, overruns {out['overruns']}, compute p50/p99 {out['compute_us_p50']:.0f}/"
          f"{out['compute_us_p99']:.0f} µs, p99 ratio vs bare {out['p99_ratio_vs_bare']:.2f} "
          f"(goals: p99 ≤ 100 µs, 0 overruns, ratio ≤ 2)")


if __name__ == "__main__":
    main()
