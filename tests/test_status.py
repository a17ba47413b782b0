"""The live status of a slew on a terminal (labrig.report.status) and when the CLI shows it."""

import io
import math
import os
import pty
import re
import subprocess
import sys
import time
from pathlib import Path

from labrig import config
from labrig.config.sim import nominal_sensors
from labrig.control import design
from labrig.loop import SlewLoop, SlewOptions
from labrig.report.status import CLEAR, StatusLine
from labrig.rig import build_rig

from rig_helpers import loose_rig_file

ROOT = Path(__file__).resolve().parents[1]


def _loop(on_event=None, duration=1.0, **kw):
    cfg = config.load("steel-beam")
    rig = build_rig(cfg, sim_options=nominal_sensors(cfg.sim))
    opts = SlewOptions(target=math.radians(30.0), realtime=False, record_root=None,
                       install_signals=False, duration=duration, on_event=on_event, **kw)
    return SlewLoop(rig, design(cfg), opts)


def test_the_status_line_shows_the_newest_tick_and_the_events_frame_the_run():
    out = io.StringIO()
    status = StatusLine(out, interval=3600.0)       # no timed updates: render() is called by hand
    loop = _loop(on_event=status.event)
    status.attach(loop)
    assert status.render() is None                  # before the first tick
    r = loop.run()
    assert r.exit_status == "ok"
    line = status.render()
    # the last tick's own values, as the recording's metrics columns hold them
    t, theta = loop._rows["t_s"].values[-1], loop._rows["angle_rad"].values[-1]
    assert f"t {t:6.2f}/1.00 s" in line and f"θ {math.degrees(theta):8.3f}° → 30.000°" in line
    assert f"e_a {loop._rows['command_v'].values[-1]:+6.2f} V" in line and "overruns 0" in line
    text = out.getvalue()
    armed = text.index("ARMED — motor live, slewing to 30.000°")
    safe = text.index("SAFE — 0 V, amplifier disabled")
    assert armed < safe and text.endswith("\n")
    assert status._thread is None                   # the updater stopped at the safe event


def test_the_updater_writes_while_armed_and_never_after_safe():
    out = io.StringIO()
    status = StatusLine(out, interval=0.01)

    def slow(loop, tick):
        time.sleep(0.0002)                          # a virtual run long enough for a few updates
    loop = _loop(on_event=status.event, on_tick=slow)
    status.attach(loop)
    loop.run()
    text = out.getvalue()
    updates = re.findall(re.escape(CLEAR) + r"(constant gains|time-varying)[^\r\n]*", text)
    assert len(updates) >= 2
    after_safe = text[text.index("SAFE"):]
    assert CLEAR + "constant" not in after_safe and CLEAR + "time-varying" not in after_safe


def test_interlocks_are_shown_as_they_happen():
    from labrig.sim import Fault

    out = io.StringIO()
    status = StatusLine(out, interval=3600.0)
    loop = _loop(on_event=status.event, duration=3.0)
    # sim time: after preflight
    loop.rig.sim.inject(Fault(kind="limit_trip", at=2.0, switch="high"))
    status.attach(loop)
    r = loop.run()
    assert r.exit_status == "limit_switch"
    text = out.getvalue()
    assert text.index("ARMED") < text.index("INTERLOCK limit_switch at t = ") < text.index("SAFE")


def _slew_on_pty(tmp_path, *extra):
    master, slave = pty.openpty()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    rig = loose_rig_file(tmp_path)      # a busy test machine's stalls are not this test's matter
    p = subprocess.Popen([sys.executable, "-m", "labrig.cli", "slew", "--rig", str(rig),
                          "--deg", "30", "--duration", "1.5", "--no-record", "--rerun", "off",
                          *extra], stdout=slave, stderr=subprocess.PIPE,
                         stdin=subprocess.DEVNULL, env=env, cwd=ROOT)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:                              # EIO: the child closed its end
            break
        if not data:
            break
        chunks.append(data)
    p.wait(timeout=60)
    os.close(master)
    return p.returncode, b"".join(chunks).decode(), p.stderr.read().decode()


def test_the_cli_shows_the_status_on_a_terminal_only(tmp_path):
    code, screen, err = _slew_on_pty(tmp_path)
    assert code == 0, err
    assert "ARMED — motor live" in screen and "SAFE — 0 V, amplifier disabled" in screen
    assert screen.index("ARMED") < screen.index("SAFE") < screen.index("slew to 30.000°")
    assert "\x1b[2K" in screen and "/1.50 s" in screen            # the updated status line
    # the missing-calibration warning is printed once, before the motor goes live
    assert err.count("warning: no valid calibration") == 1
    code, screen, err = _slew_on_pty(tmp_path, "--json")
    assert code == 0 and "ARMED" not in screen and "\x1b[2K" not in screen
    p = subprocess.run([sys.executable, "-m", "labrig.cli", "slew", "--rig", "steel-beam",
                        "--duration", "0.5", "--no-record", "--rerun", "off", "--virtual"],
                       capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)), cwd=ROOT, timeout=60)
    assert p.returncode == 0 and "ARMED" not in p.stdout and "\x1b" not in p.stdout
