"""Unattended calibration of all sensors on the simulated rig (issue 5: goal < 10 s wall).

    python -P benchmarks/calibrate.py [--rig steel-beam] [--repeat 3] [--json]

Rows, best of ``--repeat`` runs each (wall seconds; virtual = rig seconds the sim ran):

* zero     beam at rest, every channel averaged (calibration.zero_samples)
* angle    14 known angles (7 per sweep, both directions), calibration.samples each
* strain   6 known tip loads between 7 unloaded readings, calibration.samples each
* all      the three as ``labrig calibrate --yes`` runs them (file not written); also its
           first run in the process (cold: the sim computes its clamped pieces on first use)

The figures also show the recovered constants against the sim's true ones (the rig file's
``sim.true_c_p`` / ``sim.true_c_s``), so a faster setting that loses accuracy shows up here.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from labrig import config  # noqa: E402
from labrig.commands import calibrate as cc  # noqa: E402
from labrig.rig import build_rig  # noqa: E402


def _once(cfg, sensors: str) -> tuple[float, float, dict]:
    rig = build_rig(cfg)
    t0 = time.perf_counter()
    with rig:
        doc = cc.calibrate(rig, cc.SimFixtureSetter(rig), cc.CalOptions(sensors=sensors))
    return time.perf_counter() - t0, rig.sim.time, doc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default="steel-beam")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    cfg = config.load(args.rig)
    rows = {}
    docs = {}
    cold = None
    for sensors in ("all", "zero", "angle", "strain"):
        best = None
        for _ in range(args.repeat):
            wall, virtual, doc = _once(cfg, sensors)
            cold = wall if cold is None else cold
            if best is None or wall < best[0]:
                best = (wall, virtual)
            docs[sensors] = doc
        rows[sensors] = {"wall_s": best[0], "virtual_s": best[1]}
    r = docs["all"]["result"]
    sim = cfg.sim
    true_cp = sim.get("true_c_p", cfg.signal_chain.c_p)
    true_cs = sim.get("true_c_s", cfg.signal_chain.c_s)
    figures = {
        "rig": cfg.name, "rows": rows, "goal_wall_s": 10.0, "all_wall_s": rows["all"]["wall_s"],
        "all_cold_wall_s": cold,
        "c_p_error_percent": (r["c_p"] / true_cp - 1) * 100,
        "c_s_error_percent": [(a / b - 1) * 100 for a, b in zip(r["c_s"], true_cs)],
        "hysteresis_deg": cc.summary_json(docs["all"], None)["hysteresis_deg"],
    }
    if args.json:
        print(json.dumps(figures))
        return 0
    print(f"calibration of {cfg.name} on the simulated rig (best of {args.repeat})")
    print(f"  {'procedure':10s} {'wall s':>8s} {'virtual s':>10s}")
    for k, v in rows.items():
        print(f"  {k:10s} {v['wall_s']:8.3f} {v['virtual_s']:10.2f}")
    print(f"  all, first run in a fresh process (sim pieces not yet warm): {cold:.3f} s wall")
    print(f"  goal: all < {figures['goal_wall_s']:g} s wall")
    print(f"  c_p error {figures['c_p_error_percent']:+.3f} %, c_s errors "
          + ", ".join(f"{e:+.3f} %" for e in figures["c_s_error_percent"])
          + f", hysteresis {figures['hysteresis_deg']:.4f}°")
    return 0


if __name__ == "__main__":
    sys.exit(main())
