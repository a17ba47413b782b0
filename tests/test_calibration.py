"""`labrig calibrate` (issue 5) on the simulated rig: noise, offsets, drift, backlash, and true
sensor constants 3–8 % away from the rig file's nominal ones."""

import copy
import json
import math
import subprocess
import sys

import numpy as np
import pytest

import calibration as C
from calibration import results
from labrig import calibrations as cc
from labrig import config
from labrig.cli import main
from labrig.report.calibration import format_table, summary_json
from labrig.rig import build_rig
from labrig.sim.setter import SimFixtureSetter

TRUE_CP = 0.1785                   # +5.0 % from the nominal 0.17 MU/rad
TRUE_CS = [2.77, 2.48, 2.75]       # +4.9 %, −6.1 %, +4.2 % from the nominal 2.64 V/strain


def _sim(cfg, **over):
    s = dict(cfg.sim)
    s.update(true_c_p=TRUE_CP, true_c_s=TRUE_CS)
    s.update(over)
    return s


@pytest.fixture(scope="module")
def cfg():
    c = config.load("steel-beam")
    nominal = c.signal_chain
    assert 0.03 <= abs(TRUE_CP / nominal.c_p - 1) <= 0.08
    assert all(0.03 <= abs(t / n - 1) <= 0.08 for t, n in zip(TRUE_CS, nominal.c_s))
    return c


def _calibrate(cfg, sim, setter_kw=None, **opts):
    rig = build_rig(cfg, sim_options=sim)
    with rig:
        setter = SimFixtureSetter(rig, **(setter_kw or {}))
        return cc.calibrate(rig, setter, cc.CalOptions(**opts)), rig


@pytest.fixture(scope="module")
def full(cfg):
    """All sensors, the shipped sim section (drift and backlash on) with the constants moved."""
    doc, _ = _calibrate(cfg, _sim(cfg))
    return doc


def test_c_p_and_c_s_recovered(full):
    r = full["result"]
    assert abs(r["c_p"] / TRUE_CP - 1) < 0.005
    for got, true in zip(r["c_s"], TRUE_CS):
        assert abs(got / true - 1) < 0.01
    assert r["sources"] == {"c_p": "this run", "c_s": "this run", "offsets_v": "this run"}
    # compared with the specification value as the paper does
    for f, _true in zip(full["strain"], TRUE_CS):
        assert f["spec_c_s"] == pytest.approx(2.115 * 5.0 / 4)
        assert f["spec_diff_percent"] == pytest.approx((f["c_s"] / f["spec_c_s"] - 1) * 100)


def test_offsets_within_two_sigma_of_the_noise(cfg):
    # the slow drift moves the true offset itself; here it stands still
    sim = _sim(cfg, drift=[0.0])
    doc, _ = _calibrate(cfg, sim, sensors="zero")
    r = doc["result"]
    for got, true, sigma, noise in zip(r["offsets_v"], sim["offsets"], r["noise_v"], sim["noise"]):
        assert abs(got - true) < 2 * noise
        assert sigma == pytest.approx(noise, rel=0.1)
    assert r["sources"]["c_p"] == "nominal"


def test_backlash_hysteresis_detected_and_reported(full, cfg):
    a = full["angle"]
    gap = cfg.sim["backlash"]["gap"]
    assert a["hysteresis_detected"]
    assert a["hysteresis_rad"] == pytest.approx(gap, rel=0.1)
    assert "DETECTED" in format_table(full, None)
    assert summary_json(full, None)["hysteresis_detected"] is True
    assert len(a["points"]) == 14 and {p["direction"] for p in a["points"]} == {1, -1}


def test_no_hysteresis_without_backlash(cfg):
    doc, _ = _calibrate(cfg, _sim(cfg, backlash={"enabled": False}), sensors="angle", samples=50)
    assert not doc["angle"]["hysteresis_detected"]
    assert abs(doc["result"]["c_p"] / TRUE_CP - 1) < 0.005


def test_a_wrongly_set_angle_is_caught_by_the_residual_check(cfg):
    with pytest.raises(C.CalibrationRejected, match=r"residual .* at the point 'hub at 12\.750°"):
        _calibrate(cfg, _sim(cfg), setter_kw={"wrong": {2: math.radians(0.25)}}, sensors="angle",
                   samples=50)


def test_a_wrongly_set_load_is_caught(cfg):
    # point 3 of the strain sequence is the first negative load; the operator hung the wrong weight
    class Heavy(SimFixtureSetter):
        def set(self, point):
            if point.kind == "load" and point.value < 0 and not getattr(self, "done", False):
                self.done = True
                point = C.Point("load", point.value * 1.3)
            super().set(point)

    rig = build_rig(cfg, sim_options=_sim(cfg))
    with rig, pytest.raises(C.CalibrationRejected, match="gauge .* fit rejected"):
        cc.calibrate(rig, Heavy(rig), cc.CalOptions(sensors="strain", samples=50))


