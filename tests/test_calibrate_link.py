"""Calibrating over the link (issue 13): the emulated device calibrated through its fixture, a
person's pauses at the prompts held safe, what each calibration may arm, and the environment's
failures (a silent port, a device serving another rig) as one line and exit 2.

The devices here are real processes or threads on pseudo-terminals (labrig.sim.emulator), so these
run in real time; the rigs use the fewest points the procedures allow."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
import tty

import pytest
import yaml
from wait_helpers import end_by_signal

import calibration as C
from labrig import calibrations as cc
from labrig import config
from labrig.cli import main
from labrig.commands import calibrate as calibrate_cmd
from labrig.rig import build_rig
from labrig.sim import emulator
from labrig.sim.daq import RigSim
from labrig.sim.setter import SimFixtureSetter

# with --points 5 --samples 100
QUICK = {"zero_samples": 100, "settle_samples": 5, "strain_steps": 1}


def _quick_rig(tmp_path, name: str = "steel-beam",
               wiring: dict | None = None) -> tuple[config.RigConfig, str]:
    """The shipped rig with the fewest calibration points, as a rig file (same name: the device
    serves it); ``wiring``: keys of its wiring section replaced."""
    doc = config.load(name).to_dict()
    doc["calibration"].update(QUICK)
    doc["wiring"].update(wiring or {})
    path = tmp_path / f"{name}-quick.yaml"
    path.write_text(yaml.safe_dump(doc))
    return config.load(path), str(path)


def _no_drift(cfg) -> dict:
    # A person's 30-s pause lets the slow amplifier drift move the pot's offset by more than the
    # fit's residual limit: a real calibration's problem, not the link's. Off here, noise kept.
    return {**cfg.sim, "drift": [0.0]}


@pytest.fixture
def device():
    """spawn(cfg) → the emulated device's port (a child process on a pty), ended afterwards."""
    procs = []

    def start(cfg, **kw):
        dev = emulator.spawn(cfg, **kw)
        procs.append(dev)
        return dev.port

    yield start
    for dev in procs:
        dev.close()


@pytest.fixture
def bench():
    """A device that is not an emulator (its INFO lacks the EMULATED flag: hardware to the host),
    served by the simulated rig from a thread of this process on a pty; yields its port."""
    served = []

    def start(name: str = "steel-beam"):
        sim = RigSim(config.load(name), realtime=True)
        master, slave, port = emulator.open_pty()
        emu = emulator.DeviceEmulator(sim, master, name="bench µC")
        emu._info = dataclasses.replace(emu._info, emulated=False)
        stop = threading.Event()

        def serve():
            while not stop.is_set():
                emu.serve(until=time.monotonic() + 0.1)

        t = threading.Thread(target=serve, daemon=True)
        t.start()
        served.append((stop, t, master, slave))
        return port, emu

    yield start
    for stop, t, master, slave in served:
        stop.set()
        t.join(5)
        os.close(master)
        os.close(slave)


def _slew(rig_arg: str, port: str, capsys, *extra: str) -> tuple[int, dict | None, str]:
    code = main(["slew", "--rig", rig_arg, "--backend", "serial", "--port", port, "--duration",
                 "0.5",
                 "--no-record", "--rerun", "off", "--json", *extra])
    cap = capsys.readouterr()
    return code, (json.loads(cap.out) if cap.out.strip() else None), cap.err


def _armed(code: int, out: dict | None) -> bool:
    """The slew armed and ran: ticks counted, ended ok (or by a watchdog or the sample-age bound of
    a loaded machine's real-time link, which still end at 0 V: the emulator's own tests cover
    that)."""
    return (out is not None and out["loop"]["ticks"] > 0
            and out["exit_status"] in ("ok", "loop_watchdog", "device_watchdog", "stale_sample")
            and code in (0, 3))


# ---- must show: a person's pauses, and what the result arms ------------------------------------

class Hands(C.OperatorSetter):
    """The operator's prompts, whose answers come from ``Person``; it knows the point prompted
    for."""

    point: C.Point | None = None

    def set(self, point):
        self.point = point
        super().set(point)


