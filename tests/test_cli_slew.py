"""`labrig slew` on the command line: the JSON object, the screen, and bad input (exit 2, one
line)."""

import json
import sys

import pytest

from labrig.cli import main
from labrig.record import load

KEYS = {"target_deg", "final_angle_deg", "overshoot_deg", "settling_time_s", "peak_root_strain",
        "residual_rms_root_strain", "peak_command_v", "interlocks", "exit_status", "loop",
        "record_dir"}


def test_slew_json_and_recording(tmp_path, capsys):
    code = main(["slew", "--rig", "steel-beam", "--virtual", "--duration", "2", "--record",
                 str(tmp_path), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and KEYS <= set(out)
    assert set(out["loop"]) >= {"ticks", "overruns", "period_error_us"}
    assert set(out["loop"]["period_error_us"]) == {"p50", "p99", "max"}
    assert out["loop"]["ticks"] == 2000 and out["target_deg"] == pytest.approx(45.0, abs=1e-4)
    run = load(out["record_dir"])
    # every tick + the final 0 V row
    assert run.meta["exit_status"] == "ok" and run.n_rows == 2001
    assert run["command_v"][-1] == 0.0 and not run["amp_enabled"][-1]


def test_slew_screen(tmp_path, capsys):
    assert main(["slew", "--rig", "steel-beam", "--virtual", "--duration", "1", "--no-record",
                 "--deg", "20"]) == 0
    cap = capsys.readouterr()
    for word in ("final angle", "overshoot", "settling", "peak root strain", "residual vibration",
                 "peak |e_a|",
                 "interlocks", "period error"):
        assert word in cap.out
    # the simulated rig runs uncalibrated, with a warning
    assert "nominal constants" in cap.err


@pytest.mark.parametrize("argv,needle", [
    (["slew", "--rate", "-1"], "--rate must be > 0, got -1.0"),
    (["slew", "--rate", "1e6"], "--rate must be at most 10000, got 1e+06"),
    (["slew", "--duration", "1e7"], "--duration must be at most 3600, got 1e+07"),
    (["slew", "--time", "1e308"], "--time must be at most 3600, got 1e+308"),
    (["slew", "--deg", "nan"], "--deg must be a finite angle, got nan"),
    (["slew", "--time", "0"], "--time must be > 0, got 0.0"),
    (["slew", "--time", "0.1"], "--time must be longer than controller.terminal_freeze"),
    (["slew", "--backend", "usb"],
     "backend 'usb' is not available (available: sim, emulator, serial, can, can-emulator)"),
    (["slew", "--rig", "nope"], "no such rig"),
    (["slew", "--rig", "steel-beam", "--deg", "80", "--virtual", "--no-record"],
     "outside the soft limits"),
    (["slew", "--time-varying", "--torque-shaping", "--virtual", "--no-record"],
     "cannot be combined"),
    (["slew", "--gains", "paper", "--time-varying", "--virtual", "--no-record"],
     "needs the design's gains"),
    (["slew", "--overrun-limit", "0"], "--overrun-limit must be >= 1"),
])
def test_bad_slew_arguments_exit_2_with_one_line(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err
    assert "Traceback" not in err and err.strip().count("\n") <= 1


def test_slew_streams_to_an_rrd_file_and_view_replays_it(tmp_path, capsys):
    rrd = tmp_path / "live.rrd"
    assert main(["slew", "--rig", "steel-beam", "--virtual", "--duration", "1", "--record",
                 str(tmp_path / "runs"),
                 "--rerun", f"save={rrd}", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["stream_drops"] == 0 and rrd.stat().st_size > 0
    replay = tmp_path / "replay.rrd"
    assert main(["view", out["record_dir"], "--save", str(replay)]) == 0
    assert replay.stat().st_size > 0
    assert main(["view", str(tmp_path / "nope"), "--save", str(replay)]) == 2
    assert main(["slew", "--rerun", "bogus", "--virtual", "--no-record"]) == 2



def test_spin_option_sets_the_pacing_and_bad_values_are_one_line_exit_2(capsys, tmp_path):
    from rig_helpers import loose_rig_file  # a busy machine's stalls are not this test's matter

    code = main(["slew", "--rig", str(loose_rig_file(tmp_path)), "--spin", "full", "--duration",
                 "0.2",
                 "--no-record", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["loop"]["spin_s"] == pytest.approx(1e-3) and out["loop"]["realtime"]
    for bad in ("abc", "-1", "nan"):
        assert main(["slew", "--spin", bad, "--virtual", "--no-record"]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and "--spin" in err and repr(bad) in err


def test_sigterm_outside_the_armed_loop_exits_130(monkeypatch, capsys):
    # While the rig is being built (or the design computed, or the report written) the loop's own
    # handler is not installed: SIGTERM is still an interruption, exit 130, not a kill.
    import os
    import signal

    from labrig import config

    real_load = config.load

    def load_then_sigterm(rig):
        cfg = real_load(rig)
        os.kill(os.getpid(), signal.SIGTERM)
        return cfg

    monkeypatch.setattr(config, "load", load_then_sigterm)
    before = signal.getsignal(signal.SIGTERM)
    assert main(["slew", "--rig", "steel-beam", "--virtual", "--no-record"]) == 130
    assert capsys.readouterr().err.strip() == "terminated"
    assert signal.getsignal(signal.SIGTERM) is before          # main puts the old handler back


# ---------------------------------------------------------------- the environment is input too


def _no_rig(monkeypatch):
    """Make building the rig a test failure: the checks below must come before it."""
    import labrig.rig

    def refuse(*a, **k):
        raise AssertionError("the rig was built before the bad environment was refused")

    monkeypatch.setattr(labrig.rig, "build_rig", refuse)


def _one_line(err: str) -> str:
    assert "Traceback" not in err and err.count("\n") == 1 and err.startswith("error: "), err
    return err.strip()


@pytest.mark.parametrize("case", ["proc", "file", "under_file"])
@pytest.mark.parametrize("as_json", [False, True])
def test_a_bad_recording_root_is_one_line_exit_2_before_anything_is_built(tmp_path, monkeypatch,
                                                                          capsys, case,
                                                                          as_json):
    afile = tmp_path / "afile"
    afile.write_text("")
    root, why = {"proc": ("/proc/nope", "cannot be created: No such file or directory"),
                 "file": (str(afile), "a file is in the way"),
                 "under_file": (str(afile / "runs"), "a file is in the way")}[case]
    if case == "proc" and not sys.platform.startswith("linux"):
        pytest.skip("/proc is Linux's")
    _no_rig(monkeypatch)
    argv = (["slew", "--virtual", "--record", root, "--rerun", "off"]
            + (["--json"] if as_json else []))
    assert main(argv) == 2
    cap = capsys.readouterr()
    # nothing half-printed, with --json or without
    assert cap.out == ""
    line = _one_line(cap.err)
    assert f"--record {root}: " in line and why in line


def _busy_port():
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    return s, s.getsockname()[1]


def test_what_the_live_view_needs_is_checked_before_anything_is_built(tmp_path, monkeypatch,
                                                                      capsys):
    _no_rig(monkeypatch)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    base = ["slew", "--virtual", "--no-record", "--json"]
    holder, port = _busy_port()
    with holder:
        cases = [
            (["--rerun", "save=/nonexistent/x.rrd"],
             "--rerun save /nonexistent/x.rrd: the directory /nonexistent "
                                                      "does not exist"),
            (["--rerun", f"save={tmp_path}"], "is a directory, not a file"),
            (["--rerun", f"serve={port}"],
             f"--rerun serve={port}: cannot listen on 127.0.0.1:{port}: "
                                           "Address already in use"),
            (["--rerun", "serve=99999"], "needs a port number"),
        ]
        if sys.platform.startswith("linux"):
            cases.append((["--rerun", "spawn"], "no display to open a viewer on"))
        for extra, needle in cases:
            assert main(base + extra) == 2, extra
            cap = capsys.readouterr()
            assert cap.out == "" and needle in _one_line(cap.err), (extra, cap.err)
    assert list(tmp_path.iterdir()) == []                  # the probes left nothing behind


def test_a_virtual_run_never_waits_for_a_viewer_it_is_replayed_afterwards(tmp_path, monkeypatch,
                                                                          capsys):
    # With a display (here only pretended), spawn is the default sink. A virtual run is sent to the
    # viewer from its recording by `labrig view` in a process of its own, started after the run:
    # no live stream (no viewer waited for), one detached command.
    import subprocess

    import labrig.live
    import labrig.replay

    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.delenv("CI", raising=False)
    started = []

    class FakePopen:
        def __init__(self, argv, **kw):
            started.append((argv, kw))

    def no_stream(*a, **k):
        raise AssertionError("a virtual run with a recording streamed live (and would wait for the "
                             "viewer)")

    monkeypatch.setattr(labrig.replay.subprocess, "Popen", FakePopen)
    monkeypatch.setattr(labrig.live, "build_stream", no_stream)
    assert main(["slew", "--rig", "steel-beam", "--virtual", "--duration", "0.3", "--record",
                 str(tmp_path / "runs"),
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(started) == 1
    argv, kw = started[0]
    assert argv == [sys.executable, "-m", "labrig.cli", "view", out["record_dir"]]
    assert kw["start_new_session"]
    assert kw["stdin"] == kw["stdout"] == kw["stderr"] == subprocess.DEVNULL
    # the command is a working `labrig view` of that run (here into a file: there is no display)
    monkeypatch.undo()
    rrd = tmp_path / "replay.rrd"
    done = subprocess.run(argv + ["--save", str(rrd)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert f"{load(out['record_dir']).n_rows} rows of" in done.stderr and rrd.stat().st_size > 0


def test_a_virtual_run_without_a_recording_streams_live(tmp_path, monkeypatch, capsys):
    import labrig.live
    import labrig.replay

    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.delenv("CI", raising=False)
    asked = []
    monkeypatch.setattr(labrig.live, "build_stream", lambda spec, *a, **k: asked.append(spec))
    monkeypatch.setattr(labrig.replay, "replay_detached", lambda d: asked.append(("replay", d)))
    assert main(["slew", "--rig", "steel-beam", "--virtual", "--duration", "0.2", "--no-record",
                 "--json"]) == 0
    # the default sink (spawn), streamed; no replay
    assert asked == [None]


def test_emulate_spin_is_milliseconds_like_slews(monkeypatch, capsys):
    from labrig.sim import emulator

    got = []
    monkeypatch.setattr(emulator, "serve_on_new_pty", lambda rig, seed=None,
                        spin_s=None: got.append(spin_s) or 0)
    assert main(["emulate", "--spin", "0.2"]) == 0
    assert main(["emulate"]) == 0
    assert got == [pytest.approx(2e-4), emulator.SPIN_S]
    for bad in ("abc", "-1", "nan", "full", "inf"):
        assert main(["emulate", "--spin", bad]) == 2
        line = _one_line(capsys.readouterr().err)
        assert line == f"error: labrig emulate: --spin must be milliseconds >= 0, got {bad!r}"


def test_every_command_defaults_to_the_solar_panel(capsys):
    from labrig.cli import _parser

    p = _parser()
    for argv in (["design"], ["slew"], ["calibrate"], ["emulate"]):
        assert p.parse_args(argv).rig == "solar-panel", argv
    assert main(["design", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["rig"] == "solar-panel"


@pytest.mark.parametrize("command", ["slew", "design"])
def test_feedback_is_explained_in_the_help(command, capsys):
    with pytest.raises(SystemExit) as done:
        main([command, "--help"])
    assert done.value.code == 0
    text = " ".join(capsys.readouterr().out.split())      # argparse wraps lines
    i = text.rindex("--feedback {angle,angle+root,all}")      # the options list, after the usage
    help_text = text[i:i + 400]
    for words in ("angle, the hub angle alone", "angle+root, the angle and the root strain gauge",
                  "all, the angle and every strain gauge",
                  "default: the rig file's controller.feedback"):
        assert words in help_text, words


def test_warnings_of_every_package_are_one_line_each_while_a_command_runs(monkeypatch, capsys):
    # Operator warnings are logging records (labrig.*, drivers.*, calibration.*): while a command
    # runs, the CLI prints each on stderr as `warning: <text>`, and removes its handler after.
    import logging

    from labrig.commands import design

    real = design.run

    def run(args):
        logging.getLogger("labrig.live.stream").warning("the live view's")
        logging.getLogger("drivers.serial.daq").warning("a driver's: 100% %s")
        logging.getLogger("calibration.points").info("not a warning")
        return real(args)

    monkeypatch.setattr(design, "run", run)
    assert main(["design", "--rig", "steel-beam", "--json"]) == 0
    assert capsys.readouterr().err == "warning: the live view's\nwarning: a driver's: 100% %s\n"
    assert not any(logging.getLogger(name).handlers
                   for name in ("labrig", "drivers", "calibration"))


def test_a_virtual_slew_runs_its_blas_on_one_thread_and_gives_the_threads_back(monkeypatch,
                                                                               capsys):
    """The sim's matrix exponentials and the ERA SVD of a --virtual run go to one BLAS thread
    (a second one only contends with the loop on a loaded machine); the process's own setting is
    back after the run, and a real-time run's is left alone."""
    from threadpoolctl import threadpool_info

    from labrig.loop import SlewLoop

    def blas_threads() -> list[int]:
        return [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]

    seen: list[list[int]] = []
    real_run = SlewLoop.run

    def run(self):
        seen.append(blas_threads())
        return real_run(self)

    monkeypatch.setattr(SlewLoop, "run", run)
    before = blas_threads()
    assert before                                          # numpy's BLAS is seen at all
    assert main(["slew", "--rig", "steel-beam", "--virtual", "--duration", "0.5", "--no-record",
                 "--json"]) == 0
    assert seen == [[1] * len(before)] and blas_threads() == before
    capsys.readouterr()
