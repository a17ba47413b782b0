"""Calibration files that cannot arm what they should not (issue 14, "Calibration files").

Each class of the probe: a file without ``backend:``, constants no calibration of the rig can have,
a lookup that trusted file names, output paths used unsanitised, a destination that fails before
or after the procedure, and a newer file skipped as invalid warned about in text mode only.

The truth the files are judged against is independent of labrig's bounds: the rig file's nominal
constants, the simulated rig's true ones (2–5 % from nominal), and values a factor 100 or 10⁶
away, or half the converter's range, that no calibration of this rig can produce.
"""

from __future__ import annotations

import copy
import dataclasses
import datetime as dt
import json
import os
import resource
import stat
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from calibration import results
from labrig import calibrations as cc
from labrig import config
from labrig.cli import main
from labrig.commands import calibrate as calibrate_cmd
from labrig.errors import BadInput
from labrig.rig import Rig, build_rig
from labrig.sim.setter import SimFixtureSetter

NOW = dt.datetime(2026, 12, 10, 12, 0, tzinfo=dt.timezone.utc)


@pytest.fixture(scope="module")
def cfg():
    return config.load("steel-beam")


@pytest.fixture(scope="module")
def made(cfg):
    """A calibration of the simulated steel beam, as `labrig calibrate --yes` makes it (fewest
    points)."""
    rig = build_rig(cfg)
    with rig:
        return cc.calibrate(rig, SimFixtureSetter(rig), cc.CalOptions(points=5, samples=50))


def _at(doc: dict, when: dt.datetime, **over) -> dict:
    """``doc`` made at ``when`` (created and date agree), with top-level keys ``over`` replaced."""
    out = copy.deepcopy(doc)
    out.update(created=when.replace(microsecond=0).isoformat(), date=when.date().isoformat(),
               **over)
    return out


def _result(doc: dict, **over) -> dict:
    out = copy.deepcopy(doc)
    out["result"].update(over)
    return out


