"""One sample × law: a whole-stack virtual slew, as ``labrig slew --virtual --no-record`` runs it,
returned as one row.

The path is the command's: the rig built from the backend registry (``labrig.rig.build_rig``,
the in-process simulated rig, virtual time), the law designed (``labrig.control.design``) and run
by ``labrig.loop.SlewLoop`` — the drivers, the DAQ's sample checks, preflight and bias removal,
the supervisor and its interlocks, the summary with its figures of merit and ERA. Two things
differ from a slew at the command line, each because a sweep asks it: the law is designed on the
nominal rig file while the simulated rig is built from the drawn one (spec.py says why), and no
calibration file is looked up (the loop arms on the rig file's nominal constants, as a simulated
rig without one does: the constants' errors are the sweep's to draw, not the user's store's).
Nothing is recorded: a row holds the run's figures.

A run that raises is a row with its error text and exit code (2 for bad input such as a drawn
rig the rig-file checks refuse, 1 for an internal error), never a failed sweep.
"""

from __future__ import annotations

import math
import time
from typing import Any

from labrig import config
from labrig.analysis.first_mode import first_mode
from labrig.errors import BadInput, ExitCode, clip
from labrig.sweep.draw import draw, drawn_data
from labrig.sweep.spec import Law, Sweep

__all__ = ["FIGURES", "ROW_FIELDS", "row_schema", "run_one"]

# Every figure of merit of a slew's summary (labrig.analysis.metrics.slew_metrics) and the beam's
# first mode among those ERA identified in the free decay after t_f (labrig.analysis.first_mode).
FIGURES = ("final_angle_deg", "final_error_deg", "overshoot_deg", "settling_time_s",
           "peak_root_strain", "residual_rms_root_strain", "peak_command_v",
           "peak_command_rate_v_per_s", "duration_s", "mode1_frequency_hz",
           "mode1_damping_percent")
# The rest of a row, besides the key (sample, law), the drawn parameters and the figures.
ROW_FIELDS = {"rig_seed": "int64", "ticks": "int64", "overruns": "int64",
              "voltage_clamp_ticks": "int64", "interlock": "string", "interlocks": "string",
              "exit_status": "string", "exit_code": "int64", "error": "string",
              "warnings": "string", "wall_s": "float64"}
ERROR_CHARS = 400
# The designs of this process, by (sweep fingerprint, law): the oldest dropped past MAX_DESIGNS.
_DESIGNS: dict[tuple[str, Law], Any] = {}
MAX_DESIGNS = 32


def row_schema(sweep: Sweep) -> dict[str, str]:
    """The rows' columns and their Arrow types, in order (every row has all of them)."""
    return {"sample": "int64", "law": "string", **{c.name: "float64" for c in sweep.columns},
            **{f: "float64" for f in FIGURES}, **ROW_FIELDS}


def _first_mode(modes: dict | None) -> tuple[float, float]:
    first = first_mode((modes or {}).get("identified") or [])
    if first is None:
        return math.nan, math.nan
    return float(first["frequency_hz"]), float(first["damping_percent"])


def _configs(sweep: Sweep, law: Law, overrides: dict[str, Any]) -> tuple[Any, Any]:
    """The nominal rig (the law's design) and the drawn rig (the simulated rig's), each with the
    sweep's t_f and the law's terminal constraint, as ``labrig slew`` sets them."""
    t_f = sweep.file.t_f
    out = []
    for data in (sweep.rig_data, drawn_data(sweep.rig_data, overrides)):
        cfg = config.from_data(data, sweep.rig_src)
        if t_f is not None:
            cfg = cfg.replace(controller={"slew_time": t_f})
        out.append(config.with_terminal(cfg, law.terminal))
    return out[0], out[1]


