"""Figures of merit of one slew (the `labrig slew` screen): angle error, overshoot, settling,
strain."""

from __future__ import annotations

import math

import numpy as np


def slew_metrics(t: np.ndarray, angle: np.ndarray, target: float, root_strain: np.ndarray,
                 command: np.ndarray, dt: float, *, residual_window: float = 1.0,
                 band: float = 0.02) -> dict:
    """Metrics from the recorded series (SI in, degrees out where the key says so).

    final angle: mean over the last 0.1 s of valid samples · overshoot: the largest excursion past
    the target in the direction of travel · settling: the last time the angle was outside
    ±band·|slew| of the target (2 % by default), from the first sample · residual vibration:
    RMS of the root strain over the last ``residual_window`` s.
    """
    ok = np.isfinite(angle)
    t, angle, root_strain, command = t[ok], angle[ok], root_strain[ok], command[ok]
    if t.size == 0:
        return {"final_angle_deg": math.nan, "final_error_deg": math.nan,
                "overshoot_deg": math.nan, "settling_time_s": math.nan,
                "peak_root_strain": math.nan, "residual_rms_root_strain": math.nan,
                "peak_command_v": 0.0, "peak_command_rate_v_per_s": 0.0, "duration_s": 0.0}
    start = angle[0]
    span = target - start
    direction = 1.0 if span >= 0 else -1.0
    last = t >= t[-1] - 0.1
    final = float(np.mean(angle[last]))
    over = float(max(0.0, np.max(direction * (angle - target))))
    tol = band * max(abs(span), 1e-9)
    outside = np.nonzero(np.abs(angle - target) > tol)[0]
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == angle.size - 1:
        settling = math.nan                           # never settled within the run
    else:
        settling = float(t[outside[-1] + 1] - t[0])
    window = t >= t[-1] - residual_window
    rate = np.abs(np.diff(command)) / dt if command.size > 1 else np.zeros(1)
    return {
        "final_angle_deg": math.degrees(final),
        "final_error_deg": math.degrees(final - target),
        "overshoot_deg": math.degrees(over),
        "settling_time_s": settling,
        "peak_root_strain": float(np.max(np.abs(root_strain))),
        "residual_rms_root_strain": float(np.sqrt(np.mean(root_strain[window] ** 2))),
        "peak_command_v": float(np.max(np.abs(command))),
        "peak_command_rate_v_per_s": float(np.max(rate)),
        "duration_s": float(t[-1] - t[0]),
    }