def _put(path: Path, doc: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return path


@pytest.fixture
def armed(monkeypatch):
    """Every Rig.enable (the motor going live) is counted."""
    calls = []
    real = Rig.enable

    def enable(self):
        calls.append(self.cfg.name)
        real(self)

    monkeypatch.setattr(Rig, "enable", enable)
    return calls


def _show(path, capsys, *extra):
    code = main(["calibrate", "--rig", "steel-beam", "--show", "--file", str(path), *extra])
    cap = capsys.readouterr()
    return code, cap.out, cap.err.strip()


def _slew(capsys, *extra, record: str | None = None):
    code = main(["slew", "--rig", "steel-beam", "--virtual", "--duration", "0.2", "--rerun", "off",
                 "--json",
                 *(["--record", record] if record else ["--no-record"]), *extra])
    cap = capsys.readouterr()
    return code, (json.loads(cap.out) if cap.out.strip() else None), cap.err.strip()


# ---- 1. backend: one rule, read from the validated file ----------------------------------------

def test_a_file_without_backend_is_invalid_for_every_backend_and_never_arms(made, cfg, tmp_path,
                                                                            capsys, armed):
    # A hardware calibration (fitted on a device that is not an emulator) with its backend key
    # removed.
    hw = _at(made, NOW,
             device={"name": "µC", "rig": "steel-beam", "emulated": False, "protocol": 2})
    del hw["backend"]
    path = _put(tmp_path / "steel-beam-2026-12-10.yaml", hw)
    for backend, device in (("serial", {"emulated": False, "name": "µC"}), ("sim", None),
                            ("emulator", None)):
        got, why = cc.newest_valid(cfg, backend, tmp_path, NOW + dt.timedelta(hours=1),
                                   device=device)
        assert got is None and f"{path}: backend is missing" in why, why
    code, out, err = _show(path, capsys)
    assert code == 2 and out == "" and err == f"error: {path}: backend is missing"
    code, out, err = _slew(capsys, "--calibration", str(path))
    assert code == 2 and out is None and err == f"error: {path}: backend is missing" and not armed


def test_what_may_arm_what_reads_the_validated_file(made, cfg):
    # unusable() takes the checked mapping: a serial file without a device is hardware's, and
    # the validated device decides (a string "yes" for emulated is not a device record at all).
    doc = cc.check(_at(made, NOW, backend="serial"), "<t>", cfg, NOW)
    assert cc.unusable(doc, "serial", device={"emulated": False, "name": "µC"}) is None
    assert "the device now attached is an emulator" in cc.unusable(doc, "serial",
                                                                   device={"emulated": True})
    assert "was made on hardware (backend 'serial'), not 'sim'" in cc.unusable(doc, "sim")
    bad = _at(made, NOW, backend="serial", device={"name": "x", "rig": "steel-beam",
                                                   "emulated": "yes"})
    with pytest.raises(BadInput, match=r"device\.emulated must be true or false, got 'yes'"):
        cc.check(bad, "<t>", cfg, NOW)


# ---- 2. constants: what a calibration of this rig can be ---------------------------------------

# case → (result keys replaced, the key the error line names, its value)
INSANE = {
    "c_p x100": ({"c_p": 17.0}, "result.c_p", 17.0),
    "c_s 1e-6": ({"c_s": [1e-6, 2.58, 2.66]}, "result.c_s[0]", 1e-6),
    "offsets 5 V": ({"offsets_v": [5.0, 5.0, 5.0, 5.0]}, "result.offsets_v[0]", 5.0),
    "pot_e0_v 1e300": ({"pot_e0_v": 1e300}, "result.pot_e0_v", 1e300),
    "gauge offset -5 V": ({"offsets_v": [0.0, 0.0, -5.0, 0.0]}, "result.offsets_v[2]", -5.0),
    "c_p_se = c_p": ({"c_p_se": 0.17}, "result.c_p_se", 0.17),
    "c_s_se 1 V/strain": ({"c_s_se": [1.0, 0.0, 0.0]}, "result.c_s_se[0]", 1.0),
    "noise 2 V": ({"noise_v": [0.001, 2.0, 0.001, 0.001]}, "result.noise_v[1]", 2.0),
    "c_s 10 x": ({"c_s": [2.70, 26.4, 2.66]}, "result.c_s[1]", 26.4),
}


@pytest.mark.parametrize("case", sorted(INSANE))
def test_insane_constants_are_refused_at_load_in_one_line_and_never_armed(case, made, tmp_path,
                                                                          capsys, armed):
    over, key, value = INSANE[case]
    path = _put(tmp_path / "cal.yaml", _result(made, **over))
    for code, out, err in (_show(path, capsys), _slew(capsys, "--calibration", str(path))):
        assert code == 2 and not out, (case, err)
        assert len(err.splitlines()) == 1 and "Traceback" not in err
        assert err.startswith(f"error: {path}: {key} must be "), err
        assert err.endswith(f", got {value}"), err
    assert not armed


def test_non_finite_constants_written_as_yaml_writes_them_are_refused(made, tmp_path, capsys):
    text = yaml.safe_dump(made, sort_keys=False)
    for spelled in (".nan", ".inf", "-.inf", "1e999"):
        path = tmp_path / f"cal-{spelled.strip('.-')}.yaml"
        lines = [f"  pot_e0_v: {spelled}" if ln.startswith("  pot_e0_v:") else ln
                 for ln in text.splitlines()]
        path.write_text("\n".join(lines) + "\n")
        code, _, err = _show(path, capsys)
        assert code == 2 and err.startswith(f"error: {path}: result.pot_e0_v must be finite"), err


def test_the_simulated_rigs_true_constants_are_within_the_bounds(made, cfg):
    # the bounds leave room for a real calibration: the sim's truth is 2–5 % from nominal, and a
    # calibration of a rig whose constants are 20 % off is still one
    cc.check(made, "<made>", cfg)
    nominal = cfg.signal_chain
    cc.check(_result(made, c_p=nominal.c_p * 1.2, c_s=[c / 1.2 for c in nominal.c_s]), "<20 %>",
             cfg)


def test_a_lookup_skips_an_insane_newer_file_and_the_slew_runs_on_the_older_one(made, cfg, tmp_path,
                                                                                capsys,
                                                                               monkeypatch):
    # pot_e0_v 1e300 made every slew exit 1 while the file counted as valid
    monkeypatch.chdir(tmp_path)
    now = dt.datetime.now(dt.timezone.utc)
    good = cc.write(cfg, _at(made, now - dt.timedelta(days=2)), cc.CalOptions())
    bad = cc.write(cfg, _result(_at(made, now - dt.timedelta(days=1)), pot_e0_v=1e300),
                   cc.CalOptions())
    code, out, err = _slew(capsys)
    assert code == 0 and out["exit_status"] == "ok", err
    (warning,) = [w for w in out["warnings"] if "skipped" in w]
    assert str(bad) in warning and "result.pot_e0_v" in warning
    got, _ = cc.newest_valid(cfg, "sim")
    assert got["file"] == str(good)


# ---- 3. the lookup chooses by content and checks every field -----------------------------------

def test_the_newest_by_created_wins_whatever_the_names_and_mtimes(made, cfg, tmp_path):
    old = _put(tmp_path / "steel-beam-2999-12-31.yaml", _at(made, NOW - dt.timedelta(days=3)))
    new = _put(tmp_path / "steel-beam-2000-01-01.yaml", _at(made, NOW - dt.timedelta(days=1)))
    anon = _put(tmp_path / "anything.yaml", _at(made, NOW - dt.timedelta(days=2)))
    os.utime(old, (NOW.timestamp() + 3600,) * 2)          # the oldest calibration, the newest mtime
    got, why = cc.newest_valid(cfg, "sim", tmp_path, NOW)
    assert got["file"] == str(new) and why is None
    new.unlink()
    assert cc.newest_valid(cfg, "sim", tmp_path, NOW)[0]["file"] == str(anon)


FIELD_CASES = {                   # a newer file that must not win, and what its line says
    "created in the future": ({"created": "2027-06-01T00:00:00+00:00", "date": "2027-06-01"},
                              "created is in the future"),
    "date is not created's day": ({"date": "2026-12-01"}, "date must be the day of created"),
    "another format": ({"format": 2},
                       "format is not a calibration-file format this labrig reads (1), got 2"),
    "device of another rig": ({"backend": "emulator",
                               "device": {"name": "labrig emulator", "rig": "solar-panel",
                                          "emulated": True}},
                              "device.rig must be the file's rig ('steel-beam'), got "
                              "'solar-panel'"),
    "sim backend, hardware device": ({"device": {"name": "µC", "rig": "steel-beam",
                                                 "emulated": False}},
                                     "device.emulated must be true for a calibration made on "
                                     "'sim'"),
    "unknown backend": ({"backend": "usb"},
                        "backend must be one of sim, emulator, serial, can, can-emulator, "
                        "got 'usb'"),
    "created not a time": ({"created": "yesterday"},
                           "created must be an ISO date and time, got 'yesterday'"),
    "a source that is not text": ({"result": ["this run"]},
                                  "result.sources.c_p must be one line of text"),
    "a source of two lines": ({"result": "this run\nc_s: nominal"},
                              "result.sources.c_p must be one line of text"),
}


@pytest.mark.parametrize("case", sorted(FIELD_CASES))
def test_a_newer_file_with_a_field_no_calibration_of_this_rig_can_have_never_wins(case, made, cfg,
                                                                                  tmp_path):
    over, needle = FIELD_CASES[case]
    older = _put(tmp_path / "a.yaml", _at(made, NOW - dt.timedelta(days=2)))
    doc = _at(made, NOW - dt.timedelta(hours=1))
    if "result" in over:                  # the value of result.sources.c_p
        doc["result"]["sources"]["c_p"] = over["result"]
    else:
        doc.update(over)
    newer = _put(tmp_path / "b.yaml", doc)
    got, why = cc.newest_valid(cfg, "sim", tmp_path, NOW)
    assert got["file"] == str(older), case
    assert f"{newer}: {needle}" in why, why


def test_another_rigs_files_are_passed_over_in_silence(made, cfg, tmp_path):
    older = _put(tmp_path / "steel-beam-2026-12-01.yaml", _at(made, NOW - dt.timedelta(days=2)))
    _put(tmp_path / "steel-beam-2026-12-09.yaml", _at(made, NOW - dt.timedelta(days=1),
                                                      rig="solar-panel"))
    got, why = cc.newest_valid(cfg, "sim", tmp_path, NOW)
    assert got["file"] == str(older) and why is None


def test_special_files_in_a_calibration_directory_neither_hang_nor_win(made, cfg, tmp_path):
    good = _put(tmp_path / "steel-beam-2026-12-01.yaml", _at(made, NOW - dt.timedelta(days=2)))
    # a FIFO: reading it would wait forever
    os.mkfifo(tmp_path / "steel-beam-2026-12-09.yaml")
    os.symlink("/dev/zero", tmp_path / "steel-beam-2026-12-08.yaml")
    (tmp_path / "steel-beam-2026-12-07.yaml").mkdir()
    got, why = cc.newest_valid(cfg, "sim", tmp_path, NOW)
    assert got["file"] == str(good)
    assert "is a FIFO, not a calibration file" in why and "is a character device" in why, why


def test_a_stale_file_is_stale_by_its_created(made, cfg, tmp_path):
    _put(tmp_path / "steel-beam-2026-12-09.yaml", _at(made, NOW - dt.timedelta(days=31)))
    got, why = cc.newest_valid(cfg, "sim", tmp_path, NOW)
    assert got is None and "is stale (31.0 days old" in why


# ---- 4. output paths ---------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["device", "fifo", "directory", "link to a device",
                                  "link to a file"])
