"""``labrig runs``: the recordings under a directory, newest first, one line each, from their
meta.json alone (and a torn run's events.jsonl) — never their samples, so a listing of hundreds of
runs stays fast.

A run directory is one of three things here:

* ``finished``: meta.json finalised (the recorder's close wrote its exit status and the slew's
  summary: final error, residual vibration, the modes ERA identified in the free decay);
* ``torn``: meta.json as written at start, never finalised (the process was killed, the machine
  lost power); its interlock, if any, comes from events.jsonl, and the summary's figures are dashes;
* ``unreadable``: meta.json missing, not JSON, or not a recording's (the reader's one-line reason).

Reading goes through the reader's own bounded, validated readers (``labrig.record.reader``), so a
listing reads at most the meta and events sizes a load would, and whatever a directory holds ends
in one of those three records, never a traceback. Entries are SI (radians, strain); the table shows
degrees and µε.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from labrig.analysis.first_mode import first_mode
from labrig.errors import RecordingError, clip, show
from labrig.record import EVENTS_FILE, META_FILE, shown_path
from labrig.record.reader import (  # the reader's own bounded, checked reads
    check_events,
    read_events,
    read_meta,
)

FINISHED, TORN, UNREADABLE = "finished", "torn", "unreadable"
REASON_CHARS = 160          # an unreadable run's reason, as a table line shows it
NAME_CHARS = 80             # a name or label from a recording, as a table cell shows it
DASH = "—"


def _number(v: Any) -> float | None:
    """A finite number from a recording, or None (the recorder writes non-finite as null)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    x = float(v)
    return x if math.isfinite(x) else None


def _text(v: Any) -> str | None:
    return v if isinstance(v, str) else None


def start_time(meta: dict[str, Any]) -> _dt.datetime | None:
    """meta's start_time as an aware datetime (the recorder writes UTC ISO 8601; a time without
    its zone is UTC), or None when it is missing or not ISO 8601."""
    raw = meta.get("start_time")
    try:
        t = _dt.datetime.fromisoformat(raw) if isinstance(raw, str) else None
    except ValueError:
        return None
    if t is None:
        return None
    return t if t.tzinfo is not None else t.replace(tzinfo=_dt.timezone.utc)


def _start_time(meta: dict[str, Any], shown: str) -> _dt.datetime:
    t = start_time(meta)
    if t is None:
        raise RecordingError(f"{shown}: 'start_time' must be an ISO 8601 time, "
                             f"got {show(meta.get('start_time'))}")
    return t


def _law(gains: dict[str, Any]) -> str | None:
    """The law as the slew's flags name it: the gains' source (design or paper), and whether the
    design was time-varying or torque-shaped."""
    source = _text(gains.get("source"))
    if source is None:
        return None
    flags = (("time_varying", "time-varying"), ("torque_shaping", "torque-shaping"))
    extras = [word for key, word in flags if gains.get(key) is True]
    return " ".join([source, *extras])


def _first_mode(summary: dict[str, Any]) -> dict[str, float] | None:
    """The beam's first mode among those ERA identified in the free decay (the summary's
    ``modes``; labrig.analysis.first_mode), or None when the run identified none (a free decay
    shorter than ERA's window, or no summary)."""
    modes = summary.get("modes")
    rows = modes.get("identified") if isinstance(modes, dict) else None
    m = first_mode(rows if isinstance(rows, list) else [])
    if m is None:
        return None
    return {"frequency_hz": float(m["frequency_hz"]),
            "damping_percent": _number(m.get("damping_percent"))}


def _torn_interlock(events: Iterable[dict[str, Any]]) -> str | None:
    # The loop's interlock event names its interlock; the first one is what stopped the run.
    for ev in events:
        if ev.get("name") == "interlock":
            return _text(ev.get("interlock")) or "interlock"
    return None