class Person:
    """At each prompt: puts the emulated rig at the prompted point through the fixture message (as
    a person turns the hub, hangs the weight), takes ``pause`` s (``long`` s at prompt ``long_at``),
    answers Enter."""

    def __init__(self, rig, pause: float = 0.6, long: float = 10.0, long_at: int = -1) -> None:
        self.rig, self.pause, self.long, self.long_at = rig, pause, long, long_at
        self.hands: Hands | None = None
        self.prompts = 0

    def __call__(self, text: str) -> str:
        if text.startswith("set "):
            p = self.hands.point
            self.rig.daq.fixture(p.kind, p.value, p.direction)
        time.sleep(self.long if self.prompts == self.long_at else self.pause)
        self.prompts += 1
        return ""


def _by_hand(rig, person: Person, sensors: str) -> dict:
    hands = Hands(ask=person, hold=lambda: calibrate_cmd.keep_safe(rig))
    person.hands = hands
    with rig:
        doc = cc.calibrate(rig, hands, cc.CalOptions(sensors=sensors, points=5, samples=100),
                           backend="serial",
                           device=cc.device_record(rig.daq.info))
        rig.daq.fixture("release")                  # the person takes the clamp and the load off
    return doc


def test_a_person_pausing_at_every_prompt_calibrates_over_the_link_and_only_the_full_result_arms(
        tmp_path, device, capsys):
    # The device's watchdog at 0.5 s, not 50 ms: on this VM the emulated device itself stalls now
    # and then, and computes its backlog of samples faster than the host's keep-alives can answer
    # them, which a 50-ms watchdog counts against the host. The pauses tested (0.6 s at every
    # prompt, 10 s at one) are longer than 0.5 s: without the hold, each would trip it.
    cfg, rig_file = _quick_rig(tmp_path, wiring={"watchdog": 0.5, "loop_watchdog": 0.2,
                                                 "max_sample_age": 0.2})
    port = device(cfg, sim_options=_no_drift(cfg), fixture=True)
    rig = build_rig(cfg, "serial", port=port, realtime=True)

    # A zero-only calibration over the link: c_p and c_s stay nominal, so it does not arm hardware.
    zero = _by_hand(rig, Person(rig), "zero")
    assert zero["result"]["sources"] == {"c_p": "nominal", "c_s": "nominal",
                                         "offsets_v": "this run"}
    # into the per-user data directory (a tmp dir here)
    cc.write(cfg, zero, cc.CalOptions())
    code, out, err = _slew(rig_file, port, capsys)
    assert code == 2 and out is None
    assert "did not fit c_p and c_s" in err and len(err.strip().splitlines()) == 1, err
    assert f"`labrig calibrate --rig {rig_file} --backend serial --port {port}`" in err

    # The whole calibration, 0.6 s at every prompt and 10 s at one amid the angle sweep.
    person = Person(rig, long_at=9)
    full = _by_hand(rig, person, "all")
    # set + review of the rest, 10 angles, 5 strain points
    assert person.prompts == 2 * (1 + 2 * 5 + 5)
    r = full["result"]
    # the sim's true constants
    assert abs(r["c_p"] / cfg.sim["true_c_p"] - 1) < 0.005
    assert all(abs(c / t - 1) < 0.01 for c, t in zip(r["c_s"], cfg.sim["true_c_s"]))
    assert full["backend"] == "serial" and full["device"]["emulated"] is True
    # the same day's file: replaces the zero-only one
    cc.write(cfg, full, cc.CalOptions())
    code, out, err = _slew(rig_file, port, capsys)
    assert _armed(code, out), (code, err)