def test_out_is_written_only_as_a_regular_file_refused_before_the_procedure(kind, tmp_path, capsys):
    target = {"device": Path("/dev/full"), "fifo": tmp_path / "fifo.yaml",
              "directory": tmp_path / "dir.yaml", "link to a device": tmp_path / "null.yaml",
              "link to a file": tmp_path / "link.yaml"}[kind]
    if kind == "fifo":
        os.mkfifo(target)
    elif kind == "directory":
        target.mkdir()
    elif kind == "link to a device":
        os.symlink("/dev/null", target)
    elif kind == "link to a file":
        (tmp_path / "real.yaml").write_text("kept\n")
        os.symlink(tmp_path / "real.yaml", target)
    before = os.lstat(target)
    code = main(["calibrate", "--rig", "steel-beam", "--yes", "--out", str(target)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    # one line, no progress line
    assert err == [f"error: labrig calibrate: {target} is {results._kind(before.st_mode)}, not a "
                   "regular file (a calibration is written only as a regular file); nothing "
                   "written"], err
    after = os.lstat(target)
    assert stat.S_IFMT(after.st_mode) == stat.S_IFMT(before.st_mode)
    assert after.st_ino == before.st_ino
    if kind == "link to a file":
        assert (tmp_path / "real.yaml").read_text() == "kept\n"


@pytest.mark.parametrize("name", ["/etc/passwd", "../../etc/x", "a*[b]?{c}", ".hidden", "..",
                                  "x" * 250,
                                  "ünï cödé", "-rf", "a b"])
def test_file_names_are_built_from_an_escaped_name_inside_the_directory(name, made, cfg, tmp_path):
    rig = dataclasses.replace(cfg, name=name)
    doc = _at(made, NOW - dt.timedelta(days=1), rig=name)
    d = tmp_path / "calibrations"
    path = cc.write(rig, doc, cc.CalOptions(directory=d))
    assert path.parent == d and sorted(d.iterdir()) == [path]
    assert not path.name.startswith(".") and len(path.name) <= 255
    assert set(path.name) <= set("abcdefghijklmnopqrstuvwxyz"
                                 "ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_%.")
    # nothing written beside it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibrations"]
    # no globbing with the name
    got, why = cc.newest_valid(rig, "sim", d, NOW)
    assert got is not None and got["file"] == str(path), why
    other = dataclasses.replace(cfg, name=name + "2")
    assert cc.newest_valid(other, "sim", d, NOW)[0] is None


def test_distinct_names_give_distinct_files():
    names = ["a/b", "a_b", "a%2Fb", "a.b", "a%2Eb", "x" * 300, "x" * 301, "tab\there", "", "~"]
    stems = [results.safe_stem(n) for n in names]
    assert len(set(stems)) == len(names)
    assert all(s and len(s) <= results.MAX_STEM and "/" not in s and not s.startswith(".")
               for s in stems)


# ---- 5. a destination that fails: before the procedure, or after it ----------------------------

def _calibrate_cmd(*extra: str) -> list[str]:
    return [sys.executable, "-m", "labrig.cli", "calibrate", "--rig", "steel-beam", "--yes",
            "--points", "5",
            "--samples", "50", *extra]


def test_a_directory_that_cannot_take_a_file_is_refused_before_any_point(tmp_path, labrig_data_dir):
    # A file-size limit below one block: the probe's write fails for real (EFBIG), as for root too.
    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (1024, 1024))

    d = tmp_path / "cals"
    done = subprocess.run(_calibrate_cmd("--dir", str(d)), preexec_fn=limit, capture_output=True,
                          text=True,
                          env={**os.environ, "LABRIG_DATA_DIR": str(labrig_data_dir)})
    assert done.returncode == 2
    assert done.stderr.splitlines() == [f"error: labrig calibrate: cannot write {d}/steel-beam-"
                                        f"{dt.datetime.now(dt.timezone.utc).date()}.yaml (File too "
                                        "large); "
                                        "nothing written"], done.stderr
    assert list(d.iterdir()) == []


def _fill(where: Path, leave: int) -> None:
    """Fill filesystem ``where`` until ``leave`` bytes are free."""
    st = os.statvfs(where)
    with open(where / "filler", "wb") as fh:
        fh.write(b"\0" * (st.f_bavail * st.f_frsize - leave))


def test_a_full_directory_is_refused_before_any_point(tiny_tmpfs, labrig_data_dir):
    full = tiny_tmpfs(64 << 10)
    _fill(full, 0)
    done = subprocess.run(_calibrate_cmd("--dir", str(full / "cals")), capture_output=True,
                          text=True,
                          env={**os.environ, "LABRIG_DATA_DIR": str(labrig_data_dir)})
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1, done.stderr
    assert "(No space left on device); nothing written" in done.stderr
    assert list((full / "cals").iterdir()) == []


def test_a_directory_that_fills_during_the_procedure_keeps_the_result_elsewhere(tiny_tmpfs,
                                                                                labrig_data_dir,
                                                                               cfg, monkeypatch,
                                                                                tmp_path):
    # One page left: the probe's block fits, the calibration (two pages) does not. The operator's
    # points are kept in the user's data directory (unsaved/, not searched), named in one line.
    full = tiny_tmpfs(64 << 10)
    (full / "cals").mkdir()
    _fill(full, 4096)
    done = subprocess.run(_calibrate_cmd("--dir", str(full / "cals")), capture_output=True,
                          text=True,
                          env={**os.environ, "LABRIG_DATA_DIR": str(labrig_data_dir)})
    assert done.returncode == 2
    last = done.stderr.splitlines()[-1]
    assert "strain 13/13" in done.stderr            # the whole procedure ran
    start = f"error: labrig calibrate: cannot write {full / 'cals'}/steel-beam-"
    assert last.startswith(start), last
    assert "(No space left on device); the result is kept in " in last
    kept = Path(last.split("the result is kept in ")[1].split(" ")[0])
    assert kept.is_relative_to(labrig_data_dir / "unsaved") and kept.is_file()
    assert list((full / "cals").iterdir()) == []    # no temporary file left
    cal = cc.load_calibration(kept, cfg)
    assert cal["result"]["sources"] == {"c_p": "this run", "c_s": "this run",
                                        "offsets_v": "this run"}
    assert abs(cal["result"]["c_p"] / cfg.sim["true_c_p"] - 1) < 0.005
    monkeypatch.chdir(tmp_path)
    assert cc.newest_valid(cfg, "sim")[0] is None    # kept, not in force


def test_a_result_that_can_be_kept_nowhere_says_so_in_one_line(tmp_path, labrig_data_dir):
    # A file-size limit between the probe's block and the file: every write of the result fails.
    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (5000, 5000))

    done = subprocess.run(_calibrate_cmd("--dir", str(tmp_path / "cals")), preexec_fn=limit,
                          capture_output=True,
                          text=True, env={**os.environ, "LABRIG_DATA_DIR": str(labrig_data_dir)})
    assert done.returncode == 2
    last = done.stderr.splitlines()[-1]
    assert last.endswith("(File too large), nor keep the result in the user data or temporary "
                         "directory; "
                         "nothing written"), last
    assert "Traceback" not in done.stderr


