"""The cost of live rerun streaming (labrig.live) at 1 kHz.

1. CPU: real loop rows (steel-beam: 3 strains + angle, target, command, DAC, limits, status, timing:
   more than 10 channels) are handed to a LiveStream at 1 kHz by a producer that sleeps between
   rows, once with streaming and once without; the difference in process CPU time (all threads,
   rerun's native ones included) over the wall time is the streaming cost, in % of one core.
   Goal ≤ 5 %.
2. Loop timing: real-time slews on the simulated rig, streaming off and on, in the same run;
   the ratio of the loops' p99 period errors. Goal ≤ 1.2.

Sink: an .rrd file in a temporary directory (encoding and I/O included; no viewer needed).
Run: python benchmarks/live.py [--seconds 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import resource
import tempfile
import time
from pathlib import Path

from labrig import config
from labrig.control import design
from labrig.live import LiveStream
from labrig.loop import SlewLoop, SlewOptions
from labrig.rig import build_rig


class _Collect:
    def __init__(self) -> None:
        self.rows: list[dict] = []

    def put_nowait(self, row: dict) -> None:
        self.rows.append(row)


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _sample_rows(cfg) -> list[dict]:
    c = _Collect()
    opts = SlewOptions(target=cfg.controller.slew_angle, realtime=False, record_root=None, install_signals=False,
                       stream=c)
    SlewLoop(build_rig(cfg), design(cfg), opts).run()
    return c.rows


def _produce(rows: list[dict], seconds: float, stream, rate: float = 1000.0) -> tuple[float, float]:
    """Hand rows to ``stream`` at ``rate`` (sleeping, not spinning); returns (wall, cpu) seconds."""
    n = int(seconds * rate)
    dt = 1.0 / rate
    cpu0, t0 = _cpu(), time.perf_counter()
    for k in range(n):
        row = dict(rows[k % len(rows)], tick=k, t_s=k * dt)
        if stream is not None:
            stream.put_nowait(row)
        delay = t0 + (k + 1) * dt - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    if stream is not None:
        stream.close()
    return time.perf_counter() - t0, _cpu() - cpu0


def _started(live: LiveStream) -> LiveStream:
    """Wait until the sink is attached (importing rerun and attaching is a one-time cost, before arming)."""
    t0 = time.monotonic()
    while not live._live and not live.warnings and time.monotonic() - t0 < 30:
        time.sleep(0.01)
    return live


def _slew_p99(cfg, seconds: float, stream) -> dict:
    opts = SlewOptions(target=cfg.controller.slew_angle, duration=seconds, realtime=True, record_root=None,
                       install_signals=False, stream=stream)
    loop = SlewLoop(build_rig(cfg), design(cfg), opts)
    if stream is not None:
        stream.watch_events(loop.events)
    res = loop.run()
    drops = stream.close() if stream is not None else 0
    return {"p99_us": res.summary["loop"]["period_error_us"]["p99"], "overruns": res.summary["loop"]["overruns"],
            "drops": drops, "exit": res.exit_status}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rig", default="steel-beam")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    cfg = config.load(args.rig)
    rows = _sample_rows(cfg)
    channels = len([k for k in rows[0] if k not in ("t_s", "wall_s", "tick", "seq") and not k.startswith("ai_")])
    with tempfile.TemporaryDirectory() as tmp:
        wall_off, cpu_off = _produce(rows, args.seconds, None)
        live = _started(LiveStream(cfg, f"save={Path(tmp) / 'cpu.rrd'}"))
        wall_on, cpu_on = _produce(rows, args.seconds, live)
        cpu_pct = 100.0 * (cpu_on - cpu_off) / wall_on
        off = _slew_p99(cfg, args.seconds, None)
        on = _slew_p99(cfg, args.seconds, _started(LiveStream(cfg, f"save={Path(tmp) / 'slew.rrd'}")))
    ratio = on["p99_us"] / off["p99_us"] if off["p99_us"] > 0 else float("nan")
    out = {"stream_cpu_percent": round(cpu_pct, 2), "p99_ratio_on_off": round(ratio, 3),
           "channels": channels, "rate_hz": 1000.0, "seconds": args.seconds,
           "cpu_s": {"off": round(cpu_off, 3), "on": round(cpu_on, 3), "wall_on": round(wall_on, 3)},
           "drops_cpu_run": live.drops,
           "stream_thread_cpu_percent": round(100.0 * live.stream_cpu_s / wall_on, 2),
           "setup_cpu_s": round(live.setup_cpu_s, 3), "loop_off": off, "loop_on": on,
           "goals": {"stream_cpu_percent": 5.0, "p99_ratio_on_off": 1.2}}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"streaming CPU at 1 kHz × {channels} channels: {cpu_pct:.2f} % of one core (goal ≤ 5 %)")
        print(f"loop p99 period error: off {off['p99_us']:.1f} µs, on {on['p99_us']:.1f} µs, "
              f"ratio {ratio:.2f} (goal ≤ 1.2); overruns off {off['overruns']}, on {on['overruns']}; "
              f"drops {on['drops']}")


if __name__ == "__main__":
    main()
