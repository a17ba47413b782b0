"""The rows of a slew: the recording's columns, one row per tick, and where each row goes.

A row goes to the per-tick columns the summary and the status line read (``SlewLoop._rows``,
preallocated: labrig.loop.series), to the recorder, and to the live stream without blocking. Every
tick makes a fresh dict: the stream may still hold the previous one.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from labrig.control.phases import PhaseCode
from labrig.errors import RecordingError

__all__ = ["COLUMNS", "Rows", "record_columns"]

# The recording's columns before the per-channel ones (strain_0…, then ai_0…), with their dtypes.
COLUMNS = {"t_s": "float64", "wall_s": "float64", "tick": "int64", "seq": "int64",
           "angle_rad": "float64", "target_rad": "float64", "u_mu": "float64",
           "command_v": "float64", "dac_v": "float64", "amp_enabled": "bool",
           "limit_low": "bool", "limit_high": "bool", "phase": "int64", "period_s": "float64",
           "compute_s": "float64", "overrun": "bool"}

_SAFE = int(PhaseCode.SAFE)      # the phase of the final 0 V row, as the plain int recorded
_wall_time = time.time           # a module global: read once a tick


class _Absent:
    """A sample and reading that never came (a stop before the first tick): seq -1, NaNs."""

    def __init__(self, n_gauges: int, n_ai: int) -> None:
        self.seq, self.theta = -1, math.nan
        self.strains, self.ai = np.full(n_gauges, math.nan), np.full(n_ai, math.nan)


class _ZeroOutput:
    """The command of the safe row: 0 V commanded, 0 V at the converter."""

    armature_v = dac_v = 0.0


def record_columns(n_gauges: int, n_ai: int) -> dict[str, str]:
    """Every column of a rig's recording: ``COLUMNS``, then a strain and a converter column per
    gauge and per analog input."""
    cols = dict(COLUMNS)
    for k in range(n_gauges):
        cols[f"strain_{k}"] = "float64"
    for k in range(n_ai):
        cols[f"ai_{k}"] = "float64"
    return cols


class Rows:
    """SlewLoop's rows (a mixin). Set by SlewLoop: ``rig``, ``n_g``, ``dt``, ``opts``,
    ``recorder``, ``_rows`` (and ``_row_table``, whose columns they are), ``_column_names``
    (``_columns()``' keys), ``_strain_keys``, ``_ai_keys``,
    ``_target``, ``stream_drops``, ``_record_error``."""

    rig: Any
    n_g: int
    dt: float
    opts: Any
    recorder: Any
    stream_drops: int
    _rows: dict
    _row_table: Any
    _column_names: tuple[str, ...]
    _strain_keys: tuple[str, ...]
    _ai_keys: tuple[str, ...]
    _target: float
    _record_error: BaseException | None

    def _columns(self) -> dict[str, str]:
        return record_columns(self.n_g, self.rig.daq.n_ai)

    def _row(self, tick: int, t: float, sample: Any, reading: Any, *, u: float, out: Any,
             period: float, compute: float, overrun: bool, phase: int) -> dict:
        """One tick's row: its sample and its reading, the law's u, the command written (``out``:
        the amplifier's output, e_a and the converter's volts), the tick's timing, the phase
        code (``PhaseCode``). The keywords are checked against the parameters at the call, not
        built into a dict: no allocation for the names."""
        rig = self.rig
        row = {"t_s": t, "wall_s": _wall_time(), "tick": tick, "seq": sample.seq,
               "angle_rad": reading.theta, "target_rad": self._target, "u_mu": u,
               "command_v": out.armature_v, "dac_v": out.dac_v,
               "amp_enabled": rig.amplifier.enabled, "limit_low": rig.limit_low.tripped,
               "limit_high": rig.limit_high.tripped, "phase": phase, "period_s": period,
               "compute_s": compute, "overrun": overrun}
        row.update(zip(self._strain_keys, reading.strains.tolist()))   # tolist: Python floats
        row.update(zip(self._ai_keys, sample.ai.tolist()))
        return row

    def _safe_row(self, tick: int, t: float, sample: Any, reading: Any) -> dict:
        """The row of the safe stop: 0 V commanded, the amplifier disabled, beside the last
        sample and reading (seq -1 and NaNs if there were none)."""
        if sample is None or reading is None:
            absent = _Absent(self.n_g, self.rig.daq.n_ai)
            sample = absent if sample is None else sample
            reading = absent if reading is None else reading
        return self._row(tick, t, sample, reading, u=0.0, out=_ZeroOutput, period=self.dt,
                         compute=0.0, overrun=False, phase=_SAFE)

    def _record(self, row: dict, *, metrics: bool = True) -> None:
        """The row to the per-tick columns (``metrics``: not the final safe row, which is the
        exit, not the control law), the recorder and the live stream."""
        if metrics:
            self._row_table.put((row["t_s"], row["angle_rad"], row["command_v"],
                                 *[row[k] for k in self._strain_keys]))
        rec = self.recorder
        if rec is not None:
            try:
                rec.append(row)
            except RecordingError as exc:              # the loop stops at the end of this tick
                if self._record_error is None:
                    self._record_error = exc
        stream = self.opts.stream
        if stream is not None:
            try:
                stream.put_nowait(row)
            except Exception:                      # a full or dead viewer never stops the run
                self.stream_drops += 1

    def _stream_row(self, values: tuple) -> None:
        """A tick's row, given as its values in the recording's columns' order, to the live
        stream (a fresh dict: the stream may still hold the previous one)."""
        try:
            self.opts.stream.put_nowait(dict(zip(self._column_names, values)))
        except Exception:                          # a full or dead viewer never stops the run
            self.stream_drops += 1