def test_a_destination_replaced_by_a_device_during_the_procedure_is_not_written(made, cfg, tmp_path,
                                                                                monkeypatch,
                                                                                capsys,
                                                                                labrig_data_dir):
    out = tmp_path / "cal.yaml"
    real = cc.calibrate

    def calibrate_then_swap(*a, **kw):
        doc = real(*a, **kw)
        os.symlink("/dev/full", out)           # appears while the operator set the points
        return doc

    monkeypatch.setattr(calibrate_cmd, "calibrate", calibrate_then_swap)
    assert main(["calibrate", "--rig", "steel-beam", "--yes", "--sensor", "zero", "--out",
                 str(out)]) == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith(f"error: labrig calibrate: cannot write {out} (is a symbolic link, not "
                           "a regular file); "
                           "the result is kept in "), last
    assert os.path.islink(out) and os.readlink(out) == "/dev/full"


# ---- 6. a newer file skipped as invalid: warned in text, --json and the run's events -----------

def test_a_skipped_newer_file_is_in_the_json_warnings_and_the_recorded_events(made, cfg, tmp_path,
                                                                              monkeypatch,
                                                                             capsys):
    monkeypatch.chdir(tmp_path)
    now = dt.datetime.now(dt.timezone.utc)
    cc.write(cfg, _at(made, now - dt.timedelta(days=2)), cc.CalOptions())
    bad = cc.write(cfg, _result(_at(made, now - dt.timedelta(days=1)), c_p=17.0), cc.CalOptions())
    code, out, err = _slew(capsys, record=str(tmp_path / "runs"))
    assert code == 0, err
    (warning,) = [w for w in out["warnings"] if "skipped" in w]
    assert f"{bad}: result.c_p must be within a factor" in warning
    events = [json.loads(line)
              for line in (Path(out["record_dir"]) / "events.jsonl").read_text().splitlines()]
    assert [e["text"] for e in events if e["name"] == "warning"] == [warning]
    meta = json.loads((Path(out["record_dir"]) / "meta.json").read_text())
    assert meta["calibration"]["file"] != str(bad)
    # and in text mode, once
    assert main(["slew", "--rig", "steel-beam", "--virtual", "--duration", "0.2", "--no-record",
                 "--rerun",
                 "off"]) == 0
    text = capsys.readouterr().err
    assert text.count(str(bad)) == 1 and f"warning: {warning}" in text


