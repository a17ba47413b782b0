"""Recordings as hostile input: flipped bytes in the Arrow metadata, malformed meta.json fields,
deep nesting, huge numbers, links to devices, FIFOs, files without end. Each is a run or one
RecordingError line (``labrig view``: exit 2), never a hang, exit 1 or a traceback.

The exhaustive and named cases are here; the fuzz harness (tests/fuzz_recordings.py) runs a
small deterministic hypothesis budget here and a large one from benchmarks/fuzz_records.py.
"""

from __future__ import annotations

import json
import os
import threading

import pytest
from hypothesis import HealthCheck, given, settings

from labrig.record import RecordingError, arrow_reader, load

import fuzz_recordings as fz

SUITE = settings(max_examples=60, derandomize=True, database=None, deadline=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    return fz.make_bases(tmp_path_factory.mktemp("fuzz-bases"))


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz-work") / "run"


@pytest.fixture(scope="module")
def slew_run(tmp_path_factory):
    """A real recording of a short virtual slew (the rig snapshot labrig view needs)."""
    from labrig.cli import main

    root = tmp_path_factory.mktemp("slew-runs")
    assert main(["slew", "--rig", "steel-beam", "--virtual", "--duration", "0.2",
                 "--record", str(root), "--json"]) == 0
    (run,) = [p for p in root.iterdir() if p.is_dir()]
    return run


def _load_error(path) -> str:
    with fz.hang_guard():
        with pytest.raises(RecordingError) as info:
            load(path)
    msg = str(info.value)
    assert "\n" not in msg and len(msg) <= 600
    return msg


# ---- hypothesis: any mutation --------------------------------------------------------------------


@SUITE
@given(mutation=fz.mutations(), base=fz.bases)
def test_a_hostile_recording_loads_as_a_valid_run_or_one_recording_error(
    mutation, base, bases, work
):
    fz.check_load(mutation, base, bases, work)


@settings(SUITE, max_examples=15)
@given(mutation=fz.mutations())
def test_labrig_view_of_a_hostile_recording_exits_0_or_2_in_one_line(
    mutation, slew_run, work, capsys
):
    fz.check_view(mutation, slew_run, work, capsys)


# ---- every byte of the Arrow metadata, flipped ---------------------------------------------------


@pytest.mark.parametrize("message", ["schema", "first batch", "last batch"])
def test_every_byte_of_the_arrow_metadata_flipped_is_a_run_or_one_error(bases, work, message):
    base = bases["final"]
    data = (base / "samples.arrows").read_bytes()
    spans = fz.message_spans(data)
    start, body, _ = {"schema": spans[0], "first batch": spans[1], "last batch": spans[-1]}[message]
    outcomes = {"run": 0, "RecordingError": 0}
    for off in range(start, body):
        for xor in (0x01, 0x80, 0xFF):
            mutation = ("flip", "samples.arrows", "any", [(off, xor)])
            outcomes[fz.check_load(mutation, "final", bases, work)] += 1
    assert outcomes["RecordingError"] > 0 and sum(outcomes.values()) == 3 * (body - start)


def test_a_record_batch_claiming_more_rows_than_its_buffers_hold_is_refused(bases, work):
    # The row count of the first batch (RecordBatch.length, an int64) set to 2**40: pyarrow would
    # be asked to read a terabyte from a 3-KB body. Found by its position: the int64 equal to 50.
    path = fz.apply(("insert", "events.jsonl", 0, b""), bases["final"], work)   # a plain copy
    data = bytearray((path / "samples.arrows").read_bytes())
    start, body, _ = fz.message_spans(bytes(data))[1]
    at = bytes(data[start:body]).find((fz.BATCH).to_bytes(8, "little"))
    assert at > 0
    data[start + at:start + at + 8] = (1 << 40).to_bytes(8, "little")
    (path / "samples.arrows").write_bytes(bytes(data))
    assert "corrupt record batch at byte" in _load_error(path)


# ---- meta.json fields ----------------------------------------------------------------------------


BAD_FIELDS = [
    ("n_rows", "300", "'n_rows' must be a row count"),
    ("n_rows", -1, "'n_rows' must be a row count"),
    ("n_rows", True, "'n_rows' must be a row count"),
    ("finalised", "yes", "'finalised' must be true or false"),
    ("events", {"name": "safe"}, "'events' must be a list"),
    ("events", [["safe", 0.3]], "event 0: expected a JSON object"),
    ("events", [{"name": 7, "t_s": 0}], "event 0: 'name' must be a string"),
    ("events", [{"name": "safe", "t_s": "0.3"}], "event 0: 't_s' must be a number"),
    ("columns", [], "'columns' must map 1 to 1024 column names"),
    ("columns", {"t_s": "float128"}, "'columns' must map"),
    ("columns", {"x" * 300: "float64"}, "'columns' must map"),
    ("exit_code", "2", "'exit_code' must be an integer"),
    ("exit_status", ["ok"], "'exit_status' must be a string"),
    ("summary", [1, 2], "'summary' must be an object"),
    ("rig", "steel-beam", "'rig' must be an object"),
    ("time_column", ["t_s"], "'time_column' must name one of the columns"),
    ("time_column", "nope", "'time_column' must name one of the columns"),
]


@pytest.mark.parametrize("key,value,needle", BAD_FIELDS,
                         ids=[f"{k}={v!r}"[:40] for k, v, _ in BAD_FIELDS])
def test_a_meta_field_of_the_wrong_type_is_one_error_naming_it(bases, work, key, value, needle):
    path = fz.apply(("meta", key, value), bases["final"], work)
    assert needle in _load_error(path)


def test_a_missing_key_is_an_error_or_its_default(bases, work):
    final = bases["final"]
    assert "'columns' must map" in _load_error(fz.apply(("meta_delete", "columns"), final, work))
    no_events = fz.apply(("meta_delete", "events"), final, work)
    assert "'events' must be a list" in _load_error(no_events)
    run = load(fz.apply(("meta_delete", "n_rows"), final, work))       # optional: no row check
    assert run.n_rows == fz.N_ROWS and not run.meta["truncated"]
    run = load(fz.apply(("meta_delete", "finalised"), final, work))    # then read as never closed
    assert run.meta["exit_status"] == "incomplete"
    assert [e["name"] for e in run.events] == ["armed", "safe"]


@pytest.mark.parametrize("text,needle", [
    ("1" + "0" * 5000, "not valid JSON"),              # more digits than Python converts
    ("1e999", "'n_rows' must be a row count (an integer >= 0), got inf"),
    ("NaN", "'n_rows' must be a row count (an integer >= 0), got nan"),
    ("[" * 200_000 + "]" * 200_000, "JSON nested too deeply"),     # past Python's recursion limit
    ("[" * 40 + "]" * 40, "JSON nested deeper than 32 levels"),    # within it, past labrig's bound
])
def test_huge_numbers_and_deep_nesting_in_meta_json_are_one_error(bases, work, text, needle):
    path = fz.apply(("meta_text", "n_rows", text), bases["final"], work)
    assert needle in _load_error(path)


def test_a_huge_row_count_is_a_truncated_run_not_an_error(bases, work):
    run = load(fz.apply(("meta_text", "n_rows", "9" * 400), bases["final"], work))
    assert run.n_rows == fz.N_ROWS and run.meta["truncated"]


def test_meta_json_that_is_not_utf8_or_not_an_object(bases, work):
    path = fz.apply(("meta", "x", 1), bases["final"], work)
    (path / "meta.json").write_bytes(b'{"columns": "\xff"}')
    assert "meta.json: not UTF-8 text (byte 13)" in _load_error(path)
    (path / "meta.json").write_text("[1, 2]")
    assert "expected a JSON object, got list" in _load_error(path)


def test_a_bad_event_line_of_a_run_never_closed_is_one_error(bases, work):
    path = fz.apply(("event", 0, "t_s", "soon"), bases["open"], work)
    assert "events.jsonl: line 1: 't_s' must be a number, got 'soon'" in _load_error(path)


def test_an_event_time_that_was_not_a_number_is_written_null_and_read_back(tmp_path):
    from labrig.record import Recorder

    rec = Recorder(tmp_path / "run", fz.COLUMNS, reserve_bytes=0)
    rec.event("odd", float("nan"), value=float("inf"))
    rec.close(summary={"settling_time_s": float("nan")})
    text = (tmp_path / "run" / "meta.json").read_text()
    assert "NaN" not in text and "Infinity" not in text      # strict JSON on disk
    run = load(tmp_path / "run")
    assert run.events[0]["t_s"] is None and run.events[0]["value"] is None
    assert run.meta["summary"] == {"settling_time_s": None}


# ---- special files and files without end ---------------------------------------------------------


@pytest.mark.parametrize("file", fz.FILES)
@pytest.mark.parametrize("kind,needle", [
    ("/dev/zero", "a character device, not a regular file"),
    ("/dev/urandom", "a character device, not a regular file"),
    ("/dev/null", "a character device, not a regular file"),
    ("fifo", "a FIFO, not a regular file"),
    ("directory", "a directory, not a regular file"),
    ("socket", "not a regular file"),
    ("dangling", "missing"),
    ("loop", "cannot read"),
])
def test_a_file_that_is_a_device_fifo_or_link_is_one_error_without_reading(
    bases, work, file, kind, needle
):
    # a finalised run never reads events.jsonl
    base = "open" if file == "events.jsonl" else "final"
    path = fz.apply(("special", file, kind), bases[base], work)
    msg = _load_error(path)
    assert file in msg and needle in msg, msg
    # and nothing waited on the FIFO: its writer side was never needed (the guard would have fired)


def test_a_file_past_the_bound_is_refused_and_not_read_to_its_end(bases, work, monkeypatch):
    path = fz.apply(("insert", "events.jsonl", 0, b""), bases["final"], work)
    size = (path / "samples.arrows").stat().st_size
    monkeypatch.setattr(arrow_reader, "MAX_SAMPLES_BYTES", size - 1)
    assert f"larger than {size - 1} bytes" in _load_error(path)
    monkeypatch.setattr(arrow_reader, "MAX_SAMPLES_BYTES", size)
    assert load(path).n_rows == fz.N_ROWS


def test_a_samples_file_that_keeps_growing_is_refused_at_the_bound(bases, work, monkeypatch):
    # Another process appends to samples.arrows for as long as the load runs: it must end, at the
    # bound, with one error (or refuse the bytes after the end of stream) — never read on forever.
    path = fz.apply(("insert", "events.jsonl", 0, b""), bases["final"], work)
    monkeypatch.setattr(arrow_reader, "MAX_SAMPLES_BYTES", 4 << 20)
    stop = threading.Event()
    chunk = os.urandom(64 << 10)

    def grow():
        with open(path / "samples.arrows", "ab") as f:
            while not stop.is_set():
                f.write(chunk)
                f.flush()

    writer = threading.Thread(target=grow, daemon=True)
    writer.start()
    try:
        while (path / "samples.arrows").stat().st_size < 1 << 20:
            pass
        msg = _load_error(path)
    finally:
        stop.set()
        writer.join()
    assert "larger than" in msg or "unexpected bytes after end of stream" in msg


# ---- labrig view: exit 2, one line ---------------------------------------------------------------


@pytest.mark.parametrize("mutation,needle", [
    (("special", "samples.arrows", "/dev/zero"), "a character device, not a regular file"),
    (("special", "samples.arrows", "fifo"), "a FIFO, not a regular file"),
    (("meta_text", "n_rows", "[" * 100_000 + "]" * 100_000), "JSON nested too deeply"),
    (("meta", "slew", {"rate_hz": "1000"}), "'slew.rate_hz' must be a rate in Hz"),
    (("meta", "slew", {"rate_hz": 0}), "'slew.rate_hz' must be a rate in Hz"),
    (("meta", "slew", [1]), "'slew' must be an object"),
    (("meta", "gains", {"torque_shaping": "yes"}), "'gains.torque_shaping' must be true or false"),
    (("meta", "rig", {}), "the recording has no rig snapshot"),
    (("meta", "rig", {"name": "x"}), "meta.json: rig"),
    (("meta", "columns", {"t_s": "float64"}), "do not match meta.json"),
    (("flip", "samples.arrows", "schema", [(40, 0xFF)]), "samples.arrows"),
])
def test_labrig_view_of_a_bad_recording_is_exit_2_and_one_line(
    slew_run, work, capsys, mutation, needle
):
    assert fz.check_view(mutation, slew_run, work, capsys) == 2
    path = fz.apply(mutation, slew_run, work)
    from labrig.cli import main

    capsys.readouterr()
    main(["view", str(path), "--save", str(work.parent / "x.rrd")])
    assert needle in capsys.readouterr().err


def test_labrig_view_of_a_recording_without_a_column_the_layout_needs(slew_run, work, capsys):
    from labrig.cli import main

    path = fz.apply(("meta", "x", 1), slew_run, work)
    meta = json.loads((path / "meta.json").read_text())
    # Drop command_v from the spec and from the stream: a consistent recording without the column.
    import pyarrow as pa

    table = pa.ipc.open_stream(pa.py_buffer((path / "samples.arrows").read_bytes())).read_all()
    table = table.drop_columns(["command_v"])
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as w:
        w.write_table(table)
    (path / "samples.arrows").write_bytes(sink.getvalue().to_pybytes())
    del meta["columns"]["command_v"]
    (path / "meta.json").write_text(json.dumps(meta))
    capsys.readouterr()
    assert main(["view", str(path), "--save", str(work.parent / "x.rrd")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "has no column command_v" in err
    assert not (work.parent / "x.rrd").exists()         # refused before anything was written


def test_labrig_view_of_the_good_recording_is_exit_0(slew_run, work, capsys):
    assert fz.check_view(("meta", "x", 1), slew_run, work, capsys) == 0


def test_a_recording_path_that_is_not_a_directory(tmp_path):
    (tmp_path / "f").write_text("x")
    assert "no such run directory" in _load_error(tmp_path / "f")
    assert "no such run directory" in _load_error("/dev/zero")
