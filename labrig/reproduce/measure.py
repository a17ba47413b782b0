"""What the report says of each run, read back from its recording: the summary's figures of merit,
the gains that ran, the modes ERA identified (all from the run's meta.json, as the loop wrote it)
and one figure the summary does not hold, the squareness of the command after t_f.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FIGURES", "harmonic3", "record"]

# The summary's figures of merit the report shows (labrig.analysis.metrics.slew_metrics).
FIGURES = ("overshoot_deg", "final_error_deg", "settling_time_s", "peak_root_strain",
           "residual_rms_root_strain", "peak_command_v", "peak_command_rate_v_per_s")
# Below this rms (V) the command after t_f is at rest: it has no shape to judge.
AT_REST_V = 0.05


def harmonic3(t: np.ndarray, u: np.ndarray, t_from: float) -> dict[str, float] | None:
    """How square the command u(t) is after ``t_from``: the amplitude of its third harmonic over
    its fundamental's, from the Hann-windowed spectrum of u − mean(u). The fundamental is the
    largest peak between 0.1 and 5 Hz; the third harmonic the largest within ±10 % of 3 f₀. A
    square wave's is 1/3, a triangle's 1/9, a sine's (or a damped sine's) about 0. None when the
    window is under two fundamental periods long or the command is at rest (rms < 0.05 V)."""
    m = t > t_from
    x = np.asarray(u[m], dtype=float)
    if x.size < 16:
        return None
    x = x - x.mean()
    rms = float(np.sqrt(np.mean(x * x)))
    if rms < AT_REST_V:
        return None
    dt = float(np.median(np.diff(t[m])))
    n_fft = 1 << max(16, int(math.ceil(math.log2(x.size))) + 2)     # zero padded: fine bins
    spec = np.abs(np.fft.rfft(x * np.hanning(x.size), n_fft))
    f = np.fft.rfftfreq(n_fft, dt)
    band = (f > 0.1) & (f < 5.0)
    if not band.any():
        return None
    k0 = int(np.argmax(np.where(band, spec, 0.0)))
    f0 = float(f[k0])
    if f0 * (t[m][-1] - t[m][0]) < 2.0:
        return None
    near = (f > 2.7 * f0) & (f < 3.3 * f0)
    a3 = float(spec[near].max()) if near.any() else 0.0
    return {"fundamental_hz": f0, "ratio": a3 / float(spec[k0]), "rms_v": rms}


def record(job: Any, res: dict, out: Path) -> dict[str, Any]:
    """One run's entry of results.json: the case, the reading, where it is recorded (relative to
    ``out``), how it ended, and when it recorded, its figures read from the recording."""
    from labrig.errors import RecordingError
    from labrig.record import load

    c = job.case
    rel = Path(job.run_dir).relative_to(out).as_posix()
    entry: dict[str, Any] = {
        "case": c.name, "group": c.group, "reading": job.reading, "rig": c.rig,
        "target_deg": c.target_deg, "slew_time_s": c.slew_time, "duration_s": c.duration,
        "feedback": c.feedback, "gains": c.gains, "time_varying": c.time_varying,
        "torque_shaping": c.torque_shaping, "law": c.law,
        "overrides": {k: v for k, v in c.overrides}, "seed": job.seed, "run_dir": rel,
        "ok": bool(res.get("ok")), "error": res.get("error"),
        "exit_code": res.get("exit_code"), "exit_status": res.get("exit_status"),
    }
    if not entry["ok"]:
        return entry
    try:
        run = load(job.run_dir)
    except RecordingError as exc:          # a recording the reader refuses: the run failed
        entry.update(ok=False, error=str(exc))
        return entry
    s = run.meta.get("summary") or {}
    entry["figures"] = {k: _num(s.get(k)) for k in FIGURES}
    entry["gains_ran"] = run.meta.get("gains")
    modes = s.get("modes") or {}
    entry["identified"] = [dict(m) for m in modes.get("identified") or []]
    entry["era_window_s"] = [modes.get("from_s"), modes.get("to_s")]
    entry["predicted"] = res.get("predicted") or []
    entry["command_harmonic3"] = harmonic3(run["t_s"], run["command_v"], c.slew_time)
    entry["interlocks"] = [str(ev.get("interlock")) for ev in run.events
                           if ev.get("name") == "interlock"]
    entry["sim"] = sim_words(run.meta.get("rig", {}).get("sim") or {})
    return entry


def sim_words(sim: dict) -> str:
    """What the simulated rig of a run modelled beyond the design model, in a few words, from its
    recorded sim: section (labrig/config/sim.py's keys)."""
    words = [f"{sim['truth_modes']} truth modes" if "truth_modes" in sim else "truth modes"]
    for key, text in (("backlash", "gear backlash"), ("friction", "friction"),
                      ("drag", "air drag")):
        part = sim.get(key)
        if isinstance(part, dict) and part.get("enabled"):
            gap = part.get("gap") if key == "backlash" else None
            words.append(f"{text} ({gap * 1e3:g} mrad gap)" if gap else text)
    motor = sim.get("motor") or {}
    if motor.get("armature_current"):
        words.append("the armature current")
    if any(sim.get("noise") or []):
        words.append("sensor noise")
    if any(sim.get("drift") or []):
        words.append("drift")
    return ", ".join(words)


def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None