def test_deflection_method(cfg):
    doc, _ = _calibrate(cfg, _sim(cfg), sensors="strain", method="deflection", samples=50)
    for got, true in zip(doc["result"]["c_s"], TRUE_CS):
        assert abs(got / true - 1) < 0.01


def test_too_few_angles_refused():
    with pytest.raises(C.CalibrationError, match="at least 5"):
        C.angle_points(0.0, 1.0, 4)


# ---- files -------------------------------------------------------------------------------------

def test_file_round_trip_and_newest_valid(full, cfg, tmp_path):
    path = cc.write(cfg, full, cc.CalOptions(directory=tmp_path))
    assert path.name == f"steel-beam-{full['date']}.yaml"
    cal = cc.load_calibration(path, cfg)
    for key in ("rig", "date", "method", "software", "zero", "angle", "strain", "result"):
        assert key in cal
    assert cal["angle"]["points"][0]["n"] == cfg.calibration.samples
    got, warn = cc.newest_valid(cfg, "sim", tmp_path)
    assert warn is None and got["result"] == cal["result"]


def test_stale_or_missing_calibration(full, cfg, tmp_path):
    import datetime as dt

    got, warn = cc.newest_valid(cfg, "sim", tmp_path)
    assert got is None and "no valid calibration" in warn and "nominal" in warn
    got, warn = cc.newest_valid(cfg, "can", tmp_path)
    assert got is None and "before arming hardware" in warn
    # made on hardware
    cc.write(cfg, dict(full, backend="serial"), cc.CalOptions(directory=tmp_path))
    later = (dt.datetime.fromisoformat(full["created"])
             + dt.timedelta(days=cfg.calibration.max_age_days + 1))
    got, warn = cc.newest_valid(cfg, "can", tmp_path, now=later)
    assert got is None and "stale" in warn


def test_a_calibration_of_the_simulated_rig_never_arms_hardware_nor_the_reverse(full, cfg,
                                                                                 tmp_path):
    path = cc.write(cfg, full, cc.CalOptions(directory=tmp_path))      # backend "sim"
    for backend in ("sim", "emulator"):
        got, warn = cc.newest_valid(cfg, backend, tmp_path)
        assert got is not None and warn is None
    got, warn = cc.newest_valid(cfg, "serial", tmp_path)
    assert got is None
    assert f"{path} was made on the simulated rig (backend 'sim'), not 'serial'" in warn
    assert "before arming hardware" in warn
    hw = tmp_path / "hw"
    cc.write(cfg, dict(full, backend="serial"), cc.CalOptions(directory=hw))
    assert cc.newest_valid(cfg, "serial", hw)[0] is not None
    got, warn = cc.newest_valid(cfg, "sim", hw)
    assert got is None and "was made on hardware (backend 'serial'), not 'sim'" in warn


def _show(path, capsys, rig="steel-beam"):
    code = main(["calibrate", "--rig", rig, "--show", "--file", str(path)])
    err = capsys.readouterr().err.strip()
    return code, err


def test_corrupt_missing_and_other_rig_files_one_error_each(full, cfg, tmp_path, capsys):
    good = cc.write(cfg, full, cc.CalOptions(directory=tmp_path))
    corrupt = tmp_path / "corrupt.yaml"
    corrupt.write_text("rig: steel-beam\nresult: {c_p: [1, 2\n")
    other = tmp_path / "other.yaml"
    doc = copy.deepcopy(full)
    doc["rig"] = "solar-panel"
    results.write_atomic(other, doc)
    truncated = tmp_path / "truncated.yaml"
    truncated.write_text(good.read_text().split("result:")[0])
    cases = {corrupt: "not valid YAML", tmp_path / "missing.yaml": "no such calibration file",
             other: "rig 'solar-panel', not of 'steel-beam'", truncated: "result is missing"}
    for path, text in cases.items():
        code, err = _show(path, capsys)
        assert code == 2, (path, err)
        assert text in err and len(err.splitlines()) == 1, err
        assert "Traceback" not in err
    # a corrupt newest file is skipped (and named) in favour of the last valid one
    corrupt.rename(tmp_path / "steel-beam-2999-01-01.yaml")
    got, warn = cc.newest_valid(cfg, "sim", tmp_path)
    assert got["file"] == str(good) and "2999-01-01" in warn


