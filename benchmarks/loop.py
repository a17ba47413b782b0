"""The control loop at 1 kHz in real time on the simulated rig, beside a bare timing loop.

Goals (issue 4): p99 period error ≤ 100 µs, no overruns on an idle machine, loop p99 within 2× the
bare loop's. The bare loop is the same sleep-then-spin pacing (labrig.loop.WallClock) on the same
deadline grid (a start more than a period late is an overrun and re-anchors the grid, as in the
control loop) doing nothing else, measured in the same run: the machine's own limit. Its overruns
(``bare_overruns``) are stalls of the machine itself, which no loop can avoid.

The bare loop runs half its time before the control loop and half after, so a machine whose
load drifts during the run weighs on both alike.

``others_cpu_percent``: CPU time of everything else on the machine during the control loop (from
/proc/stat, less this process's own), in % of one core. ``steal_percent`` (and
``bare_steal_percent``): time the hypervisor held this virtual machine's CPUs while they had work,
in % of one core — on a VM, the stalls no guest can prevent. Figures from a run where either is
more than a few % are not an idle machine's.
``--rt``: SCHED_FIFO for the whole benchmark (bare and control loop alike), as ``labrig slew --rt``.
``work_cpu_us_p99``/``_max``: the loop thread's own CPU per tick (read to record, watchdog and the
next ``DAQ.idle()``; time.thread_time, which leaves out time the thread was runnable but not run,
and on a VM with steal accounting the time stolen); ``cpu_bound_ticks``: ticks whose own CPU
exceeded the period — the overruns the loop would have on a machine that never stalled it.
Run: python -P benchmarks/loop.py [--seconds 10] [--rig steel-beam] [--json] [--no-record] [--spin S] [--rt]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

import sys
from pathlib import Path as _Path

# ``python -P`` keeps this folder off sys.path; append it (after the packages, so nothing is shadowed).
sys.path.append(str(_Path(__file__).resolve().parent))
from _machine import (machine_busy_s, others_cpu_percent, own_cpu_s, set_rt, steal_percent,  # noqa: E402
                      steal_s)

from labrig import config
from labrig.control import design
from labrig.loop import SPIN_S, TIMER_SLACK_NS, SlewLoop, SlewOptions, WallClock, set_timer_slack
from labrig.rig import build_rig


def bare_loop(seconds: float, dt: float, spin_s: float | None = None) -> tuple[np.ndarray, int]:
    """|period error| (µs) of each tick and the overruns of the pacing alone (the control loop's
    grid: a start more than a period late re-anchors it)."""
    clock = WallClock(dt if spin_s is None else spin_s)      # None: the whole period, as the loop
    n = int(round(seconds / dt))
    err = np.empty(n)
    overruns = 0
    old_slack = set_timer_slack(TIMER_SLACK_NS)          # as the armed loop does
    try:
        next_deadline = clock.now() + dt
        for k in range(n):
            deadline = next_deadline
            clock.wait_until(deadline)
            t = clock.now()
            err[k] = t - deadline
            next_deadline = deadline + dt
            if t > next_deadline:
                next_deadline = t + dt
                overruns += 1
    finally:
        if old_slack is not None:
            set_timer_slack(old_slack)
    return np.abs(err) * 1e6, overruns






def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rig", default="steel-beam")
    ap.add_argument("--no-record", action="store_true")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--spin", type=float, default=None,
                    help=f"spin window before each deadline, s (default: the whole period, as labrig.loop; "
                         f"{SPIN_S} is the sleep-then-spin window labrig slew --spin {SPIN_S * 1e3:g} gives)")
    ap.add_argument("--rt", action="store_true", help="SCHED_FIFO for the bare and the control loop")
    args = ap.parse_args()
    rt = set_rt() if args.rt else "off"
    dt = 1e-3
    steal0, tb0 = steal_s(), time.perf_counter()
    bare1, over1 = bare_loop(args.seconds / 2, dt, args.spin)
    bare_wall = time.perf_counter() - tb0
    bare_steal = steal_s() - steal0
    cfg = config.load(args.rig)
    with tempfile.TemporaryDirectory() as tmp:
        opts = SlewOptions(target=cfg.controller.slew_angle, duration=args.seconds, realtime=True,
                           record_root=None if args.no_record else Path(tmp), install_signals=False,
                           overrun_limit=10**9, spin_s=args.spin)
        loop_ = SlewLoop(build_rig(cfg), design(cfg), opts)
        busy0, own0, steal0 = machine_busy_s(), own_cpu_s(), steal_s()
        t0 = time.perf_counter()
        res = loop_.run()
        wall = time.perf_counter() - t0
        others = others_cpu_percent(busy0, own0, wall)
        steal = steal_percent(steal0, wall)
    steal0, tb0 = steal_s(), time.perf_counter()
    bare2, over2 = bare_loop(args.seconds / 2, dt, args.spin)
    bare_wall += time.perf_counter() - tb0
    bare_steal += steal_s() - steal0
    bare, bare_overruns = np.concatenate([bare1, bare2]), over1 + over2
    loop = res.summary["loop"]
    out = {"p50_period_error_us": loop["period_error_us"]["p50"], "p99_period_error_us": loop["period_error_us"]["p99"],
           "max_period_error_us": loop["period_error_us"]["max"], "overruns": loop["overruns"],
           "ticks": loop["ticks"], "compute_us_p50": loop["compute_us"]["p50"],
           "compute_us_p99": loop["compute_us"]["p99"], "work_cpu_us_p99": loop["work_cpu_us"]["p99"],
           "work_cpu_us_max": loop["work_cpu_us"]["max"], "cpu_bound_ticks": loop["cpu_bound_ticks"],
           "bare_p50_period_error_us": float(np.percentile(bare, 50)),
           "bare_p99_period_error_us": float(np.percentile(bare, 99)),
           "bare_max_period_error_us": float(bare.max()), "bare_overruns": bare_overruns,
           "recording": not args.no_record, "spin_s": loop["spin_s"], "wall_s": wall,
           "others_cpu_percent": round(others, 1), "steal_percent": round(steal, 1),
           "bare_steal_percent": round(100.0 * bare_steal / bare_wall, 1), "rt": rt}
    out["p99_ratio_vs_bare"] = out["p99_period_error_us"] / max(out["bare_p99_period_error_us"], 1e-9)
    if args.json:
        print(json.dumps(out))
        return
    print(f"{'':<22}{'p50 µs':>10}{'p99 µs':>10}{'max µs':>10}")
    print(f"{'bare sleep+spin':<22}{out['bare_p50_period_error_us']:>10.1f}{out['bare_p99_period_error_us']:>10.1f}"
          f"{out['bare_max_period_error_us']:>10.0f}")
    print(f"{'control loop':<22}{out['p50_period_error_us']:>10.1f}{out['p99_period_error_us']:>10.1f}"
          f"{out['max_period_error_us']:>10.0f}")
    print(f"ticks {out['ticks']}, overruns {out['overruns']} (bare loop: {bare_overruns}), compute p50/p99 "
          f"{out['compute_us_p50']:.0f}/{out['compute_us_p99']:.0f} µs, p99 ratio vs bare "
          f"{out['p99_ratio_vs_bare']:.2f} (goals: p99 ≤ 100 µs, 0 overruns, ratio ≤ 2); loop thread CPU per "
          f"tick p99/max {out['work_cpu_us_p99']:.0f}/{out['work_cpu_us_max']:.0f} µs, "
          f"{out['cpu_bound_ticks']} ticks over the period; "
          f"other processes {others:.1f} % of a core, hypervisor steal {steal:.1f} % "
          f"(bare loop: {out['bare_steal_percent']:.1f} %), real-time priority {rt}")


if __name__ == "__main__":
    main()