def entry(run_dir: Path) -> dict[str, Any]:
    """One run directory's record (SI); ``status`` says which of finished, torn, unreadable."""
    base: dict[str, Any] = {"run": run_dir.name, "path": os.fspath(run_dir)}
    try:
        shown = shown_path(run_dir / META_FILE)
        meta = read_meta(run_dir / META_FILE)
        start = _start_time(meta, shown)
        finalised = meta.get("finalised") is True
        if finalised and not isinstance(meta.get("exit_status"), str):
            raise RecordingError(f"{shown}: a finalised run needs 'exit_status' (a string)")
        # A finished run's events are meta's, checked as load checks them; a torn run's, the log.
        events = (check_events(meta.get("events"), shown) if finalised
                  else read_events(run_dir / EVENTS_FILE)[0])
    except RecordingError as exc:
        return {**base, "status": UNREADABLE, "reason": clip(str(exc), REASON_CHARS)}
    rig = meta.get("rig") if isinstance(meta.get("rig"), dict) else {}
    gains = meta.get("gains") if isinstance(meta.get("gains"), dict) else {}
    slew = meta.get("slew") if isinstance(meta.get("slew"), dict) else {}
    summary = meta.get("summary") if finalised and isinstance(meta.get("summary"), dict) else {}
    if finalised:
        interlocks = summary.get("interlocks")
        interlock = (_text(interlocks[0]) if isinstance(interlocks, list) and interlocks
                     else _torn_interlock(events))
    else:
        interlock = _torn_interlock(events)
    target = _number(slew.get("target_rad"))
    if target is None and _number(summary.get("target_deg")) is not None:
        target = math.radians(summary["target_deg"])
    final_error = _number(summary.get("final_error_deg"))
    return {
        **base,
        "status": FINISHED if finalised else TORN,
        "start_time": start.isoformat(),
        "rig": _text(rig.get("name")),
        "target_rad": target,
        "law": _law(gains),
        "feedback": _text(gains.get("feedback")),
        "exit_status": meta["exit_status"] if finalised else TORN,
        "exit_code": meta.get("exit_code") if finalised else None,
        "interlock": interlock,
        "final_error_rad": None if final_error is None else math.radians(final_error),
        "residual_rms_strain": _number(summary.get("residual_rms_root_strain")),
        "first_mode": _first_mode(summary),
        "_start": start,
    }


def scan(root: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Every run directory under ``root``, newest first by meta's start_time (never by name or
    mtime: a copied directory keeps its start); unreadable ones after, by name. Files beside the
    runs and hidden directories are not runs and are skipped."""
    with os.scandir(root) as it:
        dirs = sorted((Path(e.path) for e in it
                       if not e.name.startswith(".") and e.is_dir()), key=lambda p: p.name)
    entries = [entry(d) for d in dirs]
    dated = sorted((e for e in entries if "_start" in e), key=lambda e: e["_start"], reverse=True)
    rest = [e for e in entries if "_start" not in e]
    for e in dated:
        del e["_start"]
    return dated + rest


def _fmt(x: float | None, spec: str) -> str:
    return DASH if x is None else format(x, spec)


def _shown(text: str | None) -> str:
    # A directory's name and meta's strings are input: one line, bounded, whatever they hold.
    return DASH if text is None else clip(text, NAME_CHARS)


def _row(e: dict[str, Any]) -> list[str]:
    if e["status"] == UNREADABLE:
        return [DASH, f"unreadable: {e['reason']}", _shown(e["run"])]
    start = _dt.datetime.fromisoformat(e["start_time"]).astimezone(_dt.timezone.utc)
    status, interlock = e["exit_status"], e["interlock"]
    # An interlock that stopped a finished run is usually its exit status too: named once.
    notes = ([] if e["exit_code"] is None else [f"exit {e['exit_code']}"]) + (
        [] if interlock in (None, status) else [interlock])
    exit_text = status + (f" ({', '.join(notes)})" if notes else "")
    mode = e["first_mode"]
    mode_text = DASH if mode is None else (
        f"{mode['frequency_hz']:.3f} Hz " + _fmt(mode["damping_percent"], ".2f") + " %")
    target, err, resid = e["target_rad"], e["final_error_rad"], e["residual_rms_strain"]
    return [start.strftime("%Y-%m-%d %H:%M:%SZ"), _shown(e["rig"]),
            DASH if target is None else f"{math.degrees(target):.2f}°",
            _shown(e["law"]), _shown(e["feedback"]), _shown(exit_text),
            DASH if err is None else f"{math.degrees(err):+.3f}°",
            DASH if resid is None else f"{resid * 1e6:.1f} µε",
            mode_text, _shown(e["run"])]


HEADER = ["start (UTC)", "rig", "target", "law", "feedback", "exit", "final error",
          "residual RMS", "ERA mode 1", "run"]


def table(entries: list[dict[str, Any]]) -> str:
    """The listing as aligned plain text: a header, then one line per run. An unreadable run's
    reason takes the line from the rig's column on."""
    rows = [_row(e) for e in entries]
    full = [r for r in rows if len(r) == len(HEADER)]
    widths = [max(len(r[k]) for r in [HEADER, *full]) for k in range(len(HEADER))]
    lines = []
    for r in [HEADER, *rows]:
        if len(r) == len(HEADER):
            lines.append("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip())
        else:
            lines.append(f"{r[0].ljust(widths[0])}  {r[1]}  ({r[2]})")
    return "\n".join(lines)
