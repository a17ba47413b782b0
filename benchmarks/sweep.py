"""``labrig sweep``'s runners in slews per second: serially, on a local Dask cluster of 1 worker
and of 2, in the same run, on the same sweep (issue 18's Speed goals).

    python -P benchmarks/sweep.py [--samples N] [--json]
    OPENBLAS_NUM_THREADS=1 python -P benchmarks/sweep.py [--samples N] [--json]

The sweep is made here: the solar panel, 30° in t_f = 3 s, 6-s slews (ERA has 3 s of free decay),
``--samples`` samples (default 32) × 2 laws (labrig's design, the paper's gains) = 64 runs, EI,
the backlash gap, the drag coefficient and the gauges' c_s drawn as in
sweeps/solar-panel-robustness.yaml. (The default was 8 samples while a 6-s slew took ~0.8 s: 16
runs, ~13 s of work. At ~0.14 s a slew, 16 runs are ~2 s of work and 1.4 s of wall on 2 workers,
where each worker's cold first runs — the imports, a design per law — and the idle tail of the
last run weigh as much as the throughput asked about: 64 runs are again ~9 s of work.) Each way
of running it is ``labrig.sweep.runners``' own:

* ``serial``     ``run_serial`` in this process (``labrig sweep --workers 0``);
* ``dask-1``     ``run_on`` a ``LocalCluster`` of 1 worker process, ``dask-2`` of 2 (as
                 ``run_dask`` starts it: 127.0.0.1, no dashboard, one thread per worker). The
                 cluster's start (``startup_s``) is timed apart; ``profiler``: whether its
                 workers run Dask's statistical profiler (the runner turns it off). Every
                 worker is cold as the command's are: its first run of each law imports the
                 stack and designs the law.

Figures, per way:

* ``slews_per_s`` = runs / ``wall_s``, the wall from the first submit to the last row handed back.
* ``run_s``       Σ of each run's own time (``wall_s`` of its row: ``run_one`` from start to end,
                  on the worker), and its mean: "a slew's time".
* ``overhead``    what the runner adds per run: (workers × wall_s − Σ run_s) / runs, and as a
                  fraction of the mean run. On 1 worker that is the scheduling and transfer
                  overhead (the goal: <= 5 %); on 2 it also holds the idle tail of the last runs
                  (one worker done, the other on its last slew).
* ``stream``      the same split from the scheduler's task stream (``get_task_stream``, worker
                  clocks = this machine's): ``first_start_s`` (submit → the first compute
                  starting: the tasks' transfer, the worker's unpickling of the sweep and its
                  imports of labrig.sweep), ``gaps_s`` (Σ of each worker's idle time between a
                  compute's end and its next one's start: scheduling), ``wrap_s`` (Σ compute span
                  − Σ run_s: Dask's execution around ``run_one``), ``tail_s`` (the last compute's
                  end → its row here: result transfer), ``idle_end_s`` (Σ over workers of the
                  wait from its last compute's end to the last row: on 2 workers, the idle tail
                  of the runs' imbalance, not the scheduler's), ``transfer_s`` (Σ of any dependency
                  transfer the stream records).
* ``ratio``       dask-2's slews/s over dask-1's (the goal: >= 1.7 on this 2-core machine).
* ``rows_identical`` every column of every row equal to the serial run's (NaN = NaN), bar
                  ``wall_s`` — the reproducibility the issue asks for.

BLAS threads: a Dask nanny sets OPENBLAS_NUM_THREADS=1 (and the MKL/OMP counts) in its worker, so
the workers' OpenBLAS runs one thread; the serial run in this process runs numpy's default (one per
core) unless the variable is set before the script starts. ``blas_threads`` says which each way
ran (asked of OpenBLAS itself); run the script both ways to compare.

Machine: the shared 2-core machine's load over each way's wall — ``others_cpu_percent`` (% of
one core the rest of the machine used: every CPU's busy time less this process's, the nannies'
and the workers') and ``steal_percent`` (the hypervisor's), from benchmarks/_machine.py.
"""

from __future__ import annotations

import argparse
import ctypes
import glob
import json
import math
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
from _machine import machine_busy_s, own_cpu_s, steal_percent, steal_s  # noqa: E402

MAX_SAMPLES = 1000
SWEEP = """\
# benchmarks/sweep.py's sweep: the solar panel's robustness file, shortened to 6-s slews.
rig: solar-panel
target_deg: 30
t_f: 3.0
duration: 6.0
samples: {samples}
seed: 18
laws:
  - {{name: design}}
  - {{name: paper, gains: paper}}
parameters:
  - {{key: beam.EI, distribution: normal, std: 0.2}}
  - {{key: sim.backlash.gap, distribution: log-uniform, low: 0.5, high: 2.0}}
  - {{key: sim.drag.Cd, distribution: log-uniform, low: 0.5, high: 2.0}}
  - {{key: sim.true_c_s, distribution: normal, std: 0.03}}
"""


