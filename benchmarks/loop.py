"""The control loop at 1 kHz in real time on the simulated rig, beside a bare timing loop.

Goals (issue 4): p99 period error ≤ 100 µs, no overruns on an idle machine, loop p99 within 2× the
bare loop's. The bare loop is the same sleep-then-spin pacing (labrig.loop.WallClock) on the same
deadline grid (a start more than a period late is an overrun and re-anchors the grid, as in the
control loop) doing nothing else, measured in the same run: the machine's own limit. Its overruns
(``bare_overruns``) are stalls of the machine itself, which no loop can avoid.

The bare loop runs half its time before the control loop and half after, so a machine whose
load drifts during the run weighs on both alike. ``--repeat N`` makes N such measurements in a
row and pools every tick of each loop (p50/p99/max over all of them; overruns summed), with each
run's own figures under ``runs``. Why: on the VM of docs/benchmarks.md the host has windows of
0.3–0.5 s in which nearly every tick of a spinning loop — the bare loop's as the control loop's —
ends 3–20 µs late (the spin itself pauses; it is not the tick's work, which leaves ~0.8 ms of
slack). A window lands in one 10-s run of the two and not the other at random, and alone moves a
p99 of ~2 µs to ~10 µs; pooled over several runs, both loops sample the same machine.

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
``--backend emulator``: the simulated rig in its own process behind a pty, driven through the serial
backend (labrig.sim.emulator); the loop thread no longer computes the physics. ``skipped_samples``:
samples a late tick skipped to use the newest (the device kept sampling through the stall).
``others_cpu_percent`` then includes the device process.
Run: python -P benchmarks/loop.py [--seconds 10] [--repeat 1] [--rig steel-beam]
     [--backend sim|emulator] [--json] [--no-record] [--spin S] [--rt]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from labrig import config
from labrig.control import design
from labrig.loop import SPIN_S, TIMER_SLACK_NS, SlewLoop, SlewOptions, WallClock, set_timer_slack
from labrig.rig import build_rig

# ``python -P`` keeps this folder off sys.path; append it (after the packages, so nothing is
# shadowed).
sys.path.append(str(Path(__file__).resolve().parent))
from _machine import (  # noqa: E402
    machine_busy_s,
    others_cpu_percent,
    own_cpu_s,
    set_rt,
    steal_percent,
    steal_s,
)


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






def _pair(args, cfg, tmp: Path, k: int) -> dict:
    """One measurement: the bare loop for half of ``--seconds``, the control loop for ``--seconds``,
    the bare loop for the other half. Returns the per-tick arrays and the run's own figures."""
    dt = 1e-3
    steal0, tb0 = steal_s(), time.perf_counter()
    bare1, over1 = bare_loop(args.seconds / 2, dt, args.spin)
    bare_wall = time.perf_counter() - tb0
    bare_steal = steal_s() - steal0
    opts = SlewOptions(target=cfg.controller.slew_angle, duration=args.seconds, realtime=True,
                       record_root=None if args.no_record else tmp / f"run{k}",
                       install_signals=False, overrun_limit=10**9, spin_s=args.spin)
    if args.backend == "emulator":
        rig = build_rig(cfg, "emulator", realtime=True, sample_rate=1.0 / dt,
                        device_cpus=args.device_cpus, device_spin_s=args.device_spin)
    else:
        rig = build_rig(cfg)
    loop_ = SlewLoop(rig, design(cfg), opts)
    busy0, own0, steal0 = machine_busy_s(), own_cpu_s(), steal_s()
    t0 = time.perf_counter()
    try:
        res = loop_.run()
    finally:
        rig.release()
    wall = time.perf_counter() - t0
    others = others_cpu_percent(busy0, own0, wall)
    steal = steal_percent(steal0, wall)
    steal0, tb0 = steal_s(), time.perf_counter()
    bare2, over2 = bare_loop(args.seconds / 2, dt, args.spin)
    bare_wall += time.perf_counter() - tb0
    bare_steal += steal_s() - steal0
    bare = np.concatenate([bare1, bare2])
    lp = res.summary["loop"]
    arrays = dict(loop_.timing_us(), bare=bare)  # the series the summary's percentiles come from
    run = {"p99_period_error_us": round(lp["period_error_us"]["p99"], 2),
           "bare_p99_period_error_us": round(float(np.percentile(bare, 99)), 2),
           "max_period_error_us": round(lp["period_error_us"]["max"], 1),
           "overruns": lp["overruns"], "bare_overruns": over1 + over2,
           "skipped_samples": lp["skipped_samples"],
           "exit_status": res.exit_status,
           "steal_percent": round(steal, 1),
           "bare_steal_percent": round(100.0 * bare_steal / bare_wall, 1),
           "others_cpu_percent": round(others, 1)}
    run["p99_ratio_vs_bare"] = round(run["p99_period_error_us"]
                                     / max(run["bare_p99_period_error_us"], 1e-9), 2)
    return {"arrays": arrays, "run": run, "loop": lp, "wall": wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=1,
                    help="measurements (bare half, control loop, bare half) in a row; "
                         "figures pool every tick")
    ap.add_argument("--rig", default="steel-beam")
    ap.add_argument("--no-record", action="store_true")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--spin", type=float, default=None,
                    help="spin window before each deadline, s (default: the whole period, "
                         f"as labrig.loop; {SPIN_S} is the sleep-then-spin window labrig slew "
                         f"--spin {SPIN_S * 1e3:g} gives)")
    ap.add_argument("--rt", action="store_true",
                    help="SCHED_FIFO for the bare and the control loop")
    ap.add_argument("--backend", choices=("sim", "emulator"), default="sim",
                    help="the simulated rig in this process (sim), or in its own behind a pty "
                         "(emulator: the benchmark and the device each pinned to a CPU, as "
                         "labrig slew does)")
    ap.add_argument("--device-spin", type=float, default=None, metavar="S",
                    help="emulator: s it spins before each sample instant "
                         "(default: labrig.sim.emulator.SPIN_S)")
    args = ap.parse_args()
    if args.repeat < 1 or not args.seconds > 0:
        ap.error("--repeat must be ≥ 1 and --seconds > 0")
    args.device_cpus, loop_cpu = None, None
    if args.backend == "emulator":
        from labrig.sim.emulator import placement

        loop_cpu, args.device_cpus = placement(None)
        if loop_cpu is not None and args.device_cpus:
            os.sched_setaffinity(0, {loop_cpu})       # the bare loop and the control loop alike
    rt = set_rt() if args.rt else "off"
    cfg = config.load(args.rig)
    with tempfile.TemporaryDirectory() as tmp:
        pairs = [_pair(args, cfg, Path(tmp), k) for k in range(args.repeat)]
    pool = {key: np.concatenate([p["arrays"][key] for p in pairs]) for key in pairs[0]["arrays"]}
    pe, comp, work, bare = pool["period_error"], pool["compute"], pool["work_cpu"], pool["bare"]
    runs = [p["run"] for p in pairs]
    last = pairs[-1]["loop"]
    wall = sum(p["wall"] for p in pairs)
    pct = lambda a, q: float(np.percentile(a, q)) if a.size else float("nan")   # noqa: E731
    out = {"p50_period_error_us": pct(pe, 50), "p99_period_error_us": pct(pe, 99),
           "max_period_error_us": pct(pe, 100), "overruns": sum(r["overruns"] for r in runs),
           "ticks": int(pe.size), "compute_us_p50": pct(comp, 50), "compute_us_p99": pct(comp, 99),
           "work_cpu_us_p99": pct(work, 99), "work_cpu_us_max": pct(work, 100),
           "cpu_bound_ticks": int(np.count_nonzero(work > 1e3)),
           "bare_p50_period_error_us": pct(bare, 50), "bare_p99_period_error_us": pct(bare, 99),
           "bare_max_period_error_us": pct(bare, 100),
           "bare_overruns": sum(r["bare_overruns"] for r in runs),
           "recording": not args.no_record, "spin_s": last["spin_s"], "wall_s": wall,
           "repeat": args.repeat,
           "backend": args.backend, "loop_cpu": loop_cpu, "device_spin_s": args.device_spin,
           "device_cpus": sorted(args.device_cpus) if args.device_cpus else None,
           "skipped_samples": sum(r["skipped_samples"] for r in runs),
           "others_cpu_percent": round(float(np.mean([r["others_cpu_percent"] for r in runs])), 1),
           "steal_percent": round(float(np.mean([r["steal_percent"] for r in runs])), 1),
           "bare_steal_percent": round(float(np.mean([r["bare_steal_percent"] for r in runs])), 1),
           "rt": rt,
           "runs": runs}
    out["p99_ratio_vs_bare"] = (out["p99_period_error_us"]
                                / max(out["bare_p99_period_error_us"], 1e-9))
    if args.json:
        print(json.dumps(out))
        return
    every = f" (every tick of {args.repeat} runs)" if args.repeat > 1 else ""
    print(f"{'':<22}{'p50 µs':>10}{'p99 µs':>10}{'max µs':>10}{every}")
    print(f"{'bare loop':<22}{out['bare_p50_period_error_us']:>10.1f}"
          f"{out['bare_p99_period_error_us']:>10.1f}{out['bare_max_period_error_us']:>10.0f}")
    print(f"{'control loop':<22}{out['p50_period_error_us']:>10.1f}"
          f"{out['p99_period_error_us']:>10.1f}{out['max_period_error_us']:>10.0f}")
    print(f"ticks {out['ticks']}, overruns {out['overruns']} (bare loop: {out['bare_overruns']}), "
          f"compute p50/p99 {out['compute_us_p50']:.0f}/{out['compute_us_p99']:.0f} µs, "
          f"p99 ratio vs bare {out['p99_ratio_vs_bare']:.2f} "
          "(goals: p99 ≤ 100 µs, 0 overruns, ratio ≤ 2); "
          "loop thread CPU per tick p99/max "
          f"{out['work_cpu_us_p99']:.0f}/{out['work_cpu_us_max']:.0f} µs, "
          f"{out['cpu_bound_ticks']} ticks over the period; "
          f"other processes {out['others_cpu_percent']:.1f} % of a core, "
          f"hypervisor steal {out['steal_percent']:.1f} % "
          f"(bare loop: {out['bare_steal_percent']:.1f} %), real-time priority {rt}; "
          f"backend {args.backend}"
          + (f" (loop on CPU {loop_cpu}, device on {out['device_cpus']}), "
             f"{out['skipped_samples']} samples skipped"
             if args.backend == "emulator" else ""))
    if args.repeat > 1:
        for k, r in enumerate(runs):
            print(f"  run {k + 1}: p99 {r['p99_period_error_us']:.1f} µs "
                  f"(bare {r['bare_p99_period_error_us']:.1f}, "
                  f"ratio {r['p99_ratio_vs_bare']:.2f}), max {r['max_period_error_us']:.0f} µs, "
                  f"overruns {r['overruns']} (bare {r['bare_overruns']}), "
                  f"steal {r['steal_percent']:.1f} %, {r['exit_status']}")


if __name__ == "__main__":
    main()
