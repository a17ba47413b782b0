"""No unstable law armed: the predicted closed loop checked before arming, and the limit_cycle
interlock."""

import json
import math

import numpy as np
import pytest

from labrig import config
from labrig.analysis.run_modes import predicted_unstable
from labrig.cli import main
from labrig.control import design
from labrig.control.law import ControlLaw, LawOptions
from labrig.errors import BadInput, ExitCode
from labrig.loop import SlewLoop, SlewOptions
from labrig.record import load
from labrig.rig import build_rig
from labrig.safety import STOPPING, Supervisor, exit_code_for

EXIT_INTERLOCK = ExitCode.INTERLOCK


def _law(cfg, **law):
    lo = LawOptions(**{"feedback": cfg.controller.feedback, **law})
    d = design(cfg, torque_shaping=lo.torque_shaping and lo.gains == "design",
               velocity_gains=lo.velocity_gains)
    return d, ControlLaw(d, 1e-3, lo)


def _independent_poles(d, g):
    """The closed loop's eigenvalues straight from A + B g C (not through labrig's modal tables)."""
    return np.linalg.eigvals(d.A + d.B @ np.asarray(g)[None, :] @ d.C)


# ---- the prediction -----------------------------------------------------------------------------

def test_panel_angle_plus_root_law_is_predicted_unstable_as_its_eigenvalues_say():
    cfg = config.load("solar-panel")
    d, law = _law(cfg, feedback="angle+root")
    bad = predicted_unstable(d, law.g, law.torque)
    lam = _independent_poles(d, law.g)
    growing = [lm for lm in lam if lm.real > 0 and lm.imag > 0]
    assert len(bad) == len(growing) == 1
    assert bad[0]["frequency_hz"] == pytest.approx(abs(growing[0]) / (2 * math.pi), rel=1e-9)
    assert bad[0]["damping_percent"] == pytest.approx(-100 * growing[0].real / abs(growing[0]),
                                                      rel=1e-9)
    assert bad[0]["frequency_hz"] == pytest.approx(7.574, abs=1e-3)
    assert bad[0]["damping_percent"] < -3.0


@pytest.mark.parametrize("rig,law", [
    ("solar-panel", {}), ("solar-panel", {"feedback": "angle"}),
    ("solar-panel", {"gains": "paper"}),
    ("solar-panel", {"gains": "paper", "feedback": "angle+root"}),
    ("solar-panel", {"time_varying": True}), ("solar-panel", {"torque_shaping": True}),
    ("solar-panel", {"gains": "paper", "torque_shaping": True, "feedback": "angle"}),
    ("steel-beam", {}), ("steel-beam", {"feedback": "angle"}), ("steel-beam", {"gains": "paper"}),
    ("steel-beam", {"gains": "paper", "feedback": "angle"}),
])
def test_the_shipped_laws_are_predicted_stable(rig, law):
    # The steel beam's design model has no structural damping: with angle feedback its flexible
    # modes are exactly undamped (ζ ~ 1e-16 from the eigensolver) — marginal, not unstable.
    cfg = config.load(rig)
    d, cl = _law(cfg, **law)
    assert predicted_unstable(d, cl.g, cl.torque) == []
    if cl.torque is None:
        poles = _independent_poles(d, cl.g)
        assert np.all(poles.real <= 1e-9 * np.abs(poles).max())


def test_the_time_varying_law_is_checked_on_the_constant_gains_it_ends_on():
    cfg = config.load("solar-panel")
    d, tv = _law(cfg, feedback="angle+root", time_varying=True)
    _, const = _law(cfg, feedback="angle+root")
    np.testing.assert_array_equal(tv.g, const.g)
    assert (predicted_unstable(d, tv.g, tv.torque)
            == predicted_unstable(d, const.g, const.torque) != [])


# ---- the supervisor's window --------------------------------------------------------------------

def _sup(window_s=0.01, fraction=0.5, dt=1e-3):
    return Supervisor(soft_angle=(-1.0, 1.0), sensor_angle=(-2.0, 2.0), v_max=27.0,
                      slew_rate=math.inf, dt=dt, limit_cycle_window=window_s,
                      limit_cycle_fraction=fraction)


def test_limit_cycle_trips_when_the_clamped_ticks_in_the_window_reach_the_fraction():
    rng = np.random.default_rng(7)
    for fraction in (0.3, 0.5, 0.9):
        sup = _sup(window_s=0.05, fraction=fraction)          # 50 ticks
        need = math.ceil(fraction * 50)
        flags = rng.random(5000) < fraction * 0.9             # clamped about 90 % as often as trips
        flags[3000:3100] = True                               # then a stretch held on the clamp
        # clamped among the last 50
        counts = np.convolve(flags, np.ones(50, dtype=int))[:flags.size]
        expected = int(np.argmax(counts >= need))
        tripped_at = None
        for k, clamped in enumerate(flags):
            # the law may give numpy floats
            e_a = sup.limit_command(np.float64(40.0) if clamped else 3.0)
            assert e_a == (27.0 if clamped else 3.0) and sup.clamped_now == clamped
            if sup.check_limit_cycle() == "limit_cycle":
                tripped_at = k
                break
        assert tripped_at == expected and sup.clamped_in_window == need


def test_limit_cycle_is_off_without_a_window_and_a_bad_window_is_refused():
    sup = Supervisor(soft_angle=(-1.0, 1.0), sensor_angle=(-2.0, 2.0), v_max=27.0,
                     slew_rate=math.inf, dt=1e-3)
    for _ in range(100):
        sup.limit_command(100.0)
        assert sup.check_limit_cycle() is None
    with pytest.raises(ValueError):
        _sup(fraction=0.0)
    with pytest.raises(ValueError):
        _sup(window_s=-1.0)


