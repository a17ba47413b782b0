"""labrig runs: a finished virtual slew and a torn recording listed newest first by their own
start times, each field against the run's own meta.json; --json strict; bad DIR one line, exit 2;
garbage directories listed as unreadable, never a traceback."""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

import pytest

from labrig import cli, config
from labrig.record import Recorder
from labrig.safety import Interlock

# Listed with a torn run's interlock: what the loop's interlock event names (labrig.loop.slew).
TORN_INTERLOCK = Interlock.SOFT_LIMIT.value


def only_dir(root: Path) -> Path:
    (d,) = [p for p in root.iterdir() if p.is_dir()]
    return d


def torn_run(run_dir: Path, snapshot: Path) -> None:
    """A recording whose process died mid-run: the recorder's files as they stood before close
    (start meta, an interlock event fsynced, samples flushed), copied away, as
    tests/test_record.py's test_events_survive_without_close makes one."""
    meta = {"rig": {"name": "steel-beam"}, "slew": {"target_rad": math.radians(45.0)},
            "gains": {"source": "paper", "feedback": "angle", "time_varying": True}}
    rec = Recorder(run_dir, {"t_s": "float64", "angle_rad": "float64"}, meta,
                   flush_every_rows=1000, flush_every_s=10.0)
    for i in range(50):
        rec.append({"t_s": i / 1000.0, "angle_rad": 0.01 * i})
    rec.event("interlock", 0.049, interlock=TORN_INTERLOCK, detail="test")
    rec.flush()
    shutil.copytree(run_dir, snapshot)
    rec.close()


def tripping_rig(tmp_path: Path) -> Path:
    """The shipped panel with its high limit switch tripping 0.7 s into the armed phase (sim time
    1.2 s: bias removal and preflight take the first 0.5 s)."""
    text = (config.RIGS_DIR / "solar-panel.yaml").read_text(encoding="utf-8")
    assert text.count("\nsim:") == 1 and "faults:" not in text
    text = text.replace("\nsim:", "\nsim:\n  faults: [{kind: limit_trip, switch: high, at: 1.2}]"
                        "\n  #", 1)
    path = tmp_path / "panel-trip.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def slew_into(out: Path, rc: int, *argv: str) -> Path:
    assert cli.main(["slew", "--virtual", *argv, "--record", str(out)]) == rc
    return only_dir(out)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """runs/: a finished virtual slew with ERA modes (t_f 0.5 s, 2.3 s of free decay), a later
    one stopped by its limit switch, and a torn run started last; named so that neither name
    order matches start order."""
    base = tmp_path_factory.mktemp("runs")
    root = base / "runs"
    root.mkdir()
    finished = root / "a-finished"                       # oldest
    shutil.move(slew_into(base / "s1", 0, "--time", "0.5", "--duration", "2.8"), finished)
    tripped = root / "c-interlocked"
    shutil.move(slew_into(base / "s2", 3, "--rig", str(tripping_rig(base)), "--duration", "1"),
                tripped)
    torn = root / "b-torn"                               # newest
    torn_run(base / "live", torn)
    # The oldest run's files touched last: an mtime order would put it first.
    os.utime(finished, None)
    os.utime(finished / "meta.json", None)
    return {"root": root, "finished": finished, "tripped": tripped, "torn": torn}


NEWEST_FIRST = ["b-torn", "c-interlocked", "a-finished"]


def meta_of(run_dir: Path) -> dict:
    return json.loads((run_dir / "meta.json").read_text())


