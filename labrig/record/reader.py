"""Loading a run directory: meta.json and events.jsonl validated, samples.arrows read
(labrig.record.arrow_reader), and how the run ended — finalised, never closed, or cut short."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from labrig.errors import RecordingError, show
from labrig.record.arrow_reader import read_samples
from labrig.record.bounded import parse_json, read_bounded
from labrig.record.layout import ARROW_TYPES, EVENTS_FILE, META_FILE, SAMPLES_FILE
from labrig.record.messages import shown_path

# The bounds of the JSON files (samples.arrows': labrig.record.arrow_reader).
MAX_META_BYTES = 16 << 20
MAX_EVENTS_BYTES = 64 << 20
MAX_COLUMNS = 1024
MAX_COLUMN_NAME = 256


@dataclass
class Run:
    """A loaded recording."""

    path: Path
    meta: dict[str, Any]
    columns: dict[str, np.ndarray]
    events: list[dict[str, Any]] = field(default_factory=list)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.columns[name]
        except KeyError:
            have = ", ".join(self.columns)
            raise KeyError(f"{self.path}: no column {name!r} (have {have})") from None

    def __contains__(self, name: object) -> bool:
        return name in self.columns

    @property
    def n_rows(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    def to_pandas(self) -> Any:
        """The samples as a pandas DataFrame (pandas is optional; ImportError if absent)."""
        try:
            import pandas as pd  # noqa: PLC0415 - optional dependency
        except ImportError:
            raise ImportError("Run.to_pandas() needs pandas, which is not installed") from None
        return pd.DataFrame(self.columns)


def _is_count(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_code(v: Any) -> bool:
    return v is None or (isinstance(v, int) and not isinstance(v, bool))


# meta.json's keys that load() or its readers use: the check each value must pass, and its words.
_META_FIELDS: tuple[tuple[str, Any, str], ...] = (
    ("finalised", lambda v: isinstance(v, bool), "true or false"),
    ("n_rows", _is_count, "a row count (an integer >= 0)"),
    ("lost_rows", _is_count, "a row count (an integer >= 0)"),
    ("lost_events", _is_count, "a count (an integer >= 0)"),
    ("exit_status", lambda v: v is None or isinstance(v, str), "a string"),
    ("exit_code", _is_code, "an integer"),
    ("summary", lambda v: isinstance(v, dict), "an object"),
    ("rig", lambda v: isinstance(v, dict), "an object"),
    ("calibration", lambda v: isinstance(v, dict), "an object"),
    ("gains", lambda v: isinstance(v, dict), "an object"),
)


def check_events(events: Any, where: str) -> list[dict[str, Any]]:
    if not isinstance(events, list):
        raise RecordingError(f"{where}: 'events' must be a list, got {show(events)}")
    for k, ev in enumerate(events):
        _check_event(ev, f"{where}: event {k}")
    return events


def _check_event(ev: Any, where: str) -> None:
    if not isinstance(ev, dict):
        raise RecordingError(f"{where}: expected a JSON object, got {show(ev)}")
    if not isinstance(ev.get("name"), str):
        raise RecordingError(f"{where}: 'name' must be a string, got {show(ev.get('name'))}")
    # null: a time that was not finite (the recorder writes strict JSON)
    if not (_is_number(ev.get("t_s")) or ev.get("t_s", 0) is None):
        raise RecordingError(f"{where}: 't_s' must be a number, got {show(ev.get('t_s'))}")


def read_meta(path: Path) -> dict[str, Any]:
    shown = shown_path(path)
    raw = read_bounded(path, MAX_META_BYTES, "missing (not a labrig run directory?)")
    meta = parse_json(raw, shown)
    if not isinstance(meta, dict):
        raise RecordingError(f"{shown}: expected a JSON object, got {type(meta).__name__}")
    spec = meta.get("columns")
    if (not isinstance(spec, dict) or not 0 < len(spec) <= MAX_COLUMNS
            or any(not 0 < len(k) <= MAX_COLUMN_NAME for k in spec)
            or any(not isinstance(v, str) or v not in ARROW_TYPES for v in spec.values())):
        raise RecordingError(
            f"{shown}: 'columns' must map 1 to {MAX_COLUMNS} column names (at most "
            f"{MAX_COLUMN_NAME} characters) to {'/'.join(ARROW_TYPES)}, got {show(spec)}"
        )
    for key, ok, want in _META_FIELDS:
        if key in meta and not ok(meta[key]):
            raise RecordingError(f"{shown}: {key!r} must be {want}, got {show(meta[key])}")
    time_column = meta.get("time_column")
    if "time_column" in meta and not (isinstance(time_column, str) and time_column in spec):
        raise RecordingError(f"{shown}: 'time_column' must name one of the columns, got "
                             f"{show(time_column)}")
    return meta


def read_events(path: Path) -> tuple[list[dict[str, Any]], bool]:
    """Events from events.jsonl; a torn final line (crash mid-append) is dropped."""
    raw = read_bounded(path, MAX_EVENTS_BYTES)
    lines = bytes(raw).split(b"\n")
    torn = False
    if lines and lines[-1] == b"":
        lines.pop()
    elif lines:
        # Every complete record ends with "\n"; a tail without one was cut mid-write.
        lines.pop()
        torn = True
    shown = shown_path(path)
    events: list[dict[str, Any]] = []
    for number, line in enumerate(lines, start=1):
        obj = parse_json(line, f"{shown}: line {number}")
        _check_event(obj, f"{shown}: line {number}")
        events.append(obj)
    return events, torn


def load(run_dir: str | os.PathLike[str]) -> Run:
    """Load a run directory, tolerating a crash at any point of the recording.

    ``meta['exit_status'] == 'incomplete'`` if the run was never closed (events then come
    from events.jsonl); ``meta['truncated']`` is True if a torn tail (samples or events)
    was dropped or a finalised run lost rows (a disk that filled: ``lost_rows``; or batches
    cut after the fact). Raises RecordingError (one line) on anything else: a recording is
    input, and whatever its files hold (flipped bytes, wrong types, deep nesting, links to
    devices or FIFOs, files without end) ends in a run or that error, after reading at most
    each file's bound (``MAX_*_BYTES``).
    """
    d = Path(run_dir)
    if not d.is_dir():
        raise RecordingError(f"{shown_path(d)}: no such run directory")
    meta = read_meta(d / META_FILE)
    spec = {str(k): str(v) for k, v in meta["columns"].items()}
    columns, scan = read_samples(d / SAMPLES_FILE, spec)
    n_rows = len(next(iter(columns.values())))
    truncated = scan.torn
    if meta.get("finalised"):
        shown_meta = shown_path(d / META_FILE)
        events = check_events(meta.get("events"), shown_meta)
        if not isinstance(meta.get("exit_status"), str):     # a closed run says how it ended
            raise RecordingError(f"{shown_meta}: a finalised run needs 'exit_status' (a string), "
                                 f"got {show(meta.get('exit_status'))}")
        # A finalised run always ends with EOS; missing EOS or rows means the file was cut
        # after the fact (interrupted copy, disk trouble) or rows could not be written.
        expected_rows = meta.get("n_rows")
        short = isinstance(expected_rows, int) and n_rows < expected_rows
        if not scan.eos or short or meta.get("lost_rows"):
            truncated = True
    else:
        events, events_torn = read_events(d / EVENTS_FILE)
        truncated = truncated or events_torn
        meta["exit_status"] = "incomplete"
        meta["events"] = events
    meta["truncated"] = truncated
    return Run(path=d, meta=meta, columns=columns, events=list(events))
