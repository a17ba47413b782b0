"""Tests for labrig.record: round trip, crash tolerance (torn tails, real SIGKILL), errors."""

from __future__ import annotations

import datetime as dt
import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from labrig.record import Recorder, RecordingError, Run, load, new_run_dir

REPO_ROOT = Path(__file__).resolve().parents[1]

COLUMNS = {"t_s": "float64", "seq": "uint32", "k": "int64", "armed": "bool", "theta_rad": "float64"}


def row(i: int) -> dict[str, float]:
    return {"t_s": i / 1000.0, "seq": i, "k": -3 * i, "armed": i % 3 == 0, "theta_rad": 0.25 * i}


def record(run_dir: Path, n: int, **kwargs) -> Recorder:
    rec = Recorder(run_dir, COLUMNS, {"rig": {"name": "test"}}, **kwargs)
    for i in range(n):
        rec.append(row(i))
    return rec


def assert_rows(run: Run, n: int) -> None:
    i = np.arange(n)
    assert run.n_rows == n
    np.testing.assert_array_equal(run["t_s"], i / 1000.0)
    np.testing.assert_array_equal(run["seq"], i.astype(np.uint32))
    np.testing.assert_array_equal(run["k"], -3 * i)
    np.testing.assert_array_equal(run["armed"], i % 3 == 0)
    np.testing.assert_array_equal(run["theta_rad"], 0.25 * i)


def batch_offsets(path: Path) -> list[int]:
    """Byte offset at the end of the schema and of each record batch."""
    buf = pa.py_buffer(path.read_bytes())
    src = pa.BufferReader(buf)
    reader = pa.ipc.open_stream(src)
    offsets = [src.tell()]
    for _ in reader:
        offsets.append(src.tell())
    return offsets


@dataclass
class Gains:
    K: np.ndarray
    schedule: str


# ----------------------------------------------------------------------------- round trip


@pytest.mark.parametrize("background", [False, True])
def test_round_trip_columns_meta_events(tmp_path: Path, background: bool) -> None:
    run_dir = tmp_path / "run"
    meta = {
        "rig": {"name": "solar-panel", "beam": {"length_m": 1.2}},
        "calibration": {"c_p": np.float64(0.5), "source": Path("/cal/x.yaml")},
        "gains": Gains(K=np.array([[1.0, 2.0]]), schedule="fixed"),
    }
    with Recorder(run_dir, COLUMNS, meta, background=background) as rec:
        for i in range(1234):
            rec.append(row(i))
            if i == 500:
                rec.event("warning", i / 1000.0, what="near limit", volts=np.float32(9.5))
        rec.event("interlock", 1.2, switch="limit_left")
        rec.close("interlock", 3, {"max_theta_rad": 1.0, "rms": np.float64(0.1)})

    run = load(run_dir)
    assert_rows(run, 1234)
    m = run.meta
    assert m["exit_status"] == "interlock" and m["exit_code"] == 3
    assert m["finalised"] is True and m["truncated"] is False
    assert m["summary"] == {"max_theta_rad": 1.0, "rms": 0.1}
    assert m["rig"]["beam"]["length_m"] == 1.2
    assert m["calibration"] == {"c_p": 0.5, "source": "/cal/x.yaml"}
    assert m["gains"] == {"K": [[1.0, 2.0]], "schedule": "fixed"}
    assert m["columns"] == COLUMNS and m["n_rows"] == 1234
    assert m["software_version"] == __import__("labrig").__version__
    for key in ("start_time", "stop_time"):
        assert dt.datetime.fromisoformat(m[key]).utcoffset() == dt.timedelta(0)
    assert m["host"]
    assert [e["name"] for e in run.events] == ["warning", "interlock"]
    assert run.events[0]["volts"] == 9.5 and run.events[1]["switch"] == "limit_left"
    assert run.events == m["events"]
    # events.jsonl holds the same records, line by line.
    lines = (run_dir / "events.jsonl").read_text().splitlines()
    assert [json.loads(x) for x in lines] == run.events
    # No temp files left by the atomic meta writes.
    names = sorted(p.name for p in run_dir.iterdir())
    assert names == ["events.jsonl", "meta.json", "samples.arrows"]
    # Dtypes survive; arrays are ordinary writable numpy arrays.
    assert {k: v.dtype.name for k, v in run.columns.items()} == COLUMNS
    run["t_s"][0] = -1.0


