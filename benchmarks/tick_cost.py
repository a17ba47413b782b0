"""CPU per tick of the armed loop's pieces (thread time), on a virtual-time steel-beam slew.

    python -P benchmarks/tick_cost.py [--rig steel-beam] [--duration 10] [--json]
    python -P benchmarks/tick_cost.py --compare DIR [--rounds 3]

One 10 s virtual slew through ``labrig.loop.SlewLoop`` (``realtime=False``, recording into a
temporary directory, no signal handlers), with ``time.thread_time`` around each piece of the tick:

* ``read``              ``rig.read`` (in virtual time this includes the simulated physics)
* ``read_engineering``  ``rig.read_engineering``
* ``e``                 ``SlewLoop._e``
* ``law.step``          ``ControlLaw.step`` (wrapped at class level: the law is built in ``run()``)
* ``command``           ``rig.command`` (amplifier + ``Rig._write`` + ``DAQ.write`` + the sim's
                        hook)
* ``row``               ``SlewLoop._row``
* ``record``            ``SlewLoop._record`` (columns, Recorder.append)

p50 / p99 in µs per piece. The wrappers add their own cost (two thread_time calls, ~1 µs) to
each figure, the same in every run. ``--compare DIR`` runs this script in subprocesses with
``PYTHONPATH=DIR`` (an old checkout, e.g. ``git worktree add /tmp/wt_old HEAD``) and with this
repo, alternating ``--rounds`` times (the VM is noisy), and prints every run's figures.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# ``python -P`` keeps this folder off sys.path; append it (after the packages, so nothing is
# shadowed).
sys.path.append(str(Path(__file__).resolve().parent))
from _machine import thread_timed  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PIECES = ("read", "read_engineering", "e", "law.step", "command", "row", "record")


def measure(rig_name: str, duration: float) -> dict:
    import numpy as np

    from labrig import config
    from labrig.control import design
    from labrig.control.law import ControlLaw
    from labrig.loop import SlewLoop, SlewOptions
    from labrig.rig import build_rig

    cfg = config.load(rig_name)
    rig = build_rig(cfg)
    times: dict[str, list[float]] = {k: [] for k in PIECES}
    with tempfile.TemporaryDirectory() as tmp:
        opts = SlewOptions(target=cfg.controller.slew_angle, duration=duration, realtime=False,
                           record_root=Path(tmp), install_signals=False)
        loop = SlewLoop(rig, design(cfg), opts)
        rig.read = thread_timed(rig.read, times["read"])
        rig.read_engineering = thread_timed(rig.read_engineering, times["read_engineering"])
        rig.command = thread_timed(rig.command, times["command"])
        loop._e = thread_timed(loop._e, times["e"])
        loop._row = thread_timed(loop._row, times["row"])
        loop._record = thread_timed(loop._record, times["record"])
        step = ControlLaw.step
        ControlLaw.step = thread_timed(step, times["law.step"])
        try:
            t0 = time.thread_time()
            res = loop.run()
            total = time.thread_time() - t0
        finally:
            ControlLaw.step = step
    n = int(duration * 1000)
    out = {"exit": res.exit_status, "total_cpu_s": total}
    for k, v in times.items():
        a = np.asarray(v[-n:]) * 1e6          # the armed ticks (preflight's calls dropped)
        out[k] = {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
                  "n": len(v)}
    return out


def _print(label: str, r: dict) -> None:
    cells = "  ".join(f"{k} {r[k]['p50']:6.1f}/{r[k]['p99']:6.1f}" for k in PIECES)
    print(f"{label:>5}  {cells}  (total {r['total_cpu_s']:.2f} s)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default="steel-beam")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--compare", metavar="DIR", help="an old checkout to alternate with this repo")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    if args.compare:
        print("µs per call, p50/p99")
        runs: dict[str, list[dict]] = {"old": [], "new": []}
        for _ in range(args.rounds):
            for label, path in (("old", args.compare), ("new", str(ROOT))):
                env = dict(os.environ, PYTHONPATH=path)
                cmd = [sys.executable, "-P", str(Path(__file__).resolve()), "--json",
                       "--rig", args.rig, "--duration", str(args.duration)]
                done = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True)
                r = json.loads(done.stdout)
                runs[label].append(r)
                _print(label, r)
        print("median over the runs, p50/p99, and new/old of the p50s")
        med = {label: {k: {q: statistics.median(r[k][q] for r in rs) for q in ("p50", "p99")}
                       for k in PIECES}
               for label, rs in runs.items()}
        for label in ("old", "new"):
            total = statistics.median(r["total_cpu_s"] for r in runs[label])
            _print(label, dict(med[label], total_cpu_s=total))
        ratios = (f"{k} {med['new'][k]['p50'] / med['old'][k]['p50']:.2f}" for k in PIECES)
        print("  new/old  " + "  ".join(ratios))
        return
    r = measure(args.rig, args.duration)
    if args.json:
        print(json.dumps(r))
    else:
        print("µs per call, p50/p99")
        _print("", r)


if __name__ == "__main__":
    main()
