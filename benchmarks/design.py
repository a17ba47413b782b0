"""Wall time of `labrig design` including the 1 kHz gain schedule over t_f (goal: < 1 s).

Prints a table, or with --json one object with `design_wall_s` (the slowest rig: median wall time of
the whole `labrig design --torque-shaping` process, start-up included) and per-rig figures: the
in-process design time and, as baselines measured in the same run, one scipy CARE solve on the
same plant and a bare `python -c "import numpy, scipy.linalg, yaml"` process (the floor that
start-up alone costs on this machine).
Run: python benchmarks/design.py [--json] [--repeat N]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

import scipy.linalg as sla

from labrig import config
from labrig.control import design
from labrig.report import design_report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    def process_wall(cmd: list[str]) -> float:
        walls = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
            walls.append(time.perf_counter() - t0)
        return statistics.median(walls)

    bare = process_wall([sys.executable, "-c", "import numpy, scipy.linalg, yaml"])
    rows = {}
    for name in config.shipped_rigs():
        walls, cares = [], []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            cfg = config.load(name)                       # what `labrig design` does, end to end
            design_report(cfg, schedule_dt=1e-3)
            walls.append(time.perf_counter() - t0)
            d = design(cfg)
            t0 = time.perf_counter()
            sla.solve_continuous_are(d.A, d.B, d.C.T @ d.Q @ d.C, d.R)
            cares.append(time.perf_counter() - t0)
        base_cmd = [sys.executable, "-m", "labrig.cli", "design", "--rig", name]
        proc = process_wall(base_cmd)
        proc_ts = process_wall(base_cmd + ["--torque-shaping"])
        rows[name] = {"design_wall_s": proc, "torque_shaping_wall_s": proc_ts,
                      "in_process_s": statistics.median(walls),
                      "care_s": statistics.median(cares), "slew_time_s": cfg.controller.slew_time,
                      "ratio_vs_bare_start": proc / bare}
    worst = max(r["design_wall_s"] for r in rows.values())
    if args.json:
        print(json.dumps({"design_wall_s": worst, "goal_s": 1.0, "bare_start_s": bare,
                          "rigs": rows}))
        return
    print(f"{'rig':<14}{'t_f (s)':>8}{'process (s)':>13}{'+torque (s)':>13}{'in-process (s)':>16}"
          f"{'one CARE (s)':>14}{'÷ bare start':>14}")
    for name, r in rows.items():
        print(f"{name:<14}{r['slew_time_s']:>8.2f}{r['design_wall_s']:>13.3f}"
              f"{r['torque_shaping_wall_s']:>13.3f}{r['in_process_s']:>16.3f}"
              f"{r['care_s']:>14.5f}{r['ratio_vs_bare_start']:>14.2f}")
    print(f"bare python + numpy + scipy.linalg + yaml start: {bare:.3f} s")
    print(f"slowest `labrig design` incl. the 1 kHz schedule: {worst:.3f} s (goal < 1 s)")


if __name__ == "__main__":
    main()