def _slew(sweep: Sweep, law: Law, nominal: Any, drawn: Any, rig_seed: int) -> Any:
    """The slew of ``labrig slew --virtual --no-record`` (labrig.commands.slew's _slew_on, with
    no calibration, no live view and no signal handlers: a worker thread cannot install them)."""
    from labrig.control.law import LawOptions, design_for
    from labrig.loop import SlewLoop, SlewOptions
    from labrig.rig import build_rig

    f = sweep.file
    rig = build_rig(drawn, "sim", seed=rig_seed, max_sample_age=None, realtime=False,
                    sample_rate=f.rate_hz)
    try:
        # Every run of a law designs the same nominal rig: one design per law and process (a
        # frozen Design; the torque-shaped one costs seconds, more than a 10-s virtual slew).
        options = LawOptions(feedback=law.feedback or nominal.controller.feedback,
                             gains=law.gains, time_varying=law.time_varying,
                             torque_shaping=law.torque_shaping, velocity_gains=law.velocity_gains)
        key = (sweep.fingerprint(), law)
        d = _DESIGNS.get(key)
        if d is None:
            # The gains' own rig file (Table 2's weights for table2, the paper's slew time for
            # paper-critical), as labrig slew sets it before its design.
            d = design_for(config.with_gains(nominal, law.gains), options)
            if len(_DESIGNS) >= MAX_DESIGNS:
                _DESIGNS.pop(next(iter(_DESIGNS)))
            _DESIGNS[key] = d
        target = (math.radians(f.target_deg) if f.target_deg is not None
                  else nominal.controller.slew_angle)
        opts = SlewOptions(target=target, duration=f.duration, rate_hz=f.rate_hz,
                           realtime=False, law=options, record_root=None, calibration=None,
                           install_signals=False)
        return SlewLoop(rig, d, opts).run()
    finally:
        rig.release()


def run_one(sweep: Sweep, sample: int, law_name: str) -> dict[str, Any]:
    """Sample ``sample`` slewed with the law ``law_name``: one row (``row_schema``'s columns)."""
    started = time.perf_counter()
    law = next(x for x in sweep.laws if x.name == law_name)
    d = draw(sweep, sample)
    row: dict[str, Any] = {"sample": sample, "law": law.name, **d.columns,
                           **{f: math.nan for f in FIGURES}, "rig_seed": d.rig_seed, "ticks": 0,
                           "overruns": 0, "voltage_clamp_ticks": 0, "interlock": "",
                           "interlocks": "", "exit_status": "", "exit_code": 0, "error": "",
                           "warnings": ""}
    try:
        nominal, drawn = _configs(sweep, law, d.overrides)
        result = _slew(sweep, law, nominal, drawn, d.rig_seed)
    except BadInput as exc:
        row.update(exit_status="refused", exit_code=int(exc.exit_code),
                   error=clip(str(exc), ERROR_CHARS))
    except Exception as exc:     # a bug, or numerics: the row says which, the sweep goes on
        row.update(exit_status="internal error", exit_code=int(ExitCode.INTERNAL),
                   error=clip(f"{exc.__class__.__name__}: {exc}", ERROR_CHARS))
    else:
        s = result.summary
        for key in FIGURES[:9]:
            value = s.get(key)
            row[key] = math.nan if value is None else float(value)
        row["mode1_frequency_hz"], row["mode1_damping_percent"] = _first_mode(s.get("modes"))
        names = [str(ev["interlock"]) for ev in result.interlocks]
        row.update(ticks=int(s["loop"]["ticks"]), overruns=int(s["loop"]["overruns"]),
                   voltage_clamp_ticks=int(s["limits"]["voltage_clamp"]),
                   interlock=names[0] if names else "", interlocks=",".join(names),
                   exit_status=str(result.exit_status), exit_code=int(result.exit_code),
                   warnings=clip(" | ".join(result.warnings), ERROR_CHARS))
        if int(result.exit_code) == int(ExitCode.INTERNAL):
            row["error"] = clip(str(result.exit_status), ERROR_CHARS)
    row["wall_s"] = time.perf_counter() - started
    return row
