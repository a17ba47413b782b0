"""Fuzz harnesses for recordings: hypothesis strategies of hostile run directories and the promise
each is held to — ``labrig.record.load`` returns a valid run or raises one-line RecordingError,
and never hangs; ``labrig view`` exits 0 or 2 with one line, never 1 or a traceback.

Used by tests/test_record_fuzz.py (a small deterministic budget) and benchmarks/fuzz_records.py
(a large one, with counts per outcome). A mutation is a plain tuple, so a failure prints what
was done to the recording:

* ``("flip", file, region, [(offset, xor), ...])`` — bytes flipped, offsets taken in ``region``
  of samples.arrows (``schema``, ``batch_meta``: a record batch's metadata, ``body``: its data)
  or anywhere in ``file``;
* ``("truncate", file, offset)``, ``("insert", file, offset, bytes)``;
* ``("meta", key, value)`` / ``("meta_delete", key)`` — a meta.json field set to any JSON value;
* ``("meta_text", key, text)`` — a field set to raw JSON text (huge numbers, NaN, deep nesting);
* ``("event", index, key, value)`` — a field of an event (in meta.json, or in events.jsonl of a
  run that was never closed);
* ``("special", file, kind)`` — the file replaced by a link to /dev/zero, /dev/urandom or
  /dev/null, a FIFO, a directory, a socket, a dangling link or a link loop.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import struct
from pathlib import Path

import numpy as np
from hypothesis import strategies as st

from labrig.record import Recorder, RecordingError, Run, load

from fuzz_guard import hang_guard as _hang_guard

HANG_S = 10.0    # a load of these few-KB recordings takes milliseconds: this catches a hang only
FILES = ("samples.arrows", "meta.json", "events.jsonl")
SPECIAL = ("/dev/zero", "/dev/urandom", "/dev/null", "fifo", "directory", "socket", "dangling",
           "loop")
COLUMNS = {"t_s": "float64", "seq": "uint32", "k": "int64", "ok": "bool", "theta_rad": "float64"}
N_ROWS, BATCH = 300, 50


def hang_guard(seconds: float = HANG_S):
    """The shared guard (tests/fuzz_guard.py) at this harness's bound."""
    return _hang_guard(seconds)


# ---- the recordings mutated ---------------------------------------------------------------------


def _row(i: int) -> dict:
    return {"t_s": i * 1e-3, "seq": i, "k": -3 * i, "ok": i % 3 == 0, "theta_rad": 0.25 * i}


def make_bases(root: Path) -> dict[str, Path]:
    """Two recordings made by the real Recorder: ``final`` (closed: EOS, finalised meta.json) and
    ``open`` (copied while still recording, as a crash leaves it: events in events.jsonl only)."""
    root.mkdir(parents=True, exist_ok=True)
    final, opened = root / "final", root / "open"
    if not final.exists():
        rec = Recorder(final, COLUMNS, {"rig": {"name": "fuzz"}}, flush_every_rows=BATCH,
                       reserve_bytes=0)
        for i in range(N_ROWS):
            rec.append(_row(i))
        rec.event("armed", 0.0, target_rad=0.5)
        rec.event("safe", 0.3)
        rec.close(summary={"rms": 0.1})
    if not opened.exists():
        rec = Recorder(root / "open-src", COLUMNS, {"rig": {"name": "fuzz"}},
                       flush_every_rows=BATCH, reserve_bytes=0)
        for i in range(N_ROWS):
            rec.append(_row(i))
        rec.event("armed", 0.0)
        rec.flush()
        shutil.copytree(root / "open-src", opened)
        rec.close()
    return {"final": final, "open": opened}


def message_spans(data: bytes) -> list[tuple[int, int, int]]:
    """(start, body start, end) of each IPC message of a good samples.arrows (its framing: the
    continuation marker, the metadata length, the body length from pyarrow's reader)."""
    import pyarrow as pa

    src = pa.BufferReader(pa.py_buffer(data))
    reader = pa.ipc.open_stream(src)
    ends = [src.tell()]
    for _ in reader:
        ends.append(src.tell())
    spans, start = [], 0
    for end in ends:
        meta_len = struct.unpack_from("<i", data, start + 4)[0]
        spans.append((start, start + 8 + meta_len, end))
        start = end
    return spans


# ---- strategies ----------------------------------------------------------------------------------

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=20),
    lambda children: st.lists(children, max_size=4)
    | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=12)