def blas_threads() -> int | None:
    """The thread count numpy's OpenBLAS runs with in this process (None if it cannot be asked)."""
    import numpy as np

    libs = glob.glob(os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs",
                                  "libscipy_openblas*.so"))
    for path in libs:
        lib = ctypes.CDLL(path)
        for name in ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads"):
            fn = getattr(lib, name, None)
            if fn is not None:
                return int(fn())
    return None


def _profiler() -> bool:
    """Whether this Dask worker samples its tasks' stacks (distributed.worker.profile)."""
    import dask.config

    return bool(dask.config.get("distributed.worker.profile.enabled"))


def _cpu_of(pids: list[int]) -> float:
    """CPU seconds (user + system) so far of these processes (0 for one that is gone)."""
    import psutil

    total = 0.0
    for pid in pids:
        try:
            t = psutil.Process(pid).cpu_times()
        except psutil.Error:
            continue
        total += t.user + t.system
    return total


class Load:
    """The machine's load over a span: other processes' CPU and the hypervisor's steal."""

    def __init__(self, pids: list[int]) -> None:
        self.pids = pids
        self.busy0, self.own0 = machine_busy_s(), own_cpu_s()
        self.theirs0, self.steal0 = _cpu_of(pids), steal_s()
        self.t0 = time.perf_counter()

    def done(self) -> dict[str, float]:
        wall = time.perf_counter() - self.t0
        ours = (own_cpu_s() - self.own0) + (_cpu_of(self.pids) - self.theirs0)
        others = max(0.0, (machine_busy_s() - self.busy0) - ours) / wall * 100.0
        return {"others_cpu_percent": round(others, 1),
                "steal_percent": round(steal_percent(self.steal0, wall), 1)}


def _figures(name: str, workers: int, rows: list[dict], wall: float) -> dict[str, Any]:
    run_s = [float(r["wall_s"]) for r in rows]
    n = len(rows)
    per_run = (max(workers, 1) * wall - sum(run_s)) / n
    mean = sum(run_s) / n
    return {"way": name, "workers": workers, "runs": n, "wall_s": round(wall, 3),
            "slews_per_s": round(n / wall, 3), "run_s_sum": round(sum(run_s), 3),
            "run_s_mean": round(mean, 4), "run_s_median": round(statistics.median(run_s), 4),
            "run_s_max": round(max(run_s), 4),
            "overhead": {"per_run_s": round(per_run, 4), "fraction": round(per_run / mean, 4)}}


def run_serial_way(sweep: Any) -> tuple[dict, list[dict]]:
    from labrig.sweep.runners import run_serial

    rows: list[dict] = []
    load = Load([])
    t0 = time.perf_counter()
    run_serial(sweep, sweep.keys(), rows.append)
    wall = time.perf_counter() - t0
    out = _figures("serial", 0, rows, wall)
    out.update(startup_s=0.0, blas_threads=[blas_threads()], **load.done())
    return out, rows


def _stream(data: list[dict], submitted: float, last_row: float, run_s: float) -> dict:
    """The task stream's split of the runner's time (see the module's docstring)."""
    computes: dict[str, list[tuple[float, float]]] = {}
    transfer = 0.0
    for task in data:
        for ss in task.get("startstops", ()):
            if ss["action"] == "compute":
                computes.setdefault(str(task.get("worker")), []).append((ss["start"], ss["stop"]))
            elif ss["action"] == "transfer":
                transfer += ss["stop"] - ss["start"]
    spans = sorted(s for v in computes.values() for s in v)
    gaps = 0.0
    for v in computes.values():
        v.sort()
        gaps += sum(max(0.0, b[0] - a[1]) for a, b in zip(v, v[1:]))
    compute = sum(b - a for a, b in spans)
    # Each worker's wait from its last compute's end to the sweep's last row: the 2-worker
    # sweep's idle tail (one worker done, the other on its last run), the runs' imbalance.
    idle_end = sum(last_row - max(b for _, b in v) for v in computes.values())
    return {"tasks": len(spans), "first_start_s": round(spans[0][0] - submitted, 4),
            "idle_end_s": round(idle_end, 4),
            "gaps_s": round(gaps, 4), "wrap_s": round(compute - run_s, 4),
            "tail_s": round(last_row - max(b for _, b in spans), 4),
            "transfer_s": round(transfer, 4)}


def run_dask_way(sweep: Any, workers: int) -> tuple[dict, list[dict]]:
    from distributed import get_task_stream

    from labrig.sweep.runners import _client, run_on

    t0 = time.perf_counter()
    client, cluster = _client(None, workers)
    startup = time.perf_counter() - t0
    rows: list[dict] = []
    arrived = [0.0]

    def on_row(row: dict) -> None:
        rows.append(row)
        arrived[0] = time.time()

    try:
        pids = list(client.run(os.getpid).values()) + list(client.run(os.getpid,
                                                                       nanny=True).values())
        threads = sorted(client.run(blas_threads).values(), key=lambda x: (x is None, x))
        profiler = sorted(set(client.run(_profiler).values()))
        load = Load(pids)
        with get_task_stream(client) as ts:
            submitted, t1 = time.time(), time.perf_counter()
            run_on(client, sweep, sweep.keys(), on_row)
            wall = time.perf_counter() - t1
        machine = load.done()
        out = _figures(f"dask-{workers}", workers, rows, wall)
        out.update(startup_s=round(startup, 3), blas_threads=threads, profiler=profiler,
                   **machine,
                   stream=_stream(ts.data, submitted, arrived[0],
                                  sum(float(r["wall_s"]) for r in rows)))
    finally:
        client.close()
        cluster.close()
    return out, rows


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


