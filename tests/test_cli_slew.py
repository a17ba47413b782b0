"""`labrig slew` on the command line: the JSON object, the screen, and bad input (exit 2, one line)."""

import json

import pytest

from labrig.cli import main
from labrig.record import load

KEYS = {"target_deg", "final_angle_deg", "overshoot_deg", "settling_time_s", "peak_root_strain",
        "residual_rms_root_strain", "peak_command_v", "interlocks", "exit_status", "loop", "record_dir"}


def test_slew_json_and_recording(tmp_path, capsys):
    code = main(["slew", "--rig", "steel-beam", "--virtual", "--duration", "2", "--record", str(tmp_path), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and KEYS <= set(out)
    assert set(out["loop"]) >= {"ticks", "overruns", "period_error_us"}
    assert set(out["loop"]["period_error_us"]) == {"p50", "p99", "max"}
    assert out["loop"]["ticks"] == 2000 and out["target_deg"] == pytest.approx(45.0, abs=1e-4)
    run = load(out["record_dir"])
    assert run.meta["exit_status"] == "ok" and run.n_rows == 2001      # every tick + the final 0 V row
    assert run["command_v"][-1] == 0.0 and not run["amp_enabled"][-1]


def test_slew_screen(tmp_path, capsys):
    assert main(["slew", "--rig", "steel-beam", "--virtual", "--duration", "1", "--no-record", "--deg", "20"]) == 0
    cap = capsys.readouterr()
    for word in ("final angle", "overshoot", "settling", "peak root strain", "residual vibration", "peak |e_a|",
                 "interlocks", "period error"):
        assert word in cap.out
    assert "nominal constants" in cap.err            # the simulated rig runs uncalibrated, with a warning


@pytest.mark.parametrize("argv,needle", [
    (["slew", "--rate", "-1"], "--rate must be > 0, got -1.0"),
    (["slew", "--deg", "nan"], "--deg must be a finite angle, got nan"),
    (["slew", "--time", "0"], "--time must be > 0, got 0.0"),
    (["slew", "--time", "0.1"], "--time must be longer than controller.terminal_freeze"),
    (["slew", "--backend", "can"], "backend 'can' is not available (available: sim, emulator, serial)"),
    (["slew", "--rig", "nope"], "no such rig"),
    (["slew", "--rig", "steel-beam", "--deg", "80", "--virtual", "--no-record"], "outside the soft limits"),
    (["slew", "--time-varying", "--torque-shaping", "--virtual", "--no-record"], "cannot be combined"),
    (["slew", "--gains", "paper", "--time-varying", "--virtual", "--no-record"], "needs the design's gains"),
    (["slew", "--overrun-limit", "0"], "--overrun-limit must be >= 1"),
])
def test_bad_slew_arguments_exit_2_with_one_line(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err
    assert "Traceback" not in err and err.strip().count("\n") <= 1


def test_slew_streams_to_an_rrd_file_and_view_replays_it(tmp_path, capsys):
    rrd = tmp_path / "live.rrd"
    assert main(["slew", "--rig", "steel-beam", "--virtual", "--duration", "1", "--record", str(tmp_path / "runs"),
                 "--rerun", f"save={rrd}", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["stream_drops"] == 0 and rrd.stat().st_size > 0
    replay = tmp_path / "replay.rrd"
    assert main(["view", out["record_dir"], "--save", str(replay)]) == 0
    assert replay.stat().st_size > 0
    assert main(["view", str(tmp_path / "nope"), "--save", str(replay)]) == 2
    assert main(["slew", "--rerun", "bogus", "--virtual", "--no-record"]) == 2



def test_spin_option_sets_the_pacing_and_bad_values_are_one_line_exit_2(capsys):
    code = main(["slew", "--rig", "steel-beam", "--spin", "full", "--duration", "0.2", "--no-record", "--json"])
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