def test_file_is_a_plain_arrow_stream_batched_by_time(tmp_path: Path) -> None:
    rec = record(tmp_path / "r", 1000, flush_every_s=0.1, flush_every_rows=10_000)
    rec.close()
    table = pa.ipc.open_stream((tmp_path / "r" / "samples.arrows").read_bytes()).read_all()
    sizes = [b.num_rows for b in table.to_batches()]
    # A batch is written once it spans 0.1 s of t_s: 101 rows at 1 kHz (102 where the float
    # difference of i/1000 values rounds just below 0.1).
    assert set(sizes[:-1]) <= {101, 102} and sum(sizes) == 1000 and len(sizes) >= 9
    assert table.column("t_s").to_pylist() == [i / 1000.0 for i in range(1000)]


def test_batches_are_byte_for_byte_what_pyarrow_serialises(tmp_path: Path) -> None:
    """The recorder's own record-batch messages (labrig.record.arrow_writer.BatchEncoder) against
    pyarrow's RecordBatch.serialize, for every column type, mixed orders, any row count."""
    from labrig.record.arrow_writer import BatchEncoder

    rng = np.random.default_rng(7)
    names = ["a", "flag", "n", "u", "b", "flag2", "c"]
    dtypes = [np.dtype(d)
              for d in ("float64", "bool", "int64", "uint32", "float64", "bool", "uint32")]
    schema = pa.schema([(n, pa.from_numpy_dtype(d)) for n, d in zip(names, dtypes)])
    enc = BatchEncoder(schema, dtypes)
    assert enc.ok
    bufs = [np.empty(1100, dtype=d) for d in dtypes]
    enc.bind(bufs)
    for n in [*range(1, 70), 101, 102, 255, 256, 257, 1024, 1100]:
        for b, d in zip(bufs, dtypes):
            if d == np.dtype(bool):
                b[:] = rng.random(b.size) < 0.3
            elif d.kind == "f":
                b[:] = rng.standard_normal(b.size) * 1e3
            else:
                info = np.iinfo(d)
                b[:] = rng.integers(info.min, info.max, b.size, dtype=d, endpoint=True)
        want = pa.RecordBatch.from_arrays([pa.array(b[:n]) for b in bufs],
                                          schema=schema).serialize()
        assert bytes(enc.encode(n)) == want.to_pybytes(), n