def test_aborted_calibration_leaves_the_previous_file_untouched(full, cfg, tmp_path):
    path = cc.write(cfg, full, cc.CalOptions(directory=tmp_path))
    before = path.read_bytes()
    answers = iter(["", "", "", "r", "", "", "q"])     # redo the 2nd point, then abort
    asked = []

    def ask(prompt):
        asked.append(prompt)
        return next(answers)

    rig = build_rig(cfg, sim_options=_sim(cfg))
    sim_setter = SimFixtureSetter(rig)

    class Operator(C.OperatorSetter):       # the operator's hands are the sim fixture
        def set(self, point):
            super().set(point)
            sim_setter.set(point)

    with rig, pytest.raises(C.Aborted):
        cc.calibrate(rig, Operator(ask=ask), cc.CalOptions(sensors="angle", samples=20))
    assert sum("redoes" in a for a in asked) == 3 and "approaching from below" in asked[0]
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_failed_write_leaves_the_previous_file_untouched(full, cfg, tmp_path, monkeypatch):
    path = cc.write(cfg, full, cc.CalOptions(directory=tmp_path))
    before = path.read_bytes()

    def broken(data, fh, dumper=None):
        fh.write("rig: steel-beam\n")
        raise OSError("disk full")

    monkeypatch.setattr(results, "_dump", broken)
    with pytest.raises(OSError):
        cc.write(cfg, full, cc.CalOptions(directory=tmp_path))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


# ---- the command -------------------------------------------------------------------------------

def test_cli_json_then_show(tmp_path, capsys):
    code = main(["calibrate", "--rig", "steel-beam", "--yes", "--dir", str(tmp_path), "--json",
                 "--samples", "50"])
    out, err = capsys.readouterr()
    assert code == 0, err
    obj = json.loads(out)
    for key in ("c_p", "c_p_se", "c_s", "c_s_se", "offsets_v", "offsets_se_v", "file"):
        assert key in obj
    assert len(obj["c_s"]) == 3 and len(obj["offsets_v"]) == 4
    assert (tmp_path / obj["file"].split("/")[-1]).is_file()
    assert "angle" in err and "strain" in err          # the progress display
    true_cp = config.load("steel-beam").sim["true_c_p"]
    assert abs(obj["c_p"] / true_cp - 1) < 0.005
    assert main(["calibrate", "--rig", "steel-beam", "--show", "--dir", str(tmp_path)]) == 0
    shown = capsys.readouterr().out
    assert "c_p [MU/rad]" in shown and obj["file"] in shown
    assert main(["calibrate", "--rig", "solar-panel", "--show", "--dir", str(tmp_path)]) == 2
    assert "no valid calibration of solar-panel" in capsys.readouterr().err


def test_cli_refusals(tmp_path, capsys):
    assert main(["calibrate", "--rig", "steel-beam", "--yes", "--points", "4", "--dir",
                 str(tmp_path)]) == 2
    assert "--points must be >= 5" in capsys.readouterr().err
    # stdin is not a tty
    assert main(["calibrate", "--rig", "steel-beam", "--dir", str(tmp_path)]) == 2
    assert "--yes" in capsys.readouterr().err
    assert main(["calibrate", "--rig", "steel-beam", "--yes", "--sensor", "angle", "--points", "5",
                 "--samples", "100",
                    "--dir", str(tmp_path), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["sources"]["c_s"] == "nominal"       # a partial run keeps what it did not measure
    assert list(tmp_path.iterdir())


def test_calibration_package_imports_only_drivers():
    code = ("import sys, calibration, calibration.results, calibration.sampling; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('labrig',)))")
    out = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"


# ---- the slew uses it --------------------------------------------------------------------------

def _slew(cfg, sim, cal):
    from labrig.control import design
    from labrig.control.law import LawOptions
    from labrig.loop import SlewLoop, SlewOptions

    rig = build_rig(cfg, sim_options=sim)
    cc.apply_calibration(rig, cal)
    duration, last = 6.0, []

    def hook(loop, tick):
        tr = rig.sim.truth()
        if tr.t > duration - 1.0:
            last.append(tr.theta)

    opts = SlewOptions(target=cfg.controller.slew_angle, realtime=False, duration=duration,
                       record_root=None,
                       install_signals=False, calibration=cal, on_tick=hook,
                       law=LawOptions(gains="paper", feedback="angle"))
    result = SlewLoop(rig, design(cfg), opts).run()
    assert result.exit_code == 0, result.exit_status
    assert not any("no calibration" in w for w in result.warnings)
    # the hub rattles inside the gear backlash (±0.1°) while the beam rings: judge the mean over
    # the last second
    return math.degrees(float(np.mean(last)) - cfg.controller.slew_angle)


def test_slew_with_stale_calibration_misses_then_lands_after_calibrate(full, cfg):
    sim = _sim(cfg)
    stale = copy.deepcopy(full)
    # an old, wrong c_p
    stale["result"].update(c_p=cfg.signal_chain.c_p, c_s=list(cfg.signal_chain.c_s))
    miss = _slew(cfg, sim, stale)
    assert abs(miss) > 1.0
    landed = _slew(cfg, sim, full)
    assert abs(landed) < 0.2