def test_the_readme_walkthrough_emulate_calibrate_slew(tmp_path, capsys):
    # labrig emulate → labrig calibrate --backend serial --port P --yes
    #                → labrig slew --backend serial --port P
    proc = subprocess.Popen([sys.executable, "-m", "labrig.cli", "emulate", "--rig", "steel-beam"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        port = proc.stdout.readline().split(" on ")[1].split(":")[0]
        assert main(["calibrate", "--rig", "steel-beam", "--backend", "serial", "--port", port,
                     "--yes",
                     "--points", "5", "--samples", "100", "--json"]) == 0
        cap = capsys.readouterr()
        made = json.loads(cap.out)
        assert "fixture" not in cap.err and os.path.dirname(made["file"]).endswith("calibrations")
        doc = cc.load_calibration(made["file"], config.load("steel-beam"))
        assert doc["backend"] == "serial" and doc["device"] == {"name": "labrig emulator",
                                                                "rig": "steel-beam",
                                                                "emulated": True, "protocol": 2}
        code, out, err = _slew("steel-beam", port, capsys)
        assert _armed(code, out), (code, err)
    finally:
        end_by_signal(proc, signal.SIGINT, 10)


def test_calibrate_backend_emulator_yes_records_the_emulator_and_arms_only_the_simulated_backends(  # noqa: E501
        capsys):
    cfg = config.load("steel-beam")
    assert main(["calibrate", "--rig", "steel-beam", "--backend", "emulator", "--yes", "--points",
                 "5",
                 "--samples", "100", "--sensor", "angle", "--json"]) == 0
    made = json.loads(capsys.readouterr().out)
    assert abs(made["c_p"] / cfg.sim["true_c_p"] - 1) < 0.005
    doc = cc.load_calibration(made["file"], cfg)
    assert doc["backend"] == "emulator" and doc["device"]["emulated"] is True
    for backend in ("emulator", "sim"):
        assert cc.newest_valid(cfg, backend)[0]["file"] == made["file"]
    got, why = cc.newest_valid(cfg, "serial")
    assert got is None and "was made on the simulated rig (backend 'emulator'), not 'serial'" in why


# ---- which calibration arms which device -------------------------------------------------------

def test_an_emulated_devices_calibration_never_arms_hardware_nor_the_reverse(tmp_path):
    cfg = config.load("steel-beam")
    base = {"format": 1, "rig": "steel-beam", "date": "2026-12-01",
            "created": "2026-12-01T10:00:00+00:00",
            "backend": "serial", "result": {"c_p": 0.17, "c_s": [2.6] * 3, "offsets_v": [0.0] * 4,
                                            "sources": {"c_p": "this run", "c_s": "this run"}}}
    emulated = {**base,
                "device": {"name": "labrig emulator", "rig": "steel-beam", "emulated": True}}
    hardware = {**base, "device": {"name": "µC", "rig": "steel-beam", "emulated": False}}
    import datetime as dt

    when = dt.datetime(2026, 12, 2, tzinfo=dt.timezone.utc)
    for doc, made_on in ((emulated, "an emulated device"), (hardware, "hardware")):
        d = tmp_path / made_on.replace(" ", "-")
        cc.write(cfg, doc, cc.CalOptions(directory=d))
        same = {"emulated": doc["device"]["emulated"], "name": "x"}
        other = {"emulated": not doc["device"]["emulated"], "name": "x"}
        assert cc.newest_valid(cfg, "serial", d, when, device=same)[0] is not None
        got, why = cc.newest_valid(cfg, "serial", d, when, device=other)
        assert got is None and f"was made on {made_on}, the device now attached is" in why


# ---- a person's answers: n, q, Ctrl-C, a pause at the confirmation -----------------------------

def _script(answers, pause: float = 0.0):
    it = iter(answers)

    def ask(text):
        time.sleep(pause)
        a = next(it)
        if isinstance(a, BaseException):
            raise a
        return a

    return ask


def test_n_at_the_confirmation_is_one_line_exit_2_and_nothing_written(monkeypatch, capsys,
                                                                      labrig_data_dir):
    monkeypatch.setattr(sys.stdin, "isatty", lambda: True, raising=False)
    monkeypatch.setattr(calibrate_cmd, "_ask", _script(["n"]))
    assert main(["calibrate", "--rig", "steel-beam"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: labrig calibrate: not confirmed; nothing written"
    assert not any(labrig_data_dir.rglob("*.yaml"))


def test_a_pause_at_the_confirmation_and_q_at_an_operator_prompt_on_hardware(bench, monkeypatch,
                                                                             capsys,
                                                                             labrig_data_dir):
    # Hardware (a device without a fixture): the operator's prompts. Half a second (ten watchdog
    # times) at the confirmation and at the first point, then q at the review: aborted, not stopped
    # by the device watchdog.
    port, emu = bench()
    monkeypatch.setattr(calibrate_cmd, "_ask", _script(["y", "", "q"], pause=0.5))
    assert main(["calibrate", "--rig", "steel-beam", "--backend", "serial", "--port", port]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "error: labrig calibrate: aborted by the operator; nothing written", err
    assert not any(labrig_data_dir.rglob("*.yaml"))
    assert emu.ignored == 0                          # no FIXTURE was ever sent to it
    assert emu.sim.outputs.ao == (0.0,) and not emu.sim.outputs.amplifier_live


def test_ctrl_c_at_an_operator_prompt_is_still_130(bench, monkeypatch, capsys):
    port, emu = bench()
    monkeypatch.setattr(calibrate_cmd, "_ask", _script([KeyboardInterrupt()]))
    assert main(["calibrate", "--rig", "steel-beam", "--backend", "serial", "--port", port,
                 "--yes"]) == 130
    assert capsys.readouterr().err.strip().splitlines()[-1] == "interrupted"
    assert not emu.sim.outputs.amplifier_live


def test_yes_on_hardware_still_asks_the_operator_for_every_point(bench, monkeypatch, capsys):
    port, _ = bench()
    asked = []

    def ask(text):
        asked.append(text)
        return "q"

    monkeypatch.setattr(calibrate_cmd, "_ask", ask)
    assert main(["calibrate", "--rig", "steel-beam", "--backend", "serial", "--port", port,
                 "--yes"]) == 2
    assert len(asked) == 1 and asked[0].startswith("set hub at 0°, beam unloaded and at rest")


# ---- the environment: a silent port, another rig's device --------------------------------------

@pytest.fixture
def silent_port():
    """A pty whose other end is kept open and never answers."""
    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        yield os.ttyname(slave)
    finally:
        os.close(master)
        os.close(slave)


def test_a_silent_port_is_one_line_exit_2_the_same_from_calibrate_and_slew(silent_port,
                                                                           labrig_data_dir, capsys):
    assert main(["calibrate", "--rig", "steel-beam", "--backend", "serial", "--port", silent_port,
                 "--yes"]) == 2
    cal_err = capsys.readouterr().err.strip()
    code, out, slew_err = _slew("steel-beam", silent_port, capsys)
    assert code == 2 and out is None
    slew_err = slew_err.strip()
    assert cal_err == slew_err == (f"error: serial rig: no labrig device answered on {silent_port} "
                                   "within 2 s")
    assert not any(labrig_data_dir.rglob("*.yaml"))


def test_a_device_serving_another_rig_is_link_protocol_exit_2(device, capsys):
    port = device(config.load("steel-beam"))
    code, out, err = _slew("solar-panel", port, capsys)
    assert code == 2 and out is None
    want = (f"serial rig: the device on {port} (labrig emulator) serves rig 'steel-beam', the rig "
            "file is "
            "'solar-panel'")
    assert err.strip() == f"error: link_protocol: {want} (never armed)"
    assert main(["calibrate", "--rig", "solar-panel", "--backend", "serial", "--port", port,
                 "--yes"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: labrig calibrate: link_protocol: {want}; nothing written"


# ---- the slew's lookup: both directories, --calibration FILE, the warning before the run -------

def test_the_newest_over_both_directories_is_chosen(tmp_path, monkeypatch, labrig_data_dir,
                                                    full_sim_cal):
    cfg = config.load("steel-beam")
    monkeypatch.chdir(tmp_path)
    older = dict(full_sim_cal, created="2026-12-01T08:00:00+00:00", date="2026-12-01")
    newer = dict(full_sim_cal, created="2026-12-02T08:00:00+00:00", date="2026-12-02")
    # the rig file's
    cc.write(cfg, newer, cc.CalOptions(directory=tmp_path / cfg.calibration.directory))
    # the user's
    cc.write(cfg, older, cc.CalOptions())
    import datetime as dt

    when = dt.datetime(2026, 12, 3, tzinfo=dt.timezone.utc)
    got, _ = cc.newest_valid(cfg, "sim", now=when)
    assert got["created"] == newer["created"] and got["file"].startswith("calibrations/")
    cc.write(cfg, dict(full_sim_cal, created="2026-12-02T09:00:00+00:00", date="2026-12-02"),
             cc.CalOptions())
    got, _ = cc.newest_valid(cfg, "sim", now=when)
    # an hour newer, in the user's directory
    assert got["file"].startswith(str(labrig_data_dir))


def test_the_user_data_directory(monkeypatch, tmp_path):
    monkeypatch.setenv("LABRIG_DATA_DIR", str(tmp_path / "mine"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert cc.user_calibration_dir() == tmp_path / "mine" / "calibrations"
    monkeypatch.delenv("LABRIG_DATA_DIR")
    assert cc.user_calibration_dir() == tmp_path / "xdg" / "labrig" / "calibrations"
    monkeypatch.setenv("XDG_DATA_HOME", "relative/ignored")     # the XDG spec: absolute paths only
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    home = tmp_path / "home"
    assert cc.user_calibration_dir() == home / ".local" / "share" / "labrig" / "calibrations"


@pytest.fixture(scope="module")
def full_sim_cal():
    cfg = config.load("steel-beam")
    rig = build_rig(cfg)
    with rig:
        return cc.calibrate(rig, SimFixtureSetter(rig), cc.CalOptions(points=5, samples=100))


def test_slew_calibration_file_is_validated_like_any_other(tmp_path, full_sim_cal, capsys):
    cfg = config.load("steel-beam")
    good = cc.write(cfg, full_sim_cal, cc.CalOptions(out=tmp_path / "good.yaml"))
    hw = cc.write(cfg, dict(full_sim_cal, backend="serial"),
                  cc.CalOptions(out=tmp_path / "hw.yaml"))
    other = cc.write(cfg, dict(full_sim_cal, rig="solar-panel"),
                     cc.CalOptions(out=tmp_path / "other.yaml"))
    (tmp_path / "bad.yaml").write_text("rig: [")
    run = ["slew", "--rig", "steel-beam", "--virtual", "--duration", "0.3", "--no-record", "--json",
           "--calibration"]
    assert main([*run, str(good)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert not any("calibration" in w for w in out.get("warnings", []))
    for path, needle in ((hw, "was made on hardware (backend 'serial'), not 'sim'"),
                         (other, "is a calibration of rig 'solar-panel', not of 'steel-beam'"),
                         (tmp_path / "bad.yaml", "not valid YAML"),
                         (tmp_path / "none.yaml", "no such calibration file")):
        assert main([*run, str(path)]) == 2
        err = capsys.readouterr().err.strip()
        assert needle in err and len(err.splitlines()) == 1 and "Traceback" not in err, err


def test_the_missing_calibration_warning_comes_before_arming_and_names_the_fix(monkeypatch, capsys):
    from labrig.rig import Rig

    seen = []
    real_enable = Rig.enable

    def enable(self):
        seen.append(capsys.readouterr().err)          # what was on stderr when the motor went live
        real_enable(self)

    monkeypatch.setattr(Rig, "enable", enable)
    assert main(["slew", "--rig", "steel-beam", "--virtual", "--duration", "0.3",
                 "--no-record"]) == 0
    assert seen and "nominal constants" in seen[0]
    assert "`labrig calibrate --rig steel-beam --yes`" in seen[0]
    # and not a second time after the run
    assert "nominal constants" not in capsys.readouterr().err


def test_a_write_that_cannot_be_made_is_one_line_exit_2(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert main(["calibrate", "--rig", "steel-beam", "--yes", "--sensor", "zero", "--dir",
                 str(blocker / "sub")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"error: labrig calibrate: cannot write {blocker / 'sub'}/")
    assert err[-1].endswith("; nothing written")


def test_a_zero_only_file_is_still_shown(tmp_path, capsys):
    cfg = config.load("steel-beam")
    doc = {"format": 1, "rig": "steel-beam", "date": "2026-12-01",
           "created": "2026-12-01T10:00:00+00:00",
           "backend": "serial", "result": {"c_p": 0.17, "c_s": [2.64] * 3, "offsets_v": [0.0] * 4,
                                           "sources": {"c_p": "nominal", "c_s": "nominal",
                                                       "offsets_v": "this run"}}}
    cc.write(cfg, doc, cc.CalOptions(directory=tmp_path))
    assert main(["calibrate", "--rig", "steel-beam", "--backend", "serial", "--show", "--dir",
                 str(tmp_path)]) == 0
    assert "nominal" in capsys.readouterr().out
    got, why = cc.newest_valid(cfg, "serial", tmp_path)
    assert got is None and "did not fit c_p and c_s" in why
    assert ("`labrig calibrate --rig steel-beam --backend serial --port PATH` before arming "
            "hardware") in why