def test_max_ahead_bounds_the_batches_the_writer_has_not_written_and_none_never_waits(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A writer held at its first batch: without max_ahead (a real-time loop's recorder) the
    appends go on, every batch queued; with max_ahead=2 (a virtual-time loop's) the third batch's
    append waits until the writer has written one; every row lands either way."""
    import threading

    from wait_helpers import eventually

    gate = threading.Event()
    real_write = Recorder._write_batch

    def held(self, batch):
        gate.wait(10)
        real_write(self, batch)

    monkeypatch.setattr(Recorder, "_write_batch", held)
    free = Recorder(tmp_path / "free", COLUMNS, background=True, flush_every_rows=1)
    for i in range(6):                                  # a batch each: none written yet
        free.append(row(i))
    assert free.durable_t_s is None
    bound = Recorder(tmp_path / "bound", COLUMNS, background=True, flush_every_rows=1,
                     max_ahead=2)
    done: list[int] = []

    def feed() -> None:
        for i in range(6):
            bound.append(row(i))
            done.append(i)

    feeder = threading.Thread(target=feed)
    feeder.start()
    try:
        assert eventually(lambda: done == [0, 1])
        time.sleep(0.2)                                 # the third waits for a slot
        assert done == [0, 1] and bound.durable_t_s is None
    finally:
        gate.set()
        feeder.join(10)
    assert done == list(range(6))
    free.close()
    bound.close()
    assert_rows(load(tmp_path / "free"), 6)
    assert_rows(load(tmp_path / "bound"), 6)
    for bad in (0, -1, True, 1.5, "2"):
        with pytest.raises(ValueError, match="max_ahead"):
            Recorder(tmp_path / f"bad{bad}", COLUMNS, max_ahead=bad)


def test_the_writer_thread_only_writes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With background=True the rows are encoded in the appending thread; the writer thread does
    no Arrow work (it only writes and fsyncs), and the stream is the same as pyarrow's."""
    import threading

    rec = Recorder(tmp_path / "r", COLUMNS, {"rig": {"name": "test"}}, background=True,
                   flush_every_rows=64)
    from labrig.record.arrow_writer import BatchEncoder

    calls: list[str] = []
    real_array, real_message = pa.array, BatchEncoder.pyarrow_message
    monkeypatch.setattr(pa, "array", lambda *a, **k: calls.append(threading.current_thread().name)
                        or real_array(*a, **k))
    monkeypatch.setattr(BatchEncoder, "pyarrow_message", staticmethod(
        lambda *a: calls.append(threading.current_thread().name) or real_message(*a)))
    appending = []
    real_write = os.write

    def write(fd, data):
        appending.append(threading.current_thread().name)
        return real_write(fd, data)

    monkeypatch.setattr(os, "write", write)
    for i in range(1000):
        rec.append(row(i))
    rec.close()
    monkeypatch.undo()
    assert calls == []                                   # no pyarrow encoding at all
    assert any(name.startswith("labrig-recorder") for name in appending)
    assert_rows(load(tmp_path / "r"), 1000)
    table = pa.ipc.open_stream((tmp_path / "r" / "samples.arrows").read_bytes()).read_all()
    assert table.column("theta_rad").to_pylist() == [0.25 * i for i in range(1000)]


def test_falls_back_to_pyarrow_when_the_encoder_is_off(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from labrig.record.arrow_writer import BatchEncoder

    monkeypatch.setattr(BatchEncoder, "_self_check", lambda self: False)
    rec = record(tmp_path / "r", 300, flush_every_rows=100, background=True)
    assert not rec._encoder.ok
    rec.close()
    assert_rows(load(tmp_path / "r"), 300)


def test_flush_every_rows_and_explicit_flush(tmp_path: Path) -> None:
    rec = record(tmp_path / "r", 25, flush_every_rows=10, flush_every_s=1e9)
    assert rec.durable_t_s == 0.019
    rec.flush()
    assert rec.durable_t_s == 0.024
    # While still open, a copy of the directory is what a crash would leave behind.
    snapshot = tmp_path / "snap"
    shutil.copytree(tmp_path / "r", snapshot)
    rec.close()
    run = load(snapshot)
    assert_rows(run, 25)
    assert run.meta["exit_status"] == "incomplete" and run.meta["truncated"] is False


@pytest.mark.parametrize("background", [False, True])
def test_events_survive_without_close(tmp_path: Path, background: bool) -> None:
    rec = record(
        tmp_path / "r", 150, background=background, flush_every_rows=1000, flush_every_s=10.0
    )
    rec.event("interlock", 0.149, source="overspeed", omega_rad_s=12.5)
    rec.flush()  # background: wait for the writer thread; foreground: no-op
    snapshot = tmp_path / "snap"
    shutil.copytree(tmp_path / "r", snapshot)
    rec.close()
    run = load(snapshot)
    assert run.meta["exit_status"] == "incomplete"
    assert [e["name"] for e in run.events] == ["interlock"]
    assert run.meta["events"] == run.events
    assert run.events[0]["omega_rad_s"] == 12.5
    # The event flushed the samples leading up to it.
    assert_rows(run, 150)


def test_empty_run(tmp_path: Path) -> None:
    Recorder(tmp_path / "r", COLUMNS, {}).close()
    run = load(tmp_path / "r")
    assert run.n_rows == 0 and run.meta["exit_status"] == "ok" and run.meta["truncated"] is False
    assert {k: v.dtype.name for k, v in run.columns.items()} == COLUMNS


def test_context_manager_records_exception(tmp_path: Path) -> None:
    with pytest.raises(ZeroDivisionError):
        with record(tmp_path / "r", 10):
            _ = 1 / 0
    meta = load(tmp_path / "r").meta
    assert meta["exit_status"] == "exception" and meta["exit_code"] == 1
    assert meta["exception"].startswith("ZeroDivisionError")

    with pytest.raises(KeyboardInterrupt):
        with record(tmp_path / "k", 10, background=True):
            raise KeyboardInterrupt
    meta = load(tmp_path / "k").meta
    assert (meta["exit_status"], meta["exit_code"]) == ("interrupted", 130)


def test_close_is_idempotent_and_final(tmp_path: Path) -> None:
    rec = record(tmp_path / "r", 3)
    rec.close("ok", 0)
    rec.close("other", 9)
    assert load(tmp_path / "r").meta["exit_status"] == "ok"
    with pytest.raises(RecordingError, match="append after close"):
        rec.append(row(3))


def test_to_pandas(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    record(tmp_path / "r", 5).close()
    run = load(tmp_path / "r")
    if importlib.util.find_spec("pandas") is not None:
        df = run.to_pandas()
        assert list(df.columns) == list(COLUMNS) and len(df) == 5
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(ImportError, match="needs pandas"):
        run.to_pandas()


# ----------------------------------------------------------------------------- writer misuse


def test_bad_rows_and_specs(tmp_path: Path) -> None:
    rec = record(tmp_path / "r", 2)
    bad = row(2)
    del bad["k"]
    with pytest.raises(RecordingError, match="row 2: missing k"):
        rec.append(bad)
    with pytest.raises(RecordingError, match="unknown extra"):
        rec.append({**row(2), "extra": 1.0})
    with pytest.raises(RecordingError, match="row 2"):
        rec.append({**row(2), "seq": "not a number"})
    rec.append(row(2))  # rejected rows leave no trace
    rec.close()
    assert_rows(load(tmp_path / "r"), 3)

    with pytest.raises(RecordingError, match="unsupported dtype complex128"):
        Recorder(tmp_path / "a", {"t_s": "float64", "z": complex}, {})
    with pytest.raises(RecordingError, match="time column 't_s'"):
        Recorder(tmp_path / "b", {"time": "float64"}, {})
    with pytest.raises(RecordingError, match="reserved.*exit_status"):
        Recorder(tmp_path / "c", COLUMNS, {"exit_status": "ok"})
    with pytest.raises(RecordingError, match="not JSON-serialisable"):
        Recorder(tmp_path / "d", COLUMNS, {"rig": object()})
    with pytest.raises(RecordingError, match="already holds a recording"):
        Recorder(tmp_path / "r", COLUMNS, {})
    # Other dtype spellings are accepted and normalised.
    spellings = {"t_s": pa.float64(), "n": np.int64, "f": bool, "u": np.dtype("uint32")}
    rec = Recorder(tmp_path / "e", spellings, {})
    assert rec.columns == {"t_s": "float64", "n": "int64", "f": "bool", "u": "uint32"}
    rec.close()


# ----------------------------------------------------------------------------- crash tolerance


def test_torn_tail_keeps_complete_batches(tmp_path: Path) -> None:
    run_dir = tmp_path / "r"
    record(run_dir, 1000, flush_every_rows=100).close()
    samples = run_dir / "samples.arrows"
    pristine = samples.read_bytes()
    offsets = batch_offsets(samples)
    assert len(offsets) == 11 and offsets[-1] == len(pristine) - 8  # schema, 10 batches, EOS

    last_batch_start = offsets[-2]
    cases = {
        len(pristine) - 3: 1000,  # inside the end-of-stream marker
        len(pristine) - 8: 1000,  # exactly at a batch boundary, EOS gone
        len(pristine) - 20: 900,  # inside the last batch's body
        last_batch_start + 5: 900,  # inside the last batch's framing
        last_batch_start + 40: 900,  # inside the last batch's metadata
        offsets[3] + 100: 300,
    }
    for size, expected_rows in cases.items():
        samples.write_bytes(pristine[:size])
        run = load(run_dir)
        assert run.meta["truncated"] is True, size
        assert_rows(run, expected_rows)

    # Zero fill after the last complete batch (what a crash can leave on some filesystems).
    samples.write_bytes(pristine[: offsets[5]] + bytes(300))
    run = load(run_dir)
    assert run.meta["truncated"] is True
    assert_rows(run, 500)


def test_torn_events_line_is_dropped(tmp_path: Path) -> None:
    rec = record(tmp_path / "r", 10)
    rec.event("a", 0.001)
    rec.event("b", 0.002)
    snap = tmp_path / "snap"
    shutil.copytree(tmp_path / "r", snap)
    rec.close()
    events = snap / "events.jsonl"
    events.write_bytes(events.read_bytes()[:-7])
    run = load(snap)
    assert [e["name"] for e in run.events] == ["a"] and run.meta["truncated"] is True


KILL_CHILD = textwrap.dedent(
    """
    import sys, time
    from labrig.record import Recorder

    run_dir, background = sys.argv[1], sys.argv[2] == "1"
    cols = {"t_s": "float64", "seq": "uint32", "k": "int64", "armed": "bool",
            "theta_rad": "float64"}
    rec = Recorder(run_dir, cols, {"rig": {"name": "kill-test"}}, background=background)
    rec.event("armed", 0.0)
    for i in range(1500):  # simulated 1 kHz for 1.5 s
        t = i / 1000.0
        rec.append({"t_s": t, "seq": i, "k": -3 * i, "armed": i % 3 == 0, "theta_rad": 0.25 * i})
        if i % 10 == 9:
            # Reported only after the append returned: the parent's bound is conservative.
            print(repr(t), repr(rec.durable_t_s), flush=True)
            time.sleep(0.01)
    rec.close()
    print("done", flush=True)
    """
)


@pytest.mark.parametrize("background", [False, True])
def test_sigkill_mid_run(tmp_path: Path, background: bool) -> None:
    run_dir = tmp_path / "run"
    pythonpath = os.pathsep.join(filter(None, [str(REPO_ROOT), os.environ.get("PYTHONPATH")]))
    env = {**os.environ, "PYTHONPATH": pythonpath}
    proc = subprocess.Popen(
        [sys.executable, "-c", KILL_CHILD, str(run_dir), "1" if background else "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    last_t, last_durable = -1.0, None
    deadline = time.monotonic() + 20
    try:
        assert proc.stdout is not None
        while True:
            line = proc.stdout.readline()
            assert line, f"child ended early: {proc.stderr.read() if proc.stderr else ''}"
            assert line.strip() != "done", "child finished before it could be killed"
            t, durable = line.split()
            last_t, last_durable = float(t), (None if durable == "None" else float(durable))
            if last_t >= 0.4 or time.monotonic() > deadline:
                break
        assert proc.poll() is None, "child finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        # Lines written before the kill are still in the pipe; the latest is the tightest bound.
        for line in proc.stdout.read().splitlines():
            parts = line.split()
            if len(parts) == 2:
                last_t = float(parts[0])
                last_durable = None if parts[1] == "None" else float(parts[1])
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for stream in (proc.stdout, proc.stderr):
            if stream:
                stream.close()
    assert proc.returncode == -signal.SIGKILL
    assert last_t >= 0.4

    run = load(run_dir)
    t = run["t_s"]
    assert np.all(np.diff(t) > 0)
    assert_rows(run, len(t))  # contiguous from 0: nothing in the middle is missing
    assert run.meta["exit_status"] == "incomplete"
    assert [e["name"] for e in run.events] == ["armed"]
    if last_durable is not None:
        assert t[-1] >= last_durable
    if not background:
        # The contract: everything up to 0.25 s before the last reported sample survives.
        assert t[-1] >= last_t - 0.25
    else:
        # The writer thread adds its own lag; the child saw the thread fsync batches.
        assert last_durable is not None and last_durable > 0


# ----------------------------------------------------------------------------- errors


@pytest.fixture
def good_run(tmp_path: Path) -> Path:
    run_dir = tmp_path / "runs" / "x"
    record(run_dir, 300, flush_every_rows=100).close()
    return run_dir


def test_missing_files(good_run: Path) -> None:
    with pytest.raises(RecordingError, match=r"nope: no such run directory"):
        load(good_run.parent / "nope")
    (good_run / "samples.arrows").unlink()
    with pytest.raises(RecordingError, match=r"x[/\\]samples\.arrows: missing"):
        load(good_run)
    (good_run / "meta.json").unlink()
    with pytest.raises(RecordingError, match=r"x[/\\]meta\.json: missing"):
        load(good_run)


def test_missing_events_of_incomplete_run(tmp_path: Path) -> None:
    rec = record(tmp_path / "r", 5)
    snap = tmp_path / "snap"
    shutil.copytree(tmp_path / "r", snap)
    rec.close()
    (snap / "events.jsonl").unlink()
    with pytest.raises(RecordingError, match=r"events\.jsonl: missing"):
        load(snap)


def test_corrupt_files(good_run: Path) -> None:
    samples = good_run / "samples.arrows"
    pristine = samples.read_bytes()
    offsets = batch_offsets(samples)

    def expect(data: bytes, pattern: str) -> None:
        samples.write_bytes(data)
        with pytest.raises(RecordingError, match=pattern) as info:
            load(good_run)
        assert "\n" not in str(info.value)

    expect(b"this is a CSV file\n1,2,3\n", r"samples\.arrows: not an Arrow IPC stream")
    expect(b"", r"samples\.arrows: empty file")
    expect(pristine[:offsets[0] - 10], r"truncated inside the Arrow schema")
    broken = bytearray(pristine)
    broken[offsets[1]] = 0x00  # framing of the second batch
    expect(bytes(broken), rf"corrupt Arrow message framing at byte {offsets[1]}")
    expect(pristine + b"junk", r"unexpected bytes after end of stream")
    schema_again = pristine[: offsets[2]] + pristine[: offsets[0]] + pristine[offsets[2] :]
    expect(schema_again, rf"expected an Arrow record batch at byte {offsets[2]}")

    samples.write_bytes(pristine)
    meta_path = good_run / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta_path.write_text(json.dumps({**meta, "columns": {**meta["columns"], "extra": "float64"}}))
    mismatch = r"samples\.arrows: columns .* do not match meta\.json"
    with pytest.raises(RecordingError, match=mismatch):
        load(good_run)
    meta_path.write_text('{"format": "labrig-run/1", ')
    with pytest.raises(RecordingError, match=r"meta\.json: not valid JSON \(line 1"):
        load(good_run)
    meta_path.write_text("[1, 2]")
    with pytest.raises(RecordingError, match=r"meta\.json: expected a JSON object"):
        load(good_run)


def test_corrupt_events_line(tmp_path: Path) -> None:
    rec = record(tmp_path / "r", 5)
    rec.event("a", 0.0)
    snap = tmp_path / "snap"
    shutil.copytree(tmp_path / "r", snap)
    rec.close()
    events = snap / "events.jsonl"
    events.write_bytes(b"{not json}\n" + events.read_bytes())
    with pytest.raises(RecordingError, match=r"events\.jsonl: line 1: not valid JSON"):
        load(snap)


# ----------------------------------------------------------------------------- naming


def test_new_run_dir(tmp_path: Path) -> None:
    when = dt.datetime(2026, 12, 14, 5, 23, 37, tzinfo=dt.timezone.utc)
    a = new_run_dir(tmp_path / "runs", "Solar Panel", now=when)
    b = new_run_dir(tmp_path / "runs", "Solar Panel", now=when)
    assert a.name == "20261214-052337-solar-panel" and a.is_dir()
    assert b.name == "20261214-052337-solar-panel-2" and b.is_dir()
    local = dt.timezone(dt.timedelta(hours=-5))
    c = new_run_dir(tmp_path / "runs", "../evil/rig", now=when.astimezone(local))
    assert c.parent == tmp_path / "runs" and c.name == "20261214-052337-evil-rig"
    assert new_run_dir(tmp_path, "x").name.endswith("-x")


# ----------------------------------------------------------------------------- the recording root


def test_check_root_creates_a_usable_root_and_leaves_nothing_else(tmp_path: Path) -> None:
    from labrig.record import check_root

    root = tmp_path / "a" / "b" / "runs"
    assert check_root(root) == root and root.is_dir()
    assert list(root.iterdir()) == []                       # the probe directory is gone
    assert check_root(root) == root                          # an existing empty root is fine too
    assert new_run_dir(root, "x").parent == root


@pytest.mark.parametrize("case", ["file", "under_file", "proc_missing", "proc"])
def test_check_root_refuses_a_root_that_cannot_take_a_run_with_one_line(
    tmp_path: Path, case: str
) -> None:
    from labrig.record import check_root

    afile = tmp_path / "afile"
    afile.write_text("not a directory")
    root, why = {
        "file": (afile, "a file is in the way, not a directory"),
        "under_file": (afile / "sub" / "runs", f"a file is in the way ({afile}), not a directory"),
        "proc_missing": (Path("/proc/nope"), "cannot be created: No such file or directory"),
        "proc": (Path("/proc"), "not writable"),
    }[case]
    if str(root).startswith("/proc") and not sys.platform.startswith("linux"):
        pytest.skip("/proc is Linux's")
    with pytest.raises(RecordingError) as err:
        check_root(root, what="--record")
    msg = str(err.value)
    assert msg.startswith(f"--record {root}: ") and why in msg and "\n" not in msg
    assert afile.read_text() == "not a directory"            # what was in the way is untouched
    with pytest.raises(RecordingError):              # the run directory's maker says the same
        new_run_dir(root, "x")


def test_a_long_root_is_named_within_bounds(tmp_path: Path) -> None:
    from labrig.record import check_root

    afile = tmp_path / "afile"
    afile.write_text("")
    root = afile / ("x" * 5000)
    with pytest.raises(RecordingError) as err:
        check_root(root)
    msg = str(err.value)
    assert len(msg) < 400 and "a file is in the way" in msg
    assert msg.startswith(f"recording root {str(root)[:40]}")
