"""Modal identification (labrig.analysis.era, labrig.analysis.run_modes) against closed forms
and the linear model."""

import math

import numpy as np
import pytest

from labrig import config
from labrig.analysis.era import era
from labrig.control import design
from labrig.control.law import LawOptions
from labrig.loop import SlewLoop, SlewOptions
from labrig.rig import build_rig


def _free_decay(modes, amps, dt=1e-3, T=8.0, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, T, dt)
    shapes = rng.normal(size=(len(modes), 4))
    y = np.zeros((t.size, 4))
    for (f, z), sh, a in zip(modes, shapes, amps):
        w = 2 * np.pi * f
        y += a * np.outer(np.exp(-z * w * t) * np.cos(w * math.sqrt(1 - z * z) * t + 0.3), sh)
    return y + noise * rng.normal(size=y.shape), dt


def test_era_recovers_the_modes_of_a_sum_of_damped_sinusoids():
    # The panel's Table 5 'Experiment' modes and a third, as a closed-form free decay with noise.
    truth = [(0.32, 0.0444), (2.1, 0.02), (6.0, 0.0176)]
    y, dt = _free_decay(truth, (1.0, 0.3, 0.1), noise=0.003)
    found = [m for m in era(y, dt, order=12) if m.energy > 0.01]
    assert len(found) == 3
    for m, (f, z) in zip(found, truth):
        assert m.frequency_hz == pytest.approx(f, rel=1e-3)
        assert m.damping_percent == pytest.approx(100 * z, rel=0.03)
        assert m.mac > 0.99
    assert sum(m.energy for m in found) == pytest.approx(1.0, abs=0.05)


def test_era_finds_nothing_in_noise_or_a_short_record():
    rng = np.random.default_rng(1)
    assert all(m.energy < 0.05 for m in era(rng.normal(size=(4000, 2)), 1e-3))
    assert era(np.ones((30, 2)), 1e-3) == []


@pytest.mark.parametrize("law", [
    LawOptions(feedback="all", rate_cutoff_hz=200.0),
    # Torque shaping: the prediction has the command as a state (u̇ = a·u + g_y·y), Table 3's gains
    # (Fig. 7) and labrig's augmented design.
    LawOptions(feedback="all", gains="paper", torque_shaping=True),
    LawOptions(feedback="all", torque_shaping=True, rate_cutoff_hz=200.0),
], ids=["constant", "shaped-table3", "shaped-design"])
def test_a_slew_on_the_linear_rig_identifies_the_predicted_closed_loop_modes(law):
    """No backlash, friction, drag or noise, and the truth model is the design model (3 coupled
    modes): what ERA finds after t_f is the design model closed with the gains the loop ran."""
    cfg = config.load("solar-panel")
    sim = {"truth_modes": 3, "quantization": False,
           "motor": {"armature_current": False, "gear_drag": True, "brake_torque": 50.0}}
    shaped = law.torque_shaping and law.gains == "design"
    # 8 s: 4.5 s of free decay after t_f (more than a period of the slowest closed-loop mode,
    # 0.26 Hz). On this noise-free linear rig ERA's modes do not depend on the record's length:
    # when this was written, 7-, 8- and 12-s runs of each law gave the same frequency and damping
    # to 1e-10 relative (and the same errors against the prediction), so the 12 s this ran for
    # before bought nothing the assertions see.
    loop = SlewLoop(build_rig(cfg, sim_options=sim), design(cfg, torque_shaping=shaped),
                    SlewOptions(target=math.radians(5.0), realtime=False, record_root=None,
                                duration=8.0, install_signals=False, law=law))
    res = loop.run()
    assert res.exit_code == 0
    modes = res.summary["modes"]
    first = modes["identified"][0]
    assert modes["from_s"] == pytest.approx(cfg.controller.slew_time)
    assert first["energy"] > 0.5
    assert first["frequency_hz"] == pytest.approx(first["predicted_frequency_hz"], rel=1e-3)
    assert first["damping_percent"] == pytest.approx(first["predicted_damping_percent"], abs=0.1)
