"""The paper's slew cases on the simulated rig (virtual time): the figures behind docs/slew.md.

Each row is one closed-loop slew with the rig file's simulated physics and nominal sensor
constants. Run: python -P benchmarks/slew_cases.py [--json]
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from labrig import config
from labrig.config.sim import nominal_sensors
from labrig.control import design
from labrig.control.law import LawOptions
from labrig.loop import SlewLoop, SlewOptions
from labrig.rig import build_rig

# Table 2's panel weights (the paper's; the rig file's default law may weight otherwise).
TABLE2_PANEL = {"Q": [10.0, 1.0, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6], "R": 34.7}

CASES = [
    ("Fig. 4 steel 45° in 1.5 s", "steel-beam", 10.0, {}, dict(feedback="angle", gains="paper")),
    ("Fig. 4 steel 45° in 1.5 s", "steel-beam", 10.0, {}, dict(feedback="all", gains="paper")),
    ("Fig. 4 steel 45° in 1.5 s", "steel-beam", 10.0, {}, dict(feedback="all", gains="design")),
    ("Fig. 5 panel 30° in 3.5 s", "solar-panel", 10.0, {}, dict(feedback="angle", gains="paper")),
    ("Fig. 5 panel 30° in 3.5 s", "solar-panel", 10.0, {}, dict(feedback="all", gains="paper")),
    ("Fig. 5 panel 30° in 3.5 s", "solar-panel", 10.0, {}, dict(feedback="angle")),
    ("Fig. 5 panel 30° in 3.5 s", "solar-panel", 10.0, {}, dict(feedback="all")),
    ("Fig. 5 panel 30° in 3.5 s", "solar-panel", 10.0, {},
     dict(feedback="all", velocity_gains=False)),
    ("Fig. 5 panel 30° in 3.5 s", "solar-panel", 10.0, {},
     dict(feedback="all", time_varying=True)),
    ("Fig. 7 panel, torque shaping", "solar-panel", 10.0, {},
     dict(feedback="angle", gains="paper", torque_shaping=True)),
    ("Fig. 7 panel, torque shaping", "solar-panel", 10.0, {},
     dict(feedback="all", gains="paper", torque_shaping=True)),
    ("torque shaping, labrig design", "solar-panel", 10.0, {},
     dict(feedback="all", torque_shaping=True)),
    ("panel, labrig Table 2 weights", "solar-panel", 10.0, {"controller": TABLE2_PANEL},
     dict(feedback="all")),
    ("torque shaping, Table 2 wts", "solar-panel", 10.0, {"controller": TABLE2_PANEL},
     dict(feedback="all", torque_shaping=True)),
    ("fast: steel 20° in 1.0 s", "steel-beam", 2.0, {"slew_time": 1.0, "target_deg": 20.0},
     dict(feedback="all")),
    ("fast: steel 20° in 1.0 s", "steel-beam", 2.0, {"slew_time": 1.0, "target_deg": 20.0},
     dict(feedback="all", time_varying=True)),
]


# --sim-off EFFECT: the sim: keys that switch one of the rig's unmodelled effects off.
SIM_OFF = {"backlash": {"backlash": {"enabled": False}},
           "friction": {"friction": {"enabled": False}},
           "drag": {"drag": {"enabled": False}}, "noise": {"noise": [0.0]},
           "armature_current": {"motor": {"armature_current": False}}}


def _sim_options(cfg, off: list[str]) -> dict:
    sim = nominal_sensors(cfg.sim)
    for effect in off:
        for key, value in SIM_OFF[effect].items():
            sim[key] = {**sim.get(key, {}), **value} if isinstance(value, dict) else value
    return sim


def run_case(rig_name: str, duration: float, extra: dict, law: dict,
             sim_off: list[str] | None = None) -> dict:
    cfg = config.load(rig_name)
    if "controller" in extra:
        cfg = cfg.replace(controller=extra["controller"])
    if "slew_time" in extra:
        cfg = cfg.replace(controller={"slew_time": extra["slew_time"]})
    target = (math.radians(extra["target_deg"]) if "target_deg" in extra
              else cfg.controller.slew_angle)
    loop = SlewLoop(build_rig(cfg, sim_options=_sim_options(cfg, sim_off or [])),
                    design(cfg, torque_shaping=law.get("torque_shaping", False),
                           velocity_gains=law.get("velocity_gains")),
                    SlewOptions(target=target, realtime=False, record_root=None, duration=duration,
                                install_signals=False, law=LawOptions(**law)))
    r = loop.run()
    s = r.summary
    angle = np.asarray(loop._rows["angle_rad"])
    k_tf = int(round(cfg.controller.slew_time / loop.dt))
    return {"exit_status": r.exit_status, "final_error_deg": s["final_error_deg"],
            "overshoot_deg": s["overshoot_deg"],
            "error_at_tf_deg": math.degrees(angle[min(k_tf, len(angle) - 1)] - target),
            "settling_time_s": s["settling_time_s"], "peak_root_strain": s["peak_root_strain"],
            "residual_rms_root_strain": s["residual_rms_root_strain"],
            "peak_command_v": s["peak_command_v"],
            "peak_command_rate_v_per_s": s["peak_command_rate_v_per_s"], "duration_s": duration,
            "modes": s["modes"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--match", metavar="TEXT", default="",
                    help="run only the cases whose title contains TEXT")
    ap.add_argument("--sim-off", metavar="EFFECT", action="append", default=[],
                    choices=sorted(SIM_OFF), help="switch one simulated effect off (repeatable)")
    args = ap.parse_args()
    rows = []
    for title, rig_name, duration, extra, law in CASES:
        if args.match not in title:
            continue
        rows.append({"case": title, "rig": rig_name, "law": law,
                     **run_case(rig_name, duration, extra, law, args.sim_off)})
    if args.json:
        print(json.dumps(rows))
        return
    print(f"{'case':<30}{'law':<44}{'err@tf °':>9}{'final °':>9}{'over °':>8}{'resid µε':>10}"
          f"{'peak µε':>9}{'rate V/s':>10}  ERA mode 1 (predicted)")
    for r in rows:
        law = ",".join(f"{k}={v}" for k, v in r["law"].items())
        print(f"{r['case']:<30}{law:<44}{r['error_at_tf_deg']:>9.3f}{r['final_error_deg']:>9.3f}"
              f"{r['overshoot_deg']:>8.2f}{r['residual_rms_root_strain'] * 1e6:>10.1f}"
              f"{r['peak_root_strain'] * 1e6:>9.1f}{r['peak_command_rate_v_per_s']:>10.0f}  "
              f"{_mode1(r['modes'])}")


def _mode1(modes: dict | None) -> str:
    if not modes or not modes["identified"]:
        return "—"
    m = max(modes["identified"], key=lambda md: md["energy"])
    pred = (f"{m['predicted_frequency_hz']:.2f} Hz {m['predicted_damping_percent']:.1f} %"
            if m["predicted_frequency_hz"] is not None else "—")
    return f"{m['frequency_hz']:.2f} Hz {m['damping_percent']:.1f} % ({pred})"


if __name__ == "__main__":
    main()
