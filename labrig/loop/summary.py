"""The summary of a slew: its figures of merit, its interlocks and limits, the loop's timing, and
the closed-loop modes of its free decay (ERA, beside the design model's prediction)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from labrig.analysis.metrics import slew_metrics

__all__ = ["REALTIME_SLACK_FRACTION", "REALTIME_SLACK_PERIODS", "Summary"]

# The armed phase kept real time if its wall time exceeded the time its rows covered by no more
# than this (the first wait and the stop's bookkeeping are a period or two).
REALTIME_SLACK_PERIODS, REALTIME_SLACK_FRACTION = 10, 0.01


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else 0.0


def _percentiles(a: np.ndarray) -> dict[str, float]:
    return {"p50": _pct(a, 50), "p99": _pct(a, 99), "max": _pct(a, 100)}


class Summary:
    """SlewLoop's summary (a mixin). Set by SlewLoop: ``opts``, ``dt``, ``n_g``, ``design``,
    ``slew_time``, ``supervisor``, ``timing``, ``_rows``, ``armed_at``, ``safe_at``,
    ``run_time_s``, ``skipped_samples``, ``arrival_lag_s``, ``spin_s``, ``_paced``,
    ``stream_drops``, ``warnings`` and, once run, ``law``."""

    opts: Any
    dt: float
    n_g: int
    design: Any
    slew_time: float
    supervisor: Any
    timing: dict
    _rows: dict
    armed_at: float | None
    safe_at: float | None
    run_time_s: float
    skipped_samples: int
    arrival_lag_s: float
    spin_s: float
    _paced: bool
    stream_drops: int
    warnings: list[str]

    def timing_us(self) -> dict[str, np.ndarray]:
        """The per-tick timing series the summary's percentiles are taken from, in µs: |period
        error| (start − deadline), compute (read → command) and the thread's own CPU per tick."""
        return {"period_error": np.abs(np.asarray(self.timing["period_error"])) * 1e6,
                "compute": np.asarray(self.timing["compute"]) * 1e6,
                "work_cpu": np.asarray(self.timing["work_cpu"]) * 1e6}

    def summary(self, target: float) -> dict:
        r = {k: np.asarray(v, dtype=float) for k, v in self._rows.items()}
        m = slew_metrics(r["t_s"], r["angle_rad"], target, r["strain_0"], r["command_v"], self.dt)
        sup = self.supervisor
        trip = sup.trip
        return {
            "target_deg": math.degrees(target),
            **m,
            "interlocks": [] if trip is None else [trip.name],
            "interlock_counts": dict(sup.counts),
            "limits": {"voltage_clamp": sup.clamps, "slew_rate": sup.slew_limited},
            "loop": self._loop_summary(),
            "stream_drops": self.stream_drops,
            "warnings": list(self.warnings),
            "modes": self._modes(r),
        }

    def _loop_summary(self) -> dict:
        """The summary's ``loop``: ticks, overruns, timing percentiles, pacing and real time."""
        us = self.timing_us()
        work = us["work_cpu"]
        realtime = self.opts.realtime
        wall = None
        if realtime and None not in (self.armed_at, self.safe_at):
            wall = self.safe_at - self.armed_at
        # Behind real time: the armed phase's wall time beyond the time its rows covered (a loop
        # that re-anchors its grid after each stall runs the whole slew late; a device-paced one
        # does not).
        behind = max(0.0, wall - self.run_time_s) if wall is not None else None
        kept = None if behind is None else behind <= max(
            REALTIME_SLACK_PERIODS * self.dt, REALTIME_SLACK_FRACTION * self.run_time_s)
        return {"ticks": int(len(self.timing["compute"])),
                "overruns": int(np.sum(self.timing["overrun"])),
                "period_error_us": _percentiles(us["period_error"]),
                "compute_us": _percentiles(us["compute"]),
                "work_cpu_us": _percentiles(work),
                "cpu_bound_ticks": int(np.count_nonzero(work > self.dt * 1e6)),
                "skipped_samples": self.skipped_samples,
                "arrival_lag_us": round(self.arrival_lag_s * 1e6, 1),
                "rate_hz": self.opts.rate_hz, "realtime": self.opts.realtime,
                "spin_s": self.spin_s if self.opts.realtime else None,
                "paced_by": None if not realtime else ("device" if self._paced else "host"),
                "run_s": round(self.run_time_s, 6),
                "wall_s": None if wall is None else round(wall, 6),
                "behind_s": None if behind is None else round(behind, 6),
                "kept_real_time": kept}

    def _modes(self, r: dict) -> dict | None:
        """Closed-loop modes of the free decay after t_f (ERA), beside the design model's
        prediction."""
        law = getattr(self, "law", None)
        if law is None or r["t_s"].size == 0:
            return None
        from labrig.analysis.run_modes import predicted_modes, run_modes

        predicted = predicted_modes(self.design, law.g, law.torque)
        strains = [r[f"strain_{i}"] for i in range(self.n_g)]
        channels = np.column_stack([r["angle_rad"], *strains])
        try:
            return run_modes(r["t_s"], channels, self.slew_time, self.dt, predicted)
        except np.linalg.LinAlgError:   # a record ERA cannot realise: no modes, not a failed run
            return None
