"""Logger: a run's columns and events sent to one rerun RecordingStream (the series of
:mod:`labrig.live.entities`; rerun's logging, not Python's)."""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

from labrig.live.columns import ArrowColumns
from labrig.live.entities import event_text, series_groups, stream_keys

_LEVELS = {"interlock": "ERROR", "internal_error": "ERROR", "warning": "WARN"}


class Logger:
    """Sends columns (the recording's column names → arrays) to one RecordingStream.

    Used by the live streamer (many small batches) and by ``labrig view`` (one big one), so both
    produce the same series."""

    def __init__(self, rec, cfg, *, rate_hz: float = 1000.0, torque_shaping: bool = False,
                 beam_hz: float = 50.0) -> None:
        import rerun as rr

        # here, not at the top: importing labrig.live (a sink check, a refusal) needs no model
        from labrig.model.beam_filter import BeamFilter

        self.rr, self.rec, self.cfg = rr, rec, cfg
        self.n_g = int(cfg.n_gauges)
        self.dt = 1.0 / float(rate_hz)
        self.torque_shaping = bool(torque_shaping)
        self.decim = max(1, int(round(float(rate_hz) / float(beam_hz))))
        self.beam = BeamFilter(cfg)
        self.groups = series_groups(cfg, rate_hz=rate_hz, torque_shaping=self.torque_shaping)
        # called before each piece of work (see labrig.live.thread)
        self.gate: Callable[[], None] = lambda: None
        self.keys = stream_keys(cfg, torque_shaping=self.torque_shaping)
        self.columns = ArrowColumns(rr)

    def send_static(self) -> None:
        rr, rec = self.rr, self.rec
        for path, cols, _ in self.groups:
            rec.log(path, rr.SeriesLines(names=[name for _, name in cols]), static=True)

    def send(self, cols: dict[str, np.ndarray]) -> None:
        """Send a batch of rows. The work comes in short pieces with the GIL held (the time
        columns; per entity its arrow column, then its send; the beam), each preceded by
        ``gate()``, so the live streamer can fit each one into a gap of the control loop."""
        rr, rec = self.rr, self.rec
        t = np.asarray(cols["t_s"], dtype=np.float64)
        if t.size == 0:
            return
        tick = np.asarray(cols["tick"], dtype=np.int64)
        self.gate()
        idx = [rr.TimeColumn("time", duration=t), rr.TimeColumn("tick", sequence=tick)]
        for path, keys, f in self.groups:
            v = f(np.stack([np.asarray(cols[k], dtype=np.float64) for k, _ in keys], axis=1))
            self.gate()
            column = self.columns.scalars(v)
            self.gate()
            rec.send_columns(path, indexes=idx, columns=column)
        sel = np.flatnonzero(tick % self.decim == 0)
        if sel.size:
            strains = np.stack([np.asarray(cols[f"strain_{k}"], dtype=np.float64)[sel]
                                for k in range(self.n_g)], axis=1)
            theta = np.asarray(cols["angle_rad"], dtype=np.float64)[sel]
            ok = np.isfinite(theta) & np.all(np.isfinite(strains), axis=1)
            sel, strains, theta = sel[ok], strains[ok], theta[ok]
        if sel.size:
            self.gate()
            q = self.beam.modal(strains)
            bidx = [rr.TimeColumn("time", duration=t[sel]),
                    rr.TimeColumn("tick", sequence=tick[sel])]
            column = self.columns.scalars(self.beam.tip(q)[:, None])
            self.gate()
            rec.send_columns("/beam/tip_deflection", indexes=bidx, columns=column)
            self.gate()
            column = self.columns.strips(self.beam.shape(theta, q))   # (k, points, 2): a strip/row
            self.gate()
            rec.send_columns("/beam/shape", indexes=bidx, columns=column)

    def send_events(self, events: Iterable[dict]) -> None:
        rr = self.rr
        ev = [e for e in events if isinstance(e, dict) and "name" in e]
        if not ev:
            return
        t = np.array([float(e.get("t_s", 0.0)) for e in ev])
        texts = [event_text(e) for e in ev]
        levels = [_LEVELS.get(e["name"], "INFO") for e in ev]
        self.rec.send_columns("/events", indexes=[rr.TimeColumn("time", duration=t)],
                              columns=rr.TextLog.columns(text=texts, level=levels))