def test_limit_cycle_is_a_named_stopping_interlock_with_exit_3():
    assert "limit_cycle" in STOPPING and exit_code_for("limit_cycle") == EXIT_INTERLOCK == 3


@pytest.mark.parametrize("key,value", [("limit_cycle_fraction", 0.0), ("limit_cycle_fraction", 1.5),
                                       ("limit_cycle_window", 0.0)])
def test_rig_file_limit_cycle_settings_are_checked(key, value):
    text = config.resolve("solar-panel").read_text()
    text = text.replace("  motor_voltage: 27.0\n", f"  motor_voltage: 27.0\n  {key}: {value}\n", 1)
    text = "\n".join(line for line in text.splitlines()
                     if not (line.startswith(f"  {key}:") and f"{key}: {value}" not in line))
    with pytest.raises(BadInput, match=f"limits.{key}"):
        config.loads(text, "rig.yaml")


# ---- the slew ------------------------------------------------------------------------------------

def test_an_unstable_law_is_refused_before_anything_is_opened_or_armed(tmp_path):
    cfg = config.load("solar-panel")
    rig = build_rig(cfg)
    enabled = []
    rig.enable = lambda: enabled.append(True)                  # arming would call it
    loop = SlewLoop(rig, design(cfg), SlewOptions(target=cfg.controller.slew_angle, realtime=False,
                                                  record_root=tmp_path, install_signals=False,
                                                  law=LawOptions(feedback="angle+root")))
    with pytest.raises(BadInput) as exc:
        loop.run()
    msg = str(exc.value)
    assert "unstable" in msg and "7.574 Hz" in msg and "-4.03 %" in msg
    assert "--allow-unstable" in msg
    assert "\n" not in msg and len(msg) < 300
    assert not enabled and not rig.daq.is_open and not rig.amplifier.enabled
    assert list(tmp_path.iterdir()) == []          # refused before a recording was opened


def test_cli_refuses_angle_plus_root_on_the_panel_with_one_line_exit_2(tmp_path, capsys):
    code = main(["slew", "--virtual", "--feedback", "angle+root", "--record", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2
    line = [x for x in err.splitlines() if x.startswith("error:")]
    assert len(line) == 1 and "7.574 Hz at -4.03 % damping" in line[0]
    assert "--allow-unstable" in line[0]
    assert list(tmp_path.iterdir()) == []


def test_with_the_override_the_limit_cycle_interlock_stops_it_at_0v_recorded(tmp_path, capsys):
    code = main(["slew", "--virtual", "--feedback", "angle+root", "--allow-unstable",
                 "--record", str(tmp_path), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 3 and out["exit_status"] == "limit_cycle"
    assert out["interlocks"] == ["limit_cycle"]
    run = load(out["record_dir"])
    assert run.meta["exit_status"] == "limit_cycle" and run.meta["exit_code"] == 3
    assert run["command_v"][-1] == 0.0 and not run["amp_enabled"][-1]      # ends at 0 V, disabled
    # Before the trip the command sat on the clamp for at least half of the last 3 s of ticks.
    v_max = run.meta["rig"]["limits"]["motor_voltage"]
    on_clamp = np.abs(run["command_v"][:-1]) >= v_max
    # the tripping tick itself is not a row
    assert np.count_nonzero(on_clamp[-3000:]) >= 1500 - 1
    trips = [e for e in run.events if e["name"] == "interlock"]
    assert trips and trips[0]["interlock"] == "limit_cycle" and "clamp" in trips[0]["detail"]
    # The override is recorded: in the meta and as a warning event.
    assert run.meta["stability"]["allow_unstable"] is True
    pred = run.meta["stability"]["predicted_unstable"]
    assert len(pred) == 1 and pred[0]["frequency_hz"] == pytest.approx(7.574, abs=1e-3)
    assert any(e["name"] == "warning" and "--allow-unstable" in e["text"] for e in run.events)


def _max_window_fraction(loop, window_ticks):
    clamped = np.abs(np.asarray(loop._rows["command_v"])) >= loop.cfg.limits.motor_voltage
    c = np.concatenate([[0], np.cumsum(clamped)])
    if c.size <= window_ticks:
        return 0.0
    return float(np.max(c[window_ticks:] - c[:-window_ticks]) / window_ticks)


@pytest.mark.parametrize("rig,deg,law", [
    ("solar-panel", 30.0, {"velocity_gains": False}),     # the longest clamp of the benchmark cases
    ("solar-panel", 36.0, {"gains": "paper", "feedback": "angle"}),
    ("steel-beam", 50.0, {"time_varying": True}),
])
def test_the_limit_cycle_interlock_leaves_the_largest_shipped_slews_alone(rig, deg, law):
    cfg = config.load(rig)
    d, _ = _law(cfg, **law)
    lo = LawOptions(**{"feedback": cfg.controller.feedback, **law})
    loop = SlewLoop(build_rig(cfg), d, SlewOptions(target=math.radians(deg), realtime=False,
                                                   record_root=None, install_signals=False,
                                                   law=lo))
    r = loop.run()
    assert r.exit_status == "ok", r.interlocks
    lim = cfg.limits
    frac = _max_window_fraction(loop, round(lim.limit_cycle_window * 1000))
    # on the clamp at the start, well short of a trip
    assert 0.15 < frac < lim.limit_cycle_fraction - 0.05