def differences(rows: list[dict], reference: list[dict]) -> list[str]:
    """What differs from the reference rows (by key; every column but wall_s): '' if nothing."""
    ref = {(r["sample"], r["law"]): r for r in reference}
    got = {(r["sample"], r["law"]): r for r in rows}
    out = []
    if sorted(got) != sorted(ref) or len(rows) != len(got):
        out.append(f"keys: {len(rows)} rows, {len(got)} distinct, {len(ref)} expected")
    for key in sorted(set(got) & set(ref)):
        for col in ref[key]:
            if col != "wall_s" and not _same(got[key].get(col), ref[key][col]):
                out.append(f"{key} {col}: {got[key].get(col)!r} != {ref[key][col]!r}")
    return out


def _samples(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = -1
    if not 1 <= n <= MAX_SAMPLES:
        raise argparse.ArgumentTypeError(f"must be an integer within [1, {MAX_SAMPLES}], got "
                                         f"{text[:40]!r}")
    return n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=_samples, default=32,
                    help="samples of the sweep (x 2 laws = the runs; default 32)")
    ap.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = ap.parse_args(argv)
    # Read now: a LocalCluster's nannies set the BLAS variables in this process's environment too
    # (distributed's nanny.pre-spawn-environ), after this process's OpenBLAS has read it.
    blas_env = os.environ.get("OPENBLAS_NUM_THREADS")

    from labrig.sweep.spec import load as load_sweep

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench-sweep.yaml"
        path.write_text(SWEEP.format(samples=args.samples))
        sweep = load_sweep(path)
    serial, reference = run_serial_way(sweep)
    ways = [serial]
    for workers in (1, 2):
        fig, rows = run_dask_way(sweep, workers)
        diff = differences(rows, reference)
        fig["rows_identical"] = not diff
        fig["row_differences"] = diff[:10]
        ways.append(fig)
    one, two = ways[1], ways[2]
    result = {"sweep": {"rig": "solar-panel", "samples": args.samples,
                        "laws": [law.name for law in sweep.laws], "runs": len(sweep.keys()),
                        "duration_s": sweep.file.duration, "rate_hz": sweep.file.rate_hz},
              "openblas_num_threads_env": blas_env,
              "cpus": len(os.sched_getaffinity(0)), "ways": ways,
              "ratio_2_over_1": round(two["slews_per_s"] / one["slews_per_s"], 3),
              "ratio_goal": 1.7, "overhead_fraction_1_worker": one["overhead"]["fraction"],
              "overhead_goal": 0.05,
              "rows_identical": all(w.get("rows_identical", True) for w in ways)}
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        _print(result)
    return 0 if result["rows_identical"] else 1


def _print(r: dict) -> None:
    s = r["sweep"]
    print(f"sweep: {s['rig']}, {s['samples']} samples x {len(s['laws'])} laws = {s['runs']} "
          f"runs of {s['duration_s']} s at {s['rate_hz']} Hz; OPENBLAS_NUM_THREADS="
          f"{r['openblas_num_threads_env']}; {r['cpus']} CPUs")
    for w in r["ways"]:
        o = w["overhead"]
        print(f"  {w['way']:7s} {w['slews_per_s']:6.3f} slews/s  wall {w['wall_s']:7.2f} s "
              f"(start-up {w['startup_s']:.2f} s)  run mean {w['run_s_mean']:.3f} s, median "
              f"{w['run_s_median']:.3f} s  overhead {o['per_run_s'] * 1e3:7.1f} ms/run "
              f"= {o['fraction'] * 100:5.2f} %  BLAS threads {w['blas_threads']}  "
              f"others {w['others_cpu_percent']:.0f} %  steal {w['steal_percent']:.0f} %")
        if "stream" in w:
            t = w["stream"]
            print(f"          workers' profiler {w['profiler']}; task stream: first start "
                  f"{t['first_start_s'] * 1e3:.0f} ms, gaps "
                  f"{t['gaps_s'] * 1e3:.0f} ms, Dask's wrap {t['wrap_s'] * 1e3:.0f} ms, last "
                  f"result {t['tail_s'] * 1e3:.0f} ms, workers idle at the end "
                  f"{t['idle_end_s'] * 1e3:.0f} ms, transfers {t['transfer_s'] * 1e3:.0f} ms;"
                  f" rows identical to serial: {'yes' if w['rows_identical'] else 'NO'}")
            for d in w["row_differences"]:
                print(f"            {d}")
    print(f"  2 workers / 1 worker: {r['ratio_2_over_1']:.3f} (goal >= {r['ratio_goal']})")
    print(f"  overhead on 1 worker: {r['overhead_fraction_1_worker'] * 100:.2f} % of a run "
          f"(goal <= {r['overhead_goal'] * 100:.0f} %)")


if __name__ == "__main__":
    sys.exit(main())