META_KEYS = ("columns", "finalised", "n_rows", "events", "exit_status", "exit_code", "time_column",
             "summary", "rig", "lost_rows", "format")
NUMBER_TEXTS = ("1e999", "-1e999", "NaN", "Infinity", "1" + "0" * 5000, "9" * 400, "-0", "1e-400",
                "2.5", "18446744073709551617")


@st.composite
def mutations(draw):
    kind = draw(st.sampled_from(("flip", "flip", "flip", "truncate", "insert", "meta",
                                 "meta_delete", "meta_text", "nest", "event", "special")))
    if kind == "flip":
        file = draw(st.sampled_from(FILES))
        region = (draw(st.sampled_from(("schema", "batch_meta", "body", "any")))
                  if file == FILES[0] else "any")
        flips = draw(st.lists(st.tuples(st.integers(0, 1 << 20), st.integers(1, 255)),
                              min_size=1, max_size=8))
        return ("flip", file, region, flips)
    if kind == "truncate":
        return ("truncate", draw(st.sampled_from(FILES)), draw(st.integers(0, 1 << 20)))
    if kind == "insert":
        return ("insert", draw(st.sampled_from(FILES)), draw(st.integers(0, 1 << 20)),
                draw(st.binary(min_size=1, max_size=64)))
    if kind == "meta":
        return ("meta", draw(st.sampled_from(META_KEYS)), draw(json_values))
    if kind == "meta_delete":
        return ("meta_delete", draw(st.sampled_from(META_KEYS)))
    if kind == "meta_text":
        return ("meta_text", draw(st.sampled_from(META_KEYS)), draw(st.sampled_from(NUMBER_TEXTS)))
    if kind == "nest":
        depth = draw(st.sampled_from((5, 30, 33, 100, 900, 5000, 200_000)))
        return ("meta_text", draw(st.sampled_from(("summary", "rig", "n_rows"))),
                "[" * depth + "]" * depth)
    if kind == "event":
        return ("event", draw(st.integers(0, 2)), draw(st.sampled_from(("name", "t_s", "detail"))),
                draw(json_values))
    return ("special", draw(st.sampled_from(FILES)), draw(st.sampled_from(SPECIAL)))


bases = st.sampled_from(("final", "open"))


# ---- applying a mutation -------------------------------------------------------------------------


def _special(path: Path, kind: str, tmp: Path) -> None:
    path.unlink()
    if kind.startswith("/dev/"):
        path.symlink_to(kind)
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "directory":
        path.mkdir()
    elif kind == "socket":
        s = socket.socket(socket.AF_UNIX)
        try:
            s.bind(str(path))
        except OSError:                          # a path too long for AF_UNIX: a FIFO instead
            os.mkfifo(path)
        finally:
            s.close()
    elif kind == "dangling":
        path.symlink_to(tmp / "nowhere")
    else:                                        # a loop of two links
        other = path.with_name(path.name + ".loop")
        other.symlink_to(path)
        path.symlink_to(other)


def apply(mutation: tuple, base: Path, work: Path) -> Path:
    """A copy of ``base`` under ``work`` (replaced) with ``mutation`` applied; returns the copy."""
    if work.exists() or work.is_symlink():
        shutil.rmtree(work, ignore_errors=True)
    shutil.copytree(base, work)
    kind = mutation[0]
    if kind in ("flip", "truncate", "insert"):
        path = work / mutation[1]
        data = bytearray(path.read_bytes())
        if kind == "flip":
            lo, hi = 0, len(data)
            if mutation[2] != "any":
                spans = message_spans(bytes(base.joinpath(FILES[0]).read_bytes()))
                lo, hi = _region(spans, mutation[2], mutation[3][0][0])
            for off, xor in mutation[3]:
                if hi > lo:
                    data[lo + off % (hi - lo)] ^= xor
        elif kind == "truncate":
            del data[mutation[2] % (len(data) + 1):]
        else:
            at = mutation[2] % (len(data) + 1)
            data[at:at] = mutation[3]
        path.write_bytes(bytes(data))
        return work
    if kind == "special":
        _special(work / mutation[1], mutation[2], work.parent)
        return work
    meta_path = work / "meta.json"
    meta = json.loads(meta_path.read_text())
    if kind == "meta":
        meta[mutation[1]] = mutation[2]
        meta_path.write_text(json.dumps(meta))
    elif kind == "meta_delete":
        meta.pop(mutation[1], None)
        meta_path.write_text(json.dumps(meta))
    elif kind == "meta_text":
        meta[mutation[1]] = "@@RAW@@"
        meta_path.write_text(json.dumps(meta).replace('"@@RAW@@"', mutation[2]))
    elif kind == "event":
        _, index, key, value = mutation
        if meta.get("finalised"):
            meta["events"][index % len(meta["events"])][key] = value
            meta_path.write_text(json.dumps(meta))
        else:
            ev_path = work / "events.jsonl"
            lines = ev_path.read_text().splitlines()
            obj = json.loads(lines[index % len(lines)])
            obj[key] = value
            lines[index % len(lines)] = json.dumps(obj)
            ev_path.write_text("\n".join(lines) + "\n")
    return work


