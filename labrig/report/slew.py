"""The `labrig slew` screen and JSON object of a run's result."""

from __future__ import annotations

import math

from labrig.loop import SlewResult


def slew_json(r: SlewResult) -> dict:
    s = r.summary
    loop = s["loop"]
    return {
        "target_deg": s["target_deg"], "final_angle_deg": s["final_angle_deg"],
        "overshoot_deg": s["overshoot_deg"], "settling_time_s": s["settling_time_s"],
        "peak_root_strain": s["peak_root_strain"],
        "residual_rms_root_strain": s["residual_rms_root_strain"],
        "peak_command_v": s["peak_command_v"], "interlocks": s["interlocks"],
        "exit_status": r.exit_status, "exit_code": r.exit_code,
        "loop": {"ticks": loop["ticks"], "overruns": loop["overruns"],
                 "period_error_us": loop["period_error_us"], "compute_us": loop["compute_us"],
                 "work_cpu_us": loop["work_cpu_us"], "cpu_bound_ticks": loop["cpu_bound_ticks"],
                 "skipped_samples": loop["skipped_samples"], "realtime": loop["realtime"],
                 "rate_hz": loop["rate_hz"], "spin_s": loop["spin_s"],
                 "paced_by": loop.get("paced_by"), "run_s": loop.get("run_s"),
                 "wall_s": loop.get("wall_s"), "behind_s": loop.get("behind_s"),
                 "kept_real_time": loop.get("kept_real_time")},
        "final_error_deg": s["final_error_deg"], "limits": s["limits"],
        "stream_drops": s["stream_drops"], "warnings": r.warnings,
        "record_dir": str(r.record_dir) if r.record_dir is not None else None,
        "modes": s.get("modes"),
    }


def _f(v: float, fmt: str, unit: str = "") -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:{fmt}}{unit}"


def _pace(loop: dict) -> str:
    """How the run was paced, honestly: a run that fell behind real time does not say real time."""
    if not loop["realtime"]:
        return "virtual time"
    if loop.get("wall_s") is None:
        return "real time, never armed"
    if loop.get("kept_real_time"):
        return f"real time: {loop['run_s']:.3f} s armed in {loop['wall_s']:.3f} s"
    return f"FELL BEHIND real time: {loop['run_s']:.3f} s of run took {loop['wall_s']:.3f} s"


PAD = " " * 21       # the screen's value column


def _stopped_by(r: SlewResult) -> list[str]:
    """The stopping interlock's line (what stopped the run, when, and why), if it says why."""
    if not (r.interlocks and r.interlocks[0].get("detail")):
        return []
    first = r.interlocks[0]
    return [f"  stopped by         {first['interlock']} at t = {first['t_s']:.3f} s: "
            f"{first['detail']}"]


def _cpu_line(loop: dict) -> list[str]:
    """A real-time run's loop CPU per tick (the loop's own overruns told from the machine's)."""
    if not loop["realtime"]:
        return []
    cpu = loop["work_cpu_us"]
    skipped = (f", {loop['skipped_samples']} samples skipped after overruns"
               if loop["skipped_samples"] else "")
    return [f"{PAD}loop CPU per tick p99/max {cpu['p99']:.0f}/{cpu['max']:.0f} µs, "
            f"{loop['cpu_bound_ticks']} ticks over the period{skipped}"]


def format_slew(r: SlewResult) -> str:
    j = slew_json(r)
    loop = j["loop"]
    pe = loop["period_error_us"]
    lim = j["limits"]
    lines = [
        f"slew to {j['target_deg']:.3f}°  —  {r.exit_status} (exit {r.exit_code})",
        f"  final angle        {_f(j['final_angle_deg'], '.3f', '°')}   "
        f"error {_f(j['final_error_deg'], '+.3f', '°')}",
        f"  overshoot          {_f(j['overshoot_deg'], '.3f', '°')}",
        f"  settling (2 %)     {_f(j['settling_time_s'], '.3f', ' s')}",
        f"  peak root strain   {_f(j['peak_root_strain'] * 1e6, '.1f', ' µε')}",
        f"  residual vibration {_f(j['residual_rms_root_strain'] * 1e6, '.2f', ' µε RMS')} "
        "(root strain, last 1 s)",
        f"  peak |e_a|         {_f(j['peak_command_v'], '.2f', ' V')}   "
        f"clamped {lim['voltage_clamp']} ticks, slew-rate limited {lim['slew_rate']}",
        f"  interlocks         {', '.join(j['interlocks']) or 'none'}",
        *_stopped_by(r),
        f"  loop               {loop['ticks']} ticks at {loop['rate_hz']:g} Hz "
        f"({_pace(loop)}), {loop['overruns']} overruns, "
        f"period error p50/p99/max {pe['p50']:.0f}/{pe['p99']:.0f}/{pe['max']:.0f} µs",
        *_cpu_line(loop),
        f"  recording          {j['record_dir'] or 'off'}",
    ]
    modes = j["modes"]
    if modes and modes["identified"]:
        lines.append(f"  modes after t_f    identified (ERA, {modes['from_s']:.1f}–"
                     f"{modes['to_s']:.1f} s)  vs  predicted (design model, the gains run)")
        for m in modes["identified"]:
            pred = (f"{m['predicted_frequency_hz']:.3f} Hz {m['predicted_damping_percent']:5.2f} %"
                    if m["predicted_frequency_hz"] is not None else "—")
            lines.append(f"{PAD}{m['frequency_hz']:.3f} Hz {m['damping_percent']:5.2f} %"
                         f"  ({m['energy'] * 100:.0f} % of the record)   {pred}")
    return "\n".join(lines)
