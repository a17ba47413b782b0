"""Closed-loop slews on the simulated rig against the paper's Figs. 4 and 7 and the terminal law.

The simulated rig runs its rig file's physics (6 coupled truth modes, backlash, Coulomb friction,
air drag, armature current, noise) with the sensor constants at their nominal values (calibration is
a separate issue). Figures quoted in docs/slew.md.
"""

import math

import numpy as np
import pytest

from labrig import config
from labrig.config.sim import nominal_sensors
from labrig.control import design
from labrig.control.law import LawOptions
from labrig.loop import SlewLoop, SlewOptions
from labrig.rig import build_rig


def _slew(name, *, duration, target=None, cfg=None, seed=None, **law):
    cfg = cfg or config.load(name)
    sim = nominal_sensors(cfg.sim)
    if seed is not None:
        sim["seed"] = seed
    rig = build_rig(cfg, sim_options=sim)
    opts = SlewOptions(target=cfg.controller.slew_angle if target is None else target,
                       realtime=False, record_root=None, duration=duration, install_signals=False,
                       law=LawOptions(**law))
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


@pytest.mark.parametrize("feedback", ["angle", "all"])
def test_fig7_torque_shaping_lowers_the_command_rate_and_the_residual_vibration(feedback):
    # Fig. 7: case 2 (the panel with Table 3's gains, Fig. 5) again, with the torque-shaping
    # constant added: u̇ = −6.5·u + g·e. Without it the command chatters across the backlash at the
    # slew-rate limit and the panel rings in the gear play ("a square signal"); with it "very small
    # residual vibration is observed" and "the inclusion of strain information produced a slight
    # reduction in the peak strain". Both run lengths, because a residual read at one instant of a
    # 0.34 Hz swing can flatter either side.
    for duration in (8.0, 10.0):
        _, plain, _ = _slew("solar-panel", duration=duration, feedback=feedback, gains="paper")
        _, shaped, rig = _slew("solar-panel", duration=duration, feedback=feedback, gains="paper",
                               torque_shaping=True)
        assert shaped["peak_command_rate_v_per_s"] < 0.1 * plain["peak_command_rate_v_per_s"]
        assert shaped["residual_rms_root_strain"] < 0.4 * plain["residual_rms_root_strain"]
        assert shaped["peak_root_strain"] < 0.6 * plain["peak_root_strain"]
        assert abs(shaped["final_error_deg"]) < 0.2
        assert math.degrees(rig.sim.truth().theta) == pytest.approx(
            30 + shaped["final_error_deg"], abs=0.25)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_time_varying_law_reaches_the_target_at_tf_where_constant_gains_do_not(seed):
    # Steel beam 20° in 1.0 s, the rig file's terminal constraint (the angle at t_f); three noise
    # seeds, because a law with large gains near t_f must not depend on one noise draw.
    cfg = config.load("steel-beam").replace(controller={"slew_time": 1.0})
    target = math.radians(20.0)
    at_tf = {}
    for tv in (False, True):
        loop, s, _ = _slew("steel-beam", cfg=cfg, duration=2.0, target=target, seed=seed,
                           time_varying=tv)
        angle = np.asarray(loop._rows["angle_rad"])
        at_tf[tv] = math.degrees(angle[int(round(1.0 / loop.dt))] - target)
    assert abs(at_tf[True]) < 0.2
    assert abs(at_tf[False]) > 1.0
