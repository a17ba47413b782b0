"""The cost of live rerun streaming (labrig.live) at 1 kHz.

1. CPU: real loop rows (steel-beam: 3 strains + angle, target, command, DAC, limits, status, timing:
   more than 10 channels) are handed to a LiveStream at 1 kHz by a producer that sleeps between
   rows, once with streaming and once without; the difference in CPU time (this process's, all
   threads and rerun's native ones included, plus the streaming process's own after its start-up)
   over the wall time is the streaming cost, in % of one core. Goal ≤ 5 %.
2. Loop timing: real-time slews on the simulated rig, streaming off and on, in the same run,
   ``--repeat`` pairs in alternating order (off on, on off, ...); the ratio of the median p99
   period errors (on ÷ off). Goal ≤ 1.2. ``others_cpu_percent``: what the rest of the machine
   used meanwhile (from /proc/stat), in % of a core — with streaming on that includes the
   streaming process's few % — and ``steal_percent`` the hypervisor's steal (benchmarks/loop.py):
   figures taken while either is well above that are not an idle machine's.
   ``p99_ratio_calm_pairs``: the median of on ÷ off over the pairs (k-th off and on slews, back to
   back) in which both had under 2 % steal (``calm_pairs`` of them). ``p99_ratio_pooled``: the p99
   over every tick of the on slews ÷ the same over the off slews (``p99_pooled_off_us``/``_on_us``).

Sink: an .rrd file in a temporary directory (encoding and I/O included; no viewer needed).
Why 20 pairs of 3-s slews by default: on the VM of docs/benchmarks.md a slew's p99 is bimodal,
~2 µs or ~11 µs, by whether one of the VM's late-tick windows (benchmarks/loop.py) fell in it,
with streaming off as on; with 3 pairs the median ratio swung 0.25–4.9 from run to run, with 20
pairs 0.36–0.78 (calm pairs 0.93–0.99, pooled 0.60–0.86).
Run: python -P benchmarks/live.py [--seconds 3] [--repeat 20] [--cpu-seconds 10] [--spin S] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from labrig import config
from labrig.control import design
from labrig.live import LiveStream
from labrig.loop import SlewLoop, SlewOptions
from labrig.rig import build_rig

# ``python -P`` keeps this folder off sys.path; append it (after the packages, so nothing is
# shadowed).
sys.path.append(str(Path(__file__).resolve().parent))
from _machine import (  # noqa: E402
    machine_busy_s,
    others_cpu_percent,
    own_cpu_s,
    steal_percent,
    steal_s,
)


class _Collect:
    def __init__(self) -> None:
        self.rows: list[dict] = []

    def put_nowait(self, row: dict) -> None:
        self.rows.append(row)




def _sample_rows(cfg) -> list[dict]:
    c = _Collect()
    opts = SlewOptions(target=cfg.controller.slew_angle, realtime=False, record_root=None,
                       install_signals=False, stream=c)
    SlewLoop(build_rig(cfg), design(cfg), opts).run()
    return c.rows


def _produce(rows: list[dict], seconds: float, stream, rate: float = 1000.0) -> tuple[float, float]:
    """Hand rows to ``stream`` at ``rate`` (sleeping, not spinning); returns (wall, cpu) seconds."""
    n = int(seconds * rate)
    dt = 1.0 / rate
    cpu0, t0 = own_cpu_s(), time.perf_counter()
    for k in range(n):
        row = dict(rows[k % len(rows)], tick=k, t_s=k * dt)
        if stream is not None:
            stream.put_nowait(row)
        delay = t0 + (k + 1) * dt - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    if stream is not None:
        stream.close()
    return time.perf_counter() - t0, own_cpu_s() - cpu0


CALM_STEAL = 2.0      # % of a core: a slew with less hypervisor steal than this counts as calm


def _started(live: LiveStream) -> LiveStream:
    """Wait until the sink is attached (importing rerun and attaching is a one-time cost, before
    arming)."""
    t0 = time.monotonic()
    while not live._live and not live.warnings and time.monotonic() - t0 < 30:
        time.sleep(0.01)
    return live




def _slew_p99(cfg, seconds: float, stream, spin_s: float | None = None) -> dict:
    opts = SlewOptions(target=cfg.controller.slew_angle, duration=seconds, realtime=True,
                       record_root=None, install_signals=False, stream=stream,
                       overrun_limit=10**9, spin_s=spin_s)
    loop = SlewLoop(build_rig(cfg), design(cfg), opts)
    if stream is not None:
        stream.watch_events(loop.events)
    busy0, own0, steal0, t0 = machine_busy_s(), own_cpu_s(), steal_s(), time.perf_counter()
    res = loop.run()
    wall = time.perf_counter() - t0
    others = others_cpu_percent(busy0, own0, wall)
    steal = steal_percent(steal0, wall)
    drops = stream.close() if stream is not None else 0
    lp = res.summary["loop"]
    out = {"period_error_us": loop.timing_us()["period_error"],
           "p99_us": round(lp["period_error_us"]["p99"], 1),
           "p50_us": round(lp["period_error_us"]["p50"], 1),
           "overruns": lp["overruns"], "drops": drops, "exit": res.exit_status,
           "others_cpu_percent": round(others, 1), "steal_percent": round(steal, 1)}
    if stream is not None:
        # labrig.live's diagnostics
        for key in ("pieces", "late_pieces", "gate_waits", "gate_timeouts"):
            if hasattr(stream, key):
                out[key] = getattr(stream, key)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="length of each real-time slew")
    ap.add_argument("--cpu-seconds", type=float, default=10.0,
                    help="length of each pass of the CPU measurement")
    ap.add_argument("--rig", default="steel-beam")
    ap.add_argument("--repeat", type=int, default=20,
                    help="pairs of real-time slews, streaming off and on")
    ap.add_argument("--spin", type=float, default=None,
                    help="the loop's spin window, s (default: labrig.loop's)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.repeat < 1 or not (args.seconds > 0 and args.cpu_seconds > 0):
        ap.error("--repeat must be ≥ 1, --seconds and --cpu-seconds > 0")
    cfg = config.load(args.rig)
    rows = _sample_rows(cfg)
    channels = len([k for k in rows[0]
                    if k not in ("t_s", "wall_s", "tick", "seq") and not k.startswith("ai_")])
    with tempfile.TemporaryDirectory() as tmp:
        # warm-up: the first pass pays one-time costs
        _produce(rows, min(1.0, args.cpu_seconds), None)
        wall_off, cpu_off = _produce(rows, args.cpu_seconds, None)
        live = _started(LiveStream(cfg, f"save={Path(tmp) / 'cpu.rrd'}"))
        wall_on, cpu_on = _produce(rows, args.cpu_seconds, live)
        child_cpu = live.stream_cpu_s if live.process else 0.0     # the streaming process's own CPU
        cpu_pct = 100.0 * (cpu_on + child_cpu - cpu_off) / wall_on
        offs, ons = [], []
        for k in range(args.repeat):
            for streaming in ((False, True) if k % 2 == 0 else (True, False)):
                if streaming:
                    live_k = _started(LiveStream(cfg, f"save={Path(tmp) / f'slew{k}.rrd'}"))
                    ons.append(_slew_p99(cfg, args.seconds, live_k, args.spin))
                else:
                    offs.append(_slew_p99(cfg, args.seconds, None, args.spin))
    p99_off = statistics.median(r["p99_us"] for r in offs)
    p99_on = statistics.median(r["p99_us"] for r in ons)
    ratio = p99_on / p99_off if p99_off > 0 else float("nan")
    # Pairs (the k-th off and on slews, run back to back) in which the hypervisor stole under
    # CALM_STEAL % of a core in both: on a VM the stalls it causes dwarf the streaming's effect.
    calm = [b["p99_us"] / a["p99_us"] for a, b in zip(offs, ons)
            if a["steal_percent"] < CALM_STEAL and b["steal_percent"] < CALM_STEAL
            and a["p99_us"] > 0]
    calm_ratio = statistics.median(calm) if calm else float("nan")
    # Every tick of the on slews against every tick of the off slews: a window of the VM in which
    # every tick ends a few µs late (docs/benchmarks.md, benchmarks/loop.py) then weighs on the
    # side it fell in by its share of the ticks, not by deciding one slew's p99.
    pooled_off = float(np.percentile(np.concatenate([r.pop("period_error_us") for r in offs]), 99))
    pooled_on = float(np.percentile(np.concatenate([r.pop("period_error_us") for r in ons]), 99))
    out = {"stream_cpu_percent": round(cpu_pct, 2), "p99_ratio_on_off": round(ratio, 3),
           "p99_ratio_calm_pairs": round(calm_ratio, 3), "calm_pairs": len(calm),
           "p99_ratio_pooled": round(pooled_on / pooled_off, 3) if pooled_off > 0 else float("nan"),
           "p99_pooled_off_us": round(pooled_off, 2), "p99_pooled_on_us": round(pooled_on, 2),
           "p99_off_us": p99_off, "p99_on_us": p99_on, "p99_diff_us": round(p99_on - p99_off, 1),
           "channels": channels, "rate_hz": 1000.0, "seconds": args.seconds,
           "cpu_seconds": args.cpu_seconds, "repeat": args.repeat,
           "cpu_s": {"off": round(cpu_off, 3), "on": round(cpu_on, 3),
                     "wall_on": round(wall_on, 3)},
           "drops_cpu_run": live.drops,
           "streamer_cpu_percent": round(100.0 * live.stream_cpu_s / wall_on, 2),
           "streamer": "process" if live.process else "thread",
           "setup_cpu_s": round(live.setup_cpu_s, 3), "loop_off": offs, "loop_on": ons,
           "goals": {"stream_cpu_percent": 5.0, "p99_ratio_on_off": 1.2}}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"streaming CPU at 1 kHz × {channels} channels: {cpu_pct:.2f} % of one core "
              "(goal ≤ 5 %)")
        print(f"loop p99 period error (median of {args.repeat}): off {p99_off:.1f} µs, "
              f"on {p99_on:.1f} µs, ratio {ratio:.2f} (goal ≤ 1.2); "
              f"median of the {len(calm)} calm pairs' ratios "
              f"(steal < {CALM_STEAL:g} % in both) {calm_ratio:.2f}; "
              f"every tick pooled: off {pooled_off:.1f} µs, on {pooled_on:.1f} µs, "
              f"ratio {pooled_on / pooled_off:.2f}")
        for name, runs in (("off", offs), ("on", ons)):
            print(f"  {name:>3}: " + "; ".join(
                f"p99 {r['p99_us']:.1f} µs, {r['overruns']} overruns, "
                f"others {r['others_cpu_percent']:.0f} %, steal {r['steal_percent']:.0f} %"
                for r in runs))


if __name__ == "__main__":
    main()
