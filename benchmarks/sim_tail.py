"""CPU per sample of the simulated rig's physics and converters, in a virtual-time slew.

Each ``rig.read`` of a virtual slew advances the mechanics one period and converts the sample:
the work the real-time loop does in ``DAQ.idle()`` during its wait. Its thread CPU
(time.thread_time) per sample, as percentiles: the tail (event samples — tooth impacts, friction
stick/slip located inside the sample — and the oscillatory-flow drag tracking every 4th sample)
is what can make the 1 kHz loop overrun, since the loop's other work per tick is ~250 µs.
The VM is noisy: run it a few times.
Run: python -P benchmarks/sim_tail.py [--rig steel-beam] [--seconds 10] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path as _Path

import numpy as np

from labrig import config
from labrig.control import design
from labrig.loop import SlewLoop, SlewOptions
from labrig.rig import build_rig

# ``python -P`` keeps this folder off sys.path; append it (after the packages, so nothing is
# shadowed).
sys.path.append(str(_Path(__file__).resolve().parent))
from _machine import thread_timed  # noqa: E402


def measure(rig_name: str, seconds: float) -> np.ndarray:
    """Thread CPU of every read of a virtual slew, µs."""
    cfg = config.load(rig_name)
    rig = build_rig(cfg)
    costs: list[float] = []
    rig.read = thread_timed(rig.read, costs)
    SlewLoop(rig, design(cfg),
             SlewOptions(target=cfg.controller.slew_angle, duration=seconds, realtime=False,
                         record_root=None, install_signals=False)).run()
    return np.asarray(costs) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default="steel-beam")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    c = measure(args.rig, args.seconds)
    p = np.percentile(c, [50, 90, 99, 99.9])
    out = {"rig": args.rig, "samples": int(c.size), "p50_us": p[0], "p90_us": p[1], "p99_us": p[2],
           "p999_us": p[3], "max_us": float(c.max()), "over_500_us": int((c > 500).sum())}
    if args.json:
        print(json.dumps(out))
    else:
        print(" ".join(f"{k}={v:.0f}" if isinstance(v, float) else f"{k}={v}"
                       for k, v in out.items()))


if __name__ == "__main__":
    main()
