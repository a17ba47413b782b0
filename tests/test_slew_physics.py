"""Closed-loop slews on the simulated rig against the paper's Figs. 4 and 7 and the terminal law.

The simulated rig runs its rig file's physics (6 coupled truth modes, backlash, Coulomb friction,
air drag, armature current, noise) with the sensor constants at their nominal values (calibration is
a separate issue). Figures quoted in docs/slew.md.
"""

import math

import numpy as np
import pytest

from labrig import config
from labrig.analysis.metrics import slew_metrics
from labrig.config.sim import nominal_sensors
from labrig.control import design
from labrig.control.law import LawOptions
from labrig.loop import SlewLoop, SlewOptions
from labrig.rig import build_rig


def _slew(name, *, duration, target=None, cfg=None, seed=None, on_tick=None, **law):
    cfg = cfg or config.load(name)
    sim = nominal_sensors(cfg.sim)
    if seed is not None:
        sim["seed"] = seed
    rig = build_rig(cfg, sim_options=sim)
    opts = SlewOptions(target=cfg.controller.slew_angle if target is None else target,
                       realtime=False, record_root=None, duration=duration, install_signals=False,
                       law=LawOptions(**law), on_tick=on_tick)
    loop = SlewLoop(rig, design(cfg, torque_shaping=law.get("torque_shaping", False)), opts)
    result = loop.run()
    assert result.exit_code == 0, result.exit_status
    return loop, result.summary, rig


def test_fig4_steel_beam_strain_feedback_reduces_residual_vibration():
    # 45° in 1.5 s with Table 3's gains: angle only vs angle + three strains (the paper's main
    # result).
    _, angle, _ = _slew("steel-beam", duration=10.0, feedback="angle", gains="paper")
    _, full, rig = _slew("steel-beam", duration=10.0, feedback="all", gains="paper")
    for s in (angle, full):
        assert abs(s["final_error_deg"]) < 0.2
    assert full["residual_rms_root_strain"] < 0.5 * angle["residual_rms_root_strain"]
    # "the maximum peak strain is reduced"
    assert full["peak_root_strain"] < angle["peak_root_strain"]
    assert full["overshoot_deg"] > angle["overshoot_deg"]             # "some overshoot is observed"
    # The pot's reading is the truth's, within the noise and the backlash gap.
    assert math.degrees(rig.sim.truth().theta) == pytest.approx(45 + full["final_error_deg"],
                                                                abs=0.25)


def test_fig5_solar_panel_strain_feedback_lands_and_reduces_residual_vibration():
    # 30° in 3.5 s with the rig file's law (labrig's Eq. 43 gains on (e, ė), rates below 5 Hz):
    # angle (and its rate) only vs angle + three strains (and theirs), t_f + 6.5 s.
    _, angle, _ = _slew("solar-panel", duration=10.0, feedback="angle")
    _, full, rig = _slew("solar-panel", duration=10.0, feedback="all")
    for s in (angle, full):
        assert abs(s["final_error_deg"]) < 0.2
    assert full["residual_rms_root_strain"] < 0.6 * angle["residual_rms_root_strain"]
    assert full["settling_time_s"] < angle["settling_time_s"]
    assert math.degrees(rig.sim.truth().theta) == pytest.approx(30 + full["final_error_deg"],
                                                                abs=0.25)


def _slew_and_its_prefix(name, *, duration, prefix, **law):
    """One slew of ``duration`` s, and what a slew of ``prefix`` s would have given: its summary's
    figures of merit and the sim's true angle at its end.

    A virtual slew's run length only sets how many ticks it runs (labrig.loop.grid ``n_ticks``):
    the law, the sim's per-sample noise draws and the summary's rows (the final safe row is not
    among them) up to the prefix's last tick are the longer run's own, so the prefix's figures
    are ``slew_metrics`` of the longer run's first ticks, and its end state the truth as the tick
    after them begins (test_a_shorter_virtual_slew_is_the_first_ticks_of_a_longer_one checks
    it; when this was written every Fig. 7 figure and true angle equalled, to the bit, those of
    separate 8-s runs, for both feedbacks, shaped and not)."""
    at_prefix = {}

    def hook(loop, tick):         # on_tick runs before a tick's read: the sim as n ticks end
        if tick == int(round(prefix / loop.dt)):
            at_prefix["theta"] = loop.rig.sim.truth().theta

    loop, summary, rig = _slew(name, duration=duration, on_tick=hook, **law)
    n = int(round(prefix / loop.dt))
    assert "theta" in at_prefix and len(loop._rows["t_s"]) > n
    r = {k: np.asarray(v, dtype=float)[:n] for k, v in loop._rows.items()}
    short = slew_metrics(r["t_s"], r["angle_rad"], loop.opts.target, r["strain_0"],
                         r["command_v"], loop.dt)
    return {prefix: (short, at_prefix["theta"]),
            duration: (summary, rig.sim.truth().theta)}