def listing(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = cli.main(["runs", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_json_lists_torn_and_finished_newest_first_from_their_meta(recordings, capsys):
    rc, out, err = listing(capsys, str(recordings["root"]), "--json")
    assert rc == 0 and err == ""
    entries = json.loads(out, parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
    fin, torn = meta_of(recordings["finished"]), meta_of(recordings["torn"])
    trip = meta_of(recordings["tripped"])
    assert fin["start_time"] < trip["start_time"] < torn["start_time"]
    assert [e["run"] for e in entries] == NEWEST_FIRST
    t, i, f = entries

    assert t["status"] == "torn" and t["exit_status"] == "torn" and t["exit_code"] is None
    assert torn["finalised"] is False                      # what makes it torn: never closed
    assert t["start_time"] == torn["start_time"]
    assert t["rig"] == "steel-beam" and t["law"] == "paper time-varying"
    assert t["feedback"] == "angle" and t["interlock"] == TORN_INTERLOCK
    assert t["target_rad"] == pytest.approx(math.radians(45.0), rel=1e-12)
    assert t["final_error_rad"] is None and t["residual_rms_strain"] is None
    assert t["first_mode"] is None

    s = fin["summary"]
    assert f["status"] == "finished" and fin["finalised"] is True
    assert f["exit_status"] == fin["exit_status"] == "ok" and f["exit_code"] == 0
    assert f["start_time"] == fin["start_time"] and f["rig"] == fin["rig"]["name"]
    assert f["law"] == fin["gains"]["source"] and f["feedback"] == fin["gains"]["feedback"]
    assert f["interlock"] is None and s["interlocks"] == []
    assert f["target_rad"] == fin["slew"]["target_rad"]
    assert f["final_error_rad"] == pytest.approx(math.radians(s["final_error_deg"]), rel=1e-12)
    assert f["residual_rms_strain"] == s["residual_rms_root_strain"]
    lowest = beams_first(s["modes"]["identified"])
    assert f["first_mode"] == {"frequency_hz": lowest["frequency_hz"],
                               "damping_percent": lowest["damping_percent"]}
    # The slew's own target, independent of the recording: labrig slew's default for the panel.
    assert math.degrees(f["target_rad"]) == pytest.approx(30.0, abs=1e-4)

    # The run the injected limit switch stopped: the interlock, its exit code (ExitCode 3).
    assert i["status"] == "finished" and i["exit_status"] == trip["exit_status"] == "limit_switch"
    assert i["interlock"] == Interlock.LIMIT_SWITCH.value and i["exit_code"] == 3
    assert i["final_error_rad"] == pytest.approx(
        math.radians(trip["summary"]["final_error_deg"]), rel=1e-12)
    assert i["first_mode"] is None and trip["summary"]["modes"] is None     # no free decay


def beams_first(identified):
    """The rule, stated apart from the code: the lowest in frequency of the identified modes that
    carry at least a tenth of the free decay's energy."""
    return min((m for m in identified if m["energy"] >= 0.1), key=lambda m: m["frequency_hz"])


@pytest.mark.parametrize("identified, first", [
    # The Quick start's panel run: a weak slow settling term below the first mode (0.377 Hz).
    ([{"frequency_hz": 0.0952, "damping_percent": 32.6, "energy": 0.028},
      {"frequency_hz": 0.3768, "damping_percent": 20.4, "energy": 0.848},
      {"frequency_hz": 12.787, "damping_percent": 0.37, "energy": 0.048}], 0.3768),
    # None strong: the strongest; recorded before modes carried their energy: the lowest.
    ([{"frequency_hz": 0.2, "damping_percent": 9.0, "energy": 0.05},
      {"frequency_hz": 4.1, "damping_percent": 2.0, "energy": 0.08}], 4.1),
    ([{"frequency_hz": 4.1, "damping_percent": 2.0}, {"frequency_hz": 0.6, "damping_percent": 5.0}],
     0.6),
    # A meta read as found: rows that are not modes are passed over.
    ([{"frequency_hz": "x"}, None, {"frequency_hz": float("nan")},
      {"frequency_hz": 0.7, "damping_percent": 3.0, "energy": 0.9}], 0.7),
    ([], None),
])
def test_the_first_mode_is_the_lowest_strong_one(identified, first):
    from labrig.analysis.first_mode import first_mode

    m = first_mode(identified)
    assert (m and m["frequency_hz"]) == first


def test_table_shows_degrees_and_microstrain(recordings, capsys):
    rc, out, err = listing(capsys, str(recordings["root"]))
    assert rc == 0 and err == ""
    lines = out.splitlines()
    assert len(lines) == 4 and lines[0].startswith("start (UTC)")
    torn_line, trip_line, fin_line = lines[1:]
    assert "b-torn" in torn_line and "a-finished" in fin_line and "c-interlocked" in trip_line
    assert f"torn ({TORN_INTERLOCK})" in torn_line and "45.00°" in torn_line
    assert "limit_switch (exit 3)" in trip_line and "ok (exit 0)" in fin_line
    assert torn_line.count("—") == 3                       # final error, residual, mode: dashes
    s = meta_of(recordings["finished"])["summary"]
    assert f"{s['final_error_deg']:+.3f}°" in fin_line
    assert f"{s['residual_rms_root_strain'] * 1e6:.1f} µε" in fin_line
    lowest = beams_first(s["modes"]["identified"])
    assert f"{lowest['frequency_hz']:.3f} Hz {lowest['damping_percent']:.2f} %" in fin_line
    # Aligned: every column starts where the header's does.
    for name in ("rig", "target", "exit", "run"):
        col = lines[0].index(name)
        assert all(line[col - 2:col] == "  " for line in (torn_line, trip_line, fin_line))


def test_garbage_directories_are_listed_unreadable(recordings, tmp_path, capsys):
    root = tmp_path / "runs"
    shutil.copytree(recordings["root"], root)
    (root / "empty").mkdir()
    (root / "notjson").mkdir()
    (root / "notjson" / "meta.json").write_text("{not json\n")
    (root / "array").mkdir()
    (root / "array" / "meta.json").write_text("[1, 2]\n")
    (root / "README.txt").write_text("a file beside the runs is not a run\n")
    rc, out, err = listing(capsys, str(root), "--json")
    assert rc == 0 and err == ""
    entries = json.loads(out)
    assert [e["run"] for e in entries] == [*NEWEST_FIRST, "array", "empty", "notjson"]
    bad = {e["run"]: e for e in entries[3:]}
    assert all(e["status"] == "unreadable" and "\n" not in e["reason"] for e in bad.values())
    assert "missing" in bad["empty"]["reason"]
    assert "JSON" in bad["notjson"]["reason"] or "json" in bad["notjson"]["reason"]
    assert "expected a JSON object" in bad["array"]["reason"]

    rc, out, err = listing(capsys, str(root))
    assert rc == 0 and err == "" and "Traceback" not in out
    lines = out.splitlines()
    assert len(lines) == 7
    for line, name in zip(lines[4:], ["array", "empty", "notjson"]):
        assert "unreadable: " in line and line.endswith(f"({name})")


def test_a_torn_meta_that_is_not_a_recording_start_is_unreadable(tmp_path, capsys):
    root = tmp_path / "runs"
    torn_run(tmp_path / "live", root / "r")
    meta = meta_of(root / "r")
    meta["start_time"] = "yesterday"
    (root / "r" / "meta.json").write_text(json.dumps(meta))
    rc, out, err = listing(capsys, str(root), "--json")
    (e,) = json.loads(out)
    assert rc == 0 and e["status"] == "unreadable" and "start_time" in e["reason"]


def test_empty_dir_and_bad_dir(tmp_path, capsys):
    empty = tmp_path / "none"
    empty.mkdir()
    rc, out, err = listing(capsys, str(empty))
    assert (rc, out, err) == (0, f"no recordings in {empty}\n", "")
    rc, out, err = listing(capsys, str(empty), "--json")
    assert rc == 0 and json.loads(out) == []

    for bad, words in ((tmp_path / "missing", "no such directory"),
                       (tmp_path / "file", "not a directory")):
        if bad.name == "file":
            bad.write_text("x")
        rc, out, err = listing(capsys, str(bad))
        assert rc == 2 and out == ""
        assert err.count("\n") == 1 and "labrig runs" in err and str(bad) in err and words in err


def test_default_dir_is_runs(recordings, monkeypatch, capsys):
    monkeypatch.chdir(recordings["root"].parent)
    rc, out, err = listing(capsys, "--json")
    assert rc == 0 and [e["run"] for e in json.loads(out)] == NEWEST_FIRST


def test_a_finished_meta_with_odd_values_is_listed_never_a_traceback(recordings, tmp_path, capsys):
    """Each summary, gains and rig value replaced by values of the wrong type: the run is still
    listed (the field a dash), or unreadable with a reason, and the output stays strict JSON."""
    src = recordings["finished"]
    good = meta_of(src)
    odd = [None, "x", [], {}, [1, "a"], {"a": [1]}, True, -1, 1e308, float("nan")]
    k = 0
    root = tmp_path / "runs"
    for section in ("summary", "gains", "rig", "slew"):
        for key in good[section]:
            for value in odd:
                meta = json.loads(json.dumps(good))
                meta[section][key] = value
                d = root / f"r{k:05d}"
                d.mkdir(parents=True)
                (d / "meta.json").write_text(json.dumps(meta))   # NaN: a bare token, read
                (d / "events.jsonl").write_text("")
                k += 1
    for section, value in (("events", [1]), ("events", "x"), ("summary", [])):
        meta = json.loads(json.dumps(good))
        meta[section] = value
        d = root / f"r{k:05d}"
        d.mkdir(parents=True)
        (d / "meta.json").write_text(json.dumps(meta))
        k += 1
    rc, out, err = listing(capsys, str(root), "--json")
    assert rc == 0 and err == ""
    entries = json.loads(out, parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
    assert len(entries) == k
    assert {e["status"] for e in entries} == {"finished", "unreadable"}
    by_name = {e["run"]: e for e in entries}
    assert all(by_name[f"r{j:05d}"]["status"] == "unreadable" for j in range(k - 3, k))
    rc, out, err = listing(capsys, str(root))
    assert rc == 0 and err == "" and len(out.splitlines()) == k + 1
