"""What a run streams: the entity paths, the series inside each, the row keys they read.

Timelines ``time`` (t_s as a duration) and ``tick`` (the loop tick). Scalars: one column per
series, named by SeriesLines.

======================  ======================================================  ============
entity                  series                                                  rate
======================  ======================================================  ============
/angle                  [measured θ, target], rad                               every row
/strain                 [gauge 0 .. gauge n−1] surface strain                   every row
/command                [e_a (armature V), DAC (V)], + [u (MU)] when torque     every row
                        shaping is on
/limits                 [low, high] limit switch tripped (0/1)                  every row
/status                 [amp enabled (0/1), phase code (−1: final safe row),    every row
                        overrun 0/1]
/timing                 [period error = period − 1/rate, compute time], µs      every row
/events                 TextLog: interlocks (ERROR), warnings (WARN),           as they come
                        armed/safe (INFO)
/beam/shape             LineStrips2D: deflected beam (x, y), m, rotated by θ    beam_hz
/beam/tip_deflection    reconstructed tip deflection y(ℓ), m                    beam_hz
======================  ======================================================  ============

The beam (:class:`labrig.model.beam_filter.BeamFilter`) is drawn for the rows whose tick is a
multiple of round(rate_hz / beam_hz) (50 Hz at 1 kHz by default), so a replay draws exactly the
same frames.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

Transform = Callable[[np.ndarray], np.ndarray]


def _same(v: np.ndarray) -> np.ndarray:
    return v


def series_groups(cfg, *, rate_hz: float = 1000.0, torque_shaping: bool = False
                  ) -> list[tuple[str, list[tuple[str, str]], Transform]]:
    """(entity, [(column, series name)], transform) of the scalar entities: one send_columns per
    entity and batch."""
    dt = 1.0 / float(rate_hz)
    return [
        ("/angle", [("angle_rad", "measured"), ("target_rad", "target")], _same),
        ("/strain", [(f"strain_{k}", f"gauge {k} (x = {x:g} m)")
                     for k, x in enumerate(cfg.beam.gauge_x)], _same),
        ("/command", [("command_v", "e_a (V)"), ("dac_v", "DAC (V)"),
                      *([("u_mu", "u (MU)")] if torque_shaping else [])], _same),
        ("/limits", [("limit_low", "low"), ("limit_high", "high")], _same),
        ("/status", [("amp_enabled", "amp enabled"), ("phase", "phase"), ("overrun", "overrun")],
         _same),
        ("/timing", [("period_s", "period error (µs)"), ("compute_s", "compute (µs)")],
         lambda v: (v - np.array([dt, 0.0])) * 1e6),
    ]


def stream_keys(cfg, *, torque_shaping: bool = False) -> list[str]:
    """The row keys the live view uses (the rest of a row is not streamed)."""
    groups = series_groups(cfg, torque_shaping=torque_shaping)
    return sorted({"t_s", "tick", "angle_rad"} | {k for _, cols, _ in groups for k, _ in cols})


def entity_paths(n_gauges: int = 3, torque_shaping: bool = False) -> list[str]:
    """Every entity a run streams (the series inside each are in the module docstring)."""
    return ["/angle", "/strain", "/command", "/limits", "/status", "/timing", "/events",
            "/beam/shape", "/beam/tip_deflection"]


def event_text(e: dict) -> str:
    details = ", ".join(f"{k}={v}" for k, v in e.items() if k not in ("name", "t_s", "wall_time"))
    return f"{e['name']}: {details}" if details else str(e["name"])


def rows_to_columns(rows: list[dict], keys: Iterable[str]) -> dict[str, np.ndarray]:
    n = len(rows)
    return {k: np.fromiter((r[k] for r in rows), dtype=np.float64, count=n) for k in keys}