def test_a_result_no_calibration_of_the_rig_can_be_is_kept_not_put_in_force(tmp_path, capsys,
                                                                            labrig_data_dir,
                                                                          monkeypatch):
    # A rig whose pot is 40 % off its rig file's nominal c_p: the procedure fits it, the file's
    # check refuses it, and the operator's points are kept (unsaved/, not searched) and named.
    text = (config.RIGS_DIR / "steel-beam.yaml").read_text().replace("true_c_p: 0.1734",
                                                                     "true_c_p: 0.238")
    assert "true_c_p: 0.238" in text
    rig_file = tmp_path / "steel-beam.yaml"
    rig_file.write_text(text)
    monkeypatch.chdir(tmp_path)
    assert main(["calibrate", "--rig", str(rig_file), "--yes", "--sensor", "angle", "--points", "5",
                 "--samples", "50"]) == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("error: labrig calibrate: result.c_p must be within a factor 1.25 of "
                           "the rig file's 0.17 "
                           "(a calibration of steel-beam), got 0.23"), last
    kept = Path(last.split("the result is kept in ")[1].split(" ")[0])
    assert kept.is_relative_to(labrig_data_dir / "unsaved") and last.endswith("(not in force)")
    doc = yaml.safe_load(kept.read_text())
    # what was measured, kept as measured
    assert abs(doc["result"]["c_p"] / 0.238 - 1) < 0.005
    assert cc.newest_valid(config.load(rig_file), "sim")[0] is None
