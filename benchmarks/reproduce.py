"""The whole ``labrig reproduce`` (issue 17's goal: within 60 s on this 2-core machine), on 2
processes and on 1, in the same run, beside a machine baseline.

    python -P benchmarks/reproduce.py [--repeat N] [--cases LIST] [--readings LIST] [--json]

Each repeat runs ``labrig reproduce --jobs 2`` then ``--jobs 1`` (the command's own path,
``labrig.cli.main``, every case and reading by default, seed 0, into a temporary directory), then
the baseline. Figures:

* ``wall_s``      the command from its start to its exit (the runs, the figures, the report
                  written), per jobs: every repeat, and the best.
* ``speedup``     best ``--jobs 1`` wall over best ``--jobs 2`` wall (and per repeat: the pair run
                  back to back under the same load).
* ``cases``       of the best ``--jobs 2`` run, from its results.json ``timing``: each case's wall
                  and CPU time in its worker (a 10-s virtual slew, recorded, with its design),
                  their mean, and each figure's drawing time.
* ``cpu_s``       the command's CPU with its workers' (reaped by its exit), per run;
                  ``cpu_over_cores_s`` the least over the cores: what the wall would be on an
                  otherwise idle machine that kept every core busy (a bound, not a measurement).
* ``machine_s``   a fixed workload independent of labrig, the same as benchmarks/virtual_slew.py's
                  (10 000 rounds of a 36×36 matrix–vector product and a 36-float Python loop), best
                  of the repeats, measured between the runs; ``wall_over_machine`` = best jobs-2
                  wall / machine_s compares runs made under different load or on other machines.
* ``others_cpu_percent``, ``steal_percent``  the shared machine's load over each run
                  (benchmarks/_machine.py: % of one core used by other processes than this one
                  and its workers, which the command has reaped by its exit, and the
                  hypervisor's steal).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

# ``python -P`` keeps this folder off sys.path; append it (after the packages, so nothing is
# shadowed) for the shared CPU accounting.
sys.path.append(str(Path(__file__).resolve().parent))
from _machine import (  # noqa: E402
    baseline_workload_s,
    machine_busy_s,
    own_cpu_s,
    steal_percent,
    steal_s,
)

SEED = 0
MACHINE_ROUNDS = 10_000


def _children_cpu_s() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_once(jobs: int, cases: str | None, readings: str | None) -> dict[str, Any]:
    """One ``labrig reproduce --jobs N``; its wall, its exit, its results.json timing."""
    from labrig import cli
    from labrig.commands import reproduce as command

    if command not in cli.COMMANDS:            # until labrig.commands registers it
        cli.COMMANDS = (*cli.COMMANDS, command)
    with tempfile.TemporaryDirectory(prefix="labrig-bench-reproduce-") as tmp:
        out = Path(tmp) / "out"
        argv = ["reproduce", "--out", str(out), "--jobs", str(jobs), "--seed", str(SEED),
                "--json"]
        if cases:
            argv += ["--cases", cases]
        if readings:
            argv += ["--readings", readings]
        busy0, own0, steal0 = machine_busy_s(), own_cpu_s() + _children_cpu_s(), steal_s()
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()) as printed:
            rc = cli.main(argv)
        wall = time.perf_counter() - t0
        own = own_cpu_s() + _children_cpu_s() - own0
        others = max(0.0, (machine_busy_s() - busy0) - own) / wall * 100.0
        summary = json.loads(printed.getvalue())
        timing = json.loads((out / "results.json").read_text(encoding="utf-8"))["timing"]
    return {"jobs": jobs, "exit_code": int(rc), "wall_s": wall, "cpu_s": own,
            "runs": summary["runs"], "failed": summary["failed"],
            "others_cpu_percent": others, "steal_percent": steal_percent(steal0, wall),
            "timing": timing}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--cases", default=None)
    ap.add_argument("--readings", default=None)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.repeat < 1:
        ap.error("--repeat must be >= 1")
    runs: dict[int, list[dict]] = {2: [], 1: []}
    machine = []
    for _ in range(args.repeat):
        for jobs in (2, 1):
            runs[jobs].append(run_once(jobs, args.cases, args.readings))
        machine.append(baseline_workload_s(MACHINE_ROUNDS))
    best = {j: min(rs, key=lambda r: r["wall_s"]) for j, rs in runs.items()}
    cases = best[2]["timing"]["cases"]
    case_wall = [v["wall_s"] for v in cases.values() if v["wall_s"] is not None]
    case_cpu = [v["cpu_s"] for v in cases.values() if v["cpu_s"] is not None]
    result = {
        "cores": len(os.sched_getaffinity(0)),
        "blas_threads_env": os.environ.get("OPENBLAS_NUM_THREADS"),
        "repeat": args.repeat, "cases_option": args.cases, "readings_option": args.readings,
        "runs": best[2]["runs"], "failed": best[2]["failed"],
        "wall_s": {str(j): [r["wall_s"] for r in rs] for j, rs in runs.items()},
        "best_wall_s": {str(j): r["wall_s"] for j, r in best.items()},
        # CPU of the command and its workers (reaped at its exit), and that over the cores: the
        # wall the run would take on an otherwise idle machine if it kept every core busy
        "cpu_s": {str(j): [r["cpu_s"] for r in rs] for j, rs in runs.items()},
        "cpu_over_cores_s": min(r["cpu_s"] for r in runs[2]) / len(os.sched_getaffinity(0)),
        "speedup": best[1]["wall_s"] / best[2]["wall_s"],
        "speedup_per_repeat": [b["wall_s"] / a["wall_s"] for a, b in zip(runs[2], runs[1])],
        "goal_60s_met": best[2]["wall_s"] <= 60.0,
        "case_wall_s": {k: v["wall_s"] for k, v in cases.items()},
        "case_cpu_s": {k: v["cpu_s"] for k, v in cases.items()},
        "case_wall_mean_s": statistics.fmean(case_wall) if case_wall else None,
        "case_cpu_mean_s": statistics.fmean(case_cpu) if case_cpu else None,
        "figure_wall_s": best[2]["timing"]["figures"],
        "machine_s": min(machine),
        "wall_over_machine": best[2]["wall_s"] / min(machine),
        "others_cpu_percent": {str(j): [r["others_cpu_percent"] for r in rs]
                               for j, rs in runs.items()},
        "steal_percent": {str(j): [r["steal_percent"] for r in rs] for j, rs in runs.items()},
        "load_average_1min": os.getloadavg()[0],
    }
    if args.json:
        print(json.dumps(result))
        return
    print(f"labrig reproduce: {result['runs']} runs ({len(result['failed'])} failed), "
          f"{args.repeat} repeat(s), {result['cores']} cores")
    print(f"{'jobs':>5}{'best wall s':>13}{'every run s':>24}{'others % core':>16}")
    for j in (2, 1):
        every = " ".join(f"{w:.1f}" for w in result["wall_s"][str(j)])
        oth = " ".join(f"{o:.0f}" for o in result["others_cpu_percent"][str(j)])
        print(f"{j:>5}{result['best_wall_s'][str(j)]:>13.1f}{every:>24}{oth:>16}")
    print(f"speedup --jobs 2 over --jobs 1: {result['speedup']:.2f} "
          f"(per repeat: {' '.join(f'{s:.2f}' for s in result['speedup_per_repeat'])}); "
          f"goal 60 s {'met' if result['goal_60s_met'] else 'NOT met'}")
    print(f"per case (best jobs-2 run): wall {result['case_wall_mean_s']:.2f} s mean, CPU "
          f"{result['case_cpu_mean_s']:.2f} s mean, over {len(case_wall)} cases; figures "
          + " ".join(f"{w:.1f}" for w in result["figure_wall_s"].values() if w is not None))
    print(f"CPU of the --jobs 2 run {min(result['cpu_s']['2']):.1f} s, over the cores "
          f"{result['cpu_over_cores_s']:.1f} s (its wall on an idle machine, at best)")
    print(f"machine baseline {result['machine_s']:.3f} s (wall / machine "
          f"{result['wall_over_machine']:.0f}); load average {result['load_average_1min']:.1f}")


if __name__ == "__main__":
    main()
