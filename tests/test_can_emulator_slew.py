"""The CAN backend's Must-show, through the command line: the emulated node in its own process
behind SLCAN on a pty (``--backend can-emulator``, and ``labrig emulate --can`` with ``--backend
can`` as a lab would drive a node behind a USB SLCAN adapter).

Independent truth: the same slew on ``--backend sim --virtual`` (the same physics in this
process, in virtual time: the node's sim is clocked by the host's SYNCs, so the two runs see the
same samples), and the simulated rig's true c_p and c_s. The watchdogs are loosened
(tests/rig_helpers.py): a busy test machine's stalls are not what these tests are about.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest
from wait_helpers import end_by_signal

from labrig import config
from labrig.cli import main

from can_slew_helpers import SEED, calibrated_panel
from can_slew_helpers import slew_json as _slew
from rig_helpers import loose_rig_file

METRICS = ("final_angle_deg", "overshoot_deg", "settling_time_s", "peak_root_strain",
           "residual_rms_root_strain", "peak_command_v")


pytestmark = pytest.mark.usefixtures("no_python_can_config")


@pytest.fixture(scope="module")
def panel(tmp_path_factory):
    """The solar panel's rig file (watchdogs loosened) and a calibration of its simulated rig."""
    return calibrated_panel(tmp_path_factory.mktemp("can-emu"))


def test_a_slew_through_the_emulated_node_is_the_in_process_sims_slew(panel, capsys):
    rig, cal = panel
    capsys.readouterr()
    can = _slew(capsys, rig, cal, "--backend", "can-emulator")
    sim = _slew(capsys, rig, cal, "--backend", "sim", "--virtual")
    assert abs(can["final_angle_deg"] - 30.0) < 0.2
    assert can["settling_time_s"] is not None
    # Same physics, another transport: INTEGER16 counts carry the converters' volts exactly
    # (the sim's 12-bit ADC and DAC codes are multiples of the node's count).
    for key in METRICS:
        assert can[key] == pytest.approx(sim[key], rel=1e-9, abs=1e-12), key


# figure: (absolute, relative) bound on what one period more from sample to command may change
DELAYED = {"final_angle_deg": (0.02, 0), "overshoot_deg": (0.05, 0), "settling_time_s": (0.05, 0),
           "peak_root_strain": (0, 0.02), "residual_rms_root_strain": (0, 0.1),
           "peak_command_v": (0, 0.02)}


def test_with_the_command_at_sync_the_slew_lands_and_settles_as_the_sims(panel, capsys, tmp_path):
    """``can.command_at_sync``: each command acts one period after its sample (the exact samples
    are tests/test_slcan_pty.py's); the panel's slew still lands within 0.2° of 30° and its
    figures stay within bounds of the sim's (where the command acts at once)."""
    rig, cal = panel
    synced = tmp_path / "panel-sync.yaml"
    text = rig.read_text(encoding="utf-8")
    assert text.rstrip().splitlines()[-1].startswith("  ")      # the can: section is the last
    synced.write_text(text + "  command_at_sync: true\n", encoding="utf-8")
    capsys.readouterr()
    can = _slew(capsys, synced, cal, "--backend", "can-emulator")
    sim = _slew(capsys, rig, cal, "--backend", "sim", "--virtual")
    assert abs(can["final_angle_deg"] - 30.0) < 0.2
    assert can["settling_time_s"] is not None
    for key, (abs_, rel) in DELAYED.items():
        assert can[key] == pytest.approx(sim[key], rel=rel, abs=abs_), key
    # and it is not the at-once slew: the delay shows in the figures
    assert any(can[key] != pytest.approx(sim[key], rel=1e-9, abs=1e-12) for key in METRICS)


def test_a_calibration_through_the_emulated_node_recovers_the_true_constants(panel, capsys,
                                                                            tmp_path):
    rig, _ = panel
    out = tmp_path / "can-cal.yaml"
    assert main(["calibrate", "--rig", str(rig), "--backend", "can-emulator", "--yes", "--seed",
                 str(SEED), "--out", str(out), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    sim = config.load(rig).sim
    # The simulated rig's own calibration's tolerances (tests/test_calibration.py).
    assert abs(got["c_p"] / sim["true_c_p"] - 1) < 0.005
    for c, true in zip(got["c_s"], sim["true_c_s"], strict=True):
        assert abs(c / true - 1) < 0.01


def test_labrig_emulate_can_serves_a_node_for_the_can_backend(tmp_path):
    """As in a lab: the node served by hand, calibrated and slewed through ``--backend can`` on
    python-can's slcan interface; Ctrl-C ends the node (130)."""
    rig = loose_rig_file(tmp_path / "rig", "steel-beam")
    env = {"HOME": str(tmp_path), "PATH": "/usr/bin:/bin"}
    proc = subprocess.Popen([sys.executable, "-m", "labrig.cli", "emulate", "--can", "--rig",
                             str(rig), "--seed", "3"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()
        channel = line.split("--can-channel ")[1].split()[0]
        assert channel.startswith("/dev/pts/"), line
        can = ["--rig", str(rig), "--backend", "can", "--can-interface", "slcan",
               "--can-channel", channel]
        cal = tmp_path / "cal.yaml"
        done = subprocess.run([sys.executable, "-m", "labrig.cli", "calibrate", *can, "--yes",
                               "--points", "5", "--samples", "100", "--out", str(cal), "--json"],
                              capture_output=True, text=True, env=env, timeout=120)
        assert done.returncode == 0, done.stderr[-2000:]
        made = json.loads(done.stdout)
        assert abs(made["c_p"] / config.load(rig).sim["true_c_p"] - 1) < 0.005
        done = subprocess.run([sys.executable, "-m", "labrig.cli", "slew", *can, "--deg", "20",
                               "--duration", "2", "--calibration", str(cal), "--no-record",
                               "--json"], capture_output=True, text=True, env=env, timeout=120)
        assert done.returncode == 0, done.stderr[-2000:]
        slew = json.loads(done.stdout)
        assert slew["exit_status"] == "ok" and abs(slew["final_angle_deg"] - 20.0) < 1.5
    finally:
        _, err = end_by_signal(proc, signal.SIGINT, 20)
    assert proc.returncode == 130, err


@pytest.mark.parametrize("argv, needle", [
    (["--can", "--spin", "1"], "--spin is for the serial device"),
    (["--can", "--rig", "no-such-rig"], "no such rig"),
])
def test_labrig_emulate_can_bad_input_is_one_line_exit_2(argv, needle, capsys):
    assert main(["emulate", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