def test_a_shorter_virtual_slew_is_the_first_ticks_of_a_longer_one():
    # What the Fig. 7 test's 8-s figures rest on, on a short run of the same shaped law: the
    # prefix's figures and end state are exactly (not approximately) a separate short run's.
    got = _slew_and_its_prefix("solar-panel", duration=1.5, prefix=1.0, feedback="all",
                               gains="paper", torque_shaping=True)
    short, summary, rig = _slew("solar-panel", duration=1.0, feedback="all", gains="paper",
                                torque_shaping=True)
    figures, theta = got[1.0]
    assert figures and figures == {k: summary[k] for k in figures}
    assert theta == rig.sim.truth().theta
    assert len(short._rows["t_s"]) == int(round(1.0 / short.dt))


@pytest.mark.parametrize("feedback", ["angle", "all"])
def test_fig7_torque_shaping_lowers_the_command_rate_and_the_residual_vibration(feedback):
    # Fig. 7: case 2 (the panel with Table 3's gains, Fig. 5) again, with the torque-shaping
    # constant added: u̇ = −6.5·u + g·e. Without it the command chatters across the backlash at the
    # slew-rate limit and the panel rings in the gear play ("a square signal"); with it "very small
    # residual vibration is observed" and "the inclusion of strain information produced a slight
    # reduction in the peak strain". Both run lengths, 8 s and 10 s, because a residual read at one
    # instant of a 0.34 Hz swing can flatter either side: the 8-s run is the 10-s run's first 8 s
    # (see _slew_and_its_prefix), so each law is run once.
    plain = _slew_and_its_prefix("solar-panel", duration=10.0, prefix=8.0, feedback=feedback,
                                 gains="paper")
    shaped = _slew_and_its_prefix("solar-panel", duration=10.0, prefix=8.0, feedback=feedback,
                                  gains="paper", torque_shaping=True)
    for duration in (8.0, 10.0):
        p, _ = plain[duration]
        s, theta = shaped[duration]
        assert s["peak_command_rate_v_per_s"] < 0.1 * p["peak_command_rate_v_per_s"]
        assert s["residual_rms_root_strain"] < 0.4 * p["residual_rms_root_strain"]
        assert s["peak_root_strain"] < 0.6 * p["peak_root_strain"]
        assert abs(s["final_error_deg"]) < 0.2
        assert math.degrees(theta) == pytest.approx(30 + s["final_error_deg"], abs=0.25)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_time_varying_law_reaches_the_target_at_tf_where_constant_gains_do_not(seed):
    # Steel beam 20° in 1.0 s, the rig file's terminal constraint (the angle at t_f); three noise
    # seeds, because a law with large gains near t_f must not depend on one noise draw. Table 2's
    # design (--gains table2), whose constant loop leaves the beam undamped: the schedule's case.
    # (The default law's strain gains land this fast slew 0.83-0.85° past the target at t_f on
    # the simulated rig: docs/reproduction.md.)
    cfg = config.with_gains(config.load("steel-beam"), "table2").replace(
        controller={"slew_time": 1.0})
    target = math.radians(20.0)
    at_tf = {}
    for tv in (False, True):
        loop, s, _ = _slew("steel-beam", cfg=cfg, duration=2.0, target=target, seed=seed,
                           time_varying=tv, gains="table2")
        angle = np.asarray(loop._rows["angle_rad"])
        at_tf[tv] = math.degrees(angle[int(round(1.0 / loop.dt))] - target)
    assert abs(at_tf[True]) < 0.2
    assert abs(at_tf[False]) > 1.0