def _region(spans, region: str, pick: int) -> tuple[int, int]:
    if region == "schema":
        return spans[0][0], spans[0][2]
    batches = spans[1:]
    start, body, end = batches[pick % len(batches)]
    return (start, body) if region == "batch_meta" else (body, end)


# ---- the promises --------------------------------------------------------------------------------


def check_run(run: Run) -> None:
    """What a loaded run must be, whatever its files held: columns of the spec's dtypes and one
    length, no more rows than were recorded, events as objects with a name and a time."""
    assert isinstance(run, Run)
    spec = run.meta["columns"]
    assert list(run.columns) == list(spec)
    lengths = {len(a) for a in run.columns.values()}
    assert len(lengths) == 1 and lengths.pop() <= N_ROWS
    for name, arr in run.columns.items():
        assert isinstance(arr, np.ndarray) and arr.dtype == np.dtype(spec[name]) and arr.ndim == 1
    assert isinstance(run.meta["exit_status"], str) and isinstance(run.meta["truncated"], bool)
    for ev in run.events:
        assert isinstance(ev, dict) and isinstance(ev["name"], str)
        assert ev["t_s"] is None or isinstance(ev["t_s"], (int, float))


def check_load(mutation: tuple, base_name: str, bases_: dict[str, Path], work: Path) -> str:
    """Load the mutated recording; assert the promise; return the outcome ("run" or
    "RecordingError")."""
    base = bases_[base_name]
    path = apply(mutation, base, work)
    run = None
    try:
        with hang_guard():
            run = load(path)
    except RecordingError as exc:
        msg = str(exc)
        assert "\n" not in msg and 0 < len(msg) <= 600, msg
        outcome = "RecordingError"
    else:
        check_run(run)
        outcome = "run"
    _expectations(mutation, base_name, base, outcome, run)
    return outcome


def _expectations(mutation, base_name, base, outcome, run) -> None:
    """The outcomes known independently for some mutations."""
    kind = mutation[0]
    if kind == "special" and (mutation[1] != "events.jsonl" or base_name == "open"):
        assert outcome == "RecordingError", mutation    # every file that is read must be regular
    if kind == "special" and mutation[1] == "events.jsonl" and base_name == "final":
        assert outcome == "run"                         # a finalised run reads meta.json's events
    if kind == "flip" and mutation[1] == FILES[0] and mutation[2] == "body":
        # data is data: every row still there
        assert outcome == "run" and run.n_rows == N_ROWS, mutation
    if kind == "truncate" and mutation[1] == FILES[0]:
        data = (base / FILES[0]).read_bytes()
        k = mutation[2] % (len(data) + 1)
        spans = message_spans(data)
        if k < spans[0][2]:
            assert outcome == "RecordingError"
        else:
            whole = sum(1 for s in spans[1:] if s[2] <= k) * BATCH
            assert outcome == "run" and run.n_rows == min(whole, N_ROWS)
            assert run.meta["truncated"] == (k < len(data))
    if kind == "meta_text" and mutation[2].startswith("[" * 40):
        assert outcome == "RecordingError"                     # nested deeper than the bound


def check_view(mutation: tuple, base: Path, work: Path, capsys) -> int:
    """``labrig view RUN --save FILE`` of the mutated recording: exit 0, or 2 with one line."""
    from labrig.cli import main

    path = apply(mutation, base, work)
    rrd = work.parent / "replay.rrd"
    capsys.readouterr()
    with hang_guard():
        code = main(["view", str(path), "--save", str(rrd)])
    err = capsys.readouterr().err
    assert code in (0, 2), (code, err)
    assert "Traceback" not in err and "internal error" not in err
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and len(lines[0]) <= 700, err
    return code
