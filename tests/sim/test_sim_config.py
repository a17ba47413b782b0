"""The rig file's sim: section is validated like the rest of the rig file: one clean ConfigError
line naming sim.<key>, for unknown keys, wrong types, NaN and values that do not fit the rig."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from labrig import config
from labrig.errors import ConfigError
from labrig.rig import build_rig
from labrig.sim import RigSim, SimConfig, sim_config

RIG_TEXT = (Path(config.RIGS_DIR) / "steel-beam.yaml").read_text(encoding="utf-8")


def _with_sim(section) -> config.RigConfig:
    data = yaml.safe_load(RIG_TEXT)
    data["sim"] = section
    return config.loads(yaml.safe_dump(data), "bad.yaml")


@pytest.mark.parametrize("name", config.shipped_rigs())
def test_shipped_sim_sections_validate(name):
    cfg = config.load(name)
    sim = sim_config(cfg)
    assert isinstance(sim, SimConfig) and sim.truth_modes == 6
    assert sim.backlash.enabled and sim.friction.enabled and sim.drag.enabled


def test_defaults_are_a_clean_rig(steel):
    sim = sim_config(steel, {})
    assert sim.truth_modes == 6 and sim.seed == 0 and sim.sample_rate == 1000.0
    assert not (sim.backlash.enabled or sim.friction.enabled or sim.drag.enabled)
    assert sim.noise == [0.0] and sim.offsets == [0.0] and sim.quantization
    assert sim.motor.connected and sim.motor.gear_drag and not sim.motor.armature_current


@pytest.mark.parametrize("section, message", [
    ({"bogus": 1}, "bad.yaml: sim.bogus is not a known key"),
    ({"truth_modes": "six"}, "bad.yaml: sim.truth_modes must be an integer, got 'six'"),
    ({"truth_modes": 0}, "bad.yaml: sim.truth_modes must be > 0, got 0"),
    ({"noise": [float("nan")]}, "bad.yaml: sim.noise[0] must be finite, got nan"),
    ({"noise": [0.001, 0.001]},
     "bad.yaml: sim.noise must have 1 or 4 entries (pot then one per gauge)"),
    ({"modal_damping": [0.01, 0.01]}, "bad.yaml: sim.modal_damping must have 1 or 6 entries"),
    ({"backlash": {"gap": -0.1}}, "bad.yaml: sim.backlash.gap must be > 0, got -0.1"),
    ({"backlash": {"restitution": 1.0}}, "bad.yaml: sim.backlash.restitution must be < 1"),
    ({"backlash": {"enabled": "yes"}},
     "bad.yaml: sim.backlash.enabled must be true or false, got 'yes'"),
    ({"backlash": {"gapp": 0.1}}, "bad.yaml: sim.backlash.gapp is not a known key"),
    ({"friction": {"torque": float("inf")}},
     "bad.yaml: sim.friction.torque must be finite, got inf"),
    ({"drag": {"enabled": True}}, "bad.yaml: sim.drag.width is required when drag is enabled"),
    ({"true_c_s": [2.6, 2.6]}, "bad.yaml: sim.true_c_s must have one entry per gauge (3)"),
    ({"true_c_p": -0.17}, "bad.yaml: sim.true_c_p must be > 0, got -0.17"),
    ({"offsets": [12.0]}, "bad.yaml: sim.offsets[0] must lie inside the amplifier rail"),
    ({"amp_rail": 11.0}, "bad.yaml: sim.amp_rail must be <= signal_chain.adc_range"),
    ({"substeps": 3}, "bad.yaml: sim.substeps must be a power of 2"),
    ({"motor": {"brake_torque": -1}}, "bad.yaml: sim.motor.brake_torque must be >= 0, got -1"),
    ({"faults": [{"kind": "gremlin"}]},
     "bad.yaml: sim.faults[0].kind must be one of stuck, open_bridge"),
    ({"faults": [{"kind": "stuck"}]},
     "bad.yaml: sim.faults[0].channel is required for a 'stuck' fault"),
    ({"faults": [{"kind": "drop", "duration": 1.0}]},
     "bad.yaml: sim.faults[0].duration is not used by a 'drop' fault"),
    ({"faults": [{"kind": "open_bridge", "channel": 0}]},
     "bad.yaml: sim.faults[0].channel must be a strain-gauge channel"),
    ({"faults": [{"kind": "stuck", "channel": 9}]},
     "bad.yaml: sim.faults[0].channel must be an analog input of the rig (0..3)"),
    ({"faults": [{"kind": "amp_fault", "at": -1}]},
     "bad.yaml: sim.faults[0].at must be >= 0, got -1"),
    ({"faults": {"kind": "amp_fault"}}, "bad.yaml: sim.faults must be a list"),
])
def test_bad_sim_section(section, message):
    cfg = None
    with pytest.raises(ConfigError) as e:
        # RigConfig.sim is a raw mapping today, validated by labrig.sim; should config.load start
        # validating it (labrig.config.sim is import-cycle free for that), the error comes earlier.
        cfg = _with_sim(section)
        sim_config(cfg)
    text = str(e.value)
    assert text.startswith(message), text
    assert "\n" not in text
    if cfg is not None:
        with pytest.raises(ConfigError):      # and the stack refuses to build
            build_rig(cfg)


def test_sim_section_must_be_a_mapping():
    with pytest.raises(ConfigError, match="bad.yaml: sim must be a mapping"):
        _with_sim([1, 2])


def test_seed_override_is_checked(steel):
    with pytest.raises(ConfigError, match="seed must be an integer >= 0"):
        RigSim(steel, seed=-1)


def test_drag_too_strong_for_the_stepper_is_refused_with_its_rate():
    """ρ_air·C_d·w·v/ρ: the shipped panel's drag damps at ~18 1/s at the tip's top speed (27 V over
    k_b·N_g, times ℓ); a panel 1000 times lighter (3 g/m, 0.64 m wide) damps at ~18 000 1/s, far
    beyond the 1-kHz sample rate: the simulated beam once blew up to NaN (exit 1)."""
    panel = yaml.safe_load((Path(config.RIGS_DIR) / "solar-panel.yaml").read_text(encoding="utf-8"))
    cfg = config.loads(yaml.safe_dump(panel), "panel.yaml")
    tip = cfg.beam.length * cfg.limits.motor_voltage / (cfg.motor.k_b * cfg.motor.N_g)
    d = cfg.sim["drag"]
    # kc_coefficient set: C_d up to Cd_max = 20
    rate = 1.204 * 20.0 * d["width"] * tip / cfg.beam.rho
    assert 10 < rate < 30
    panel["beam"]["rho"] *= 1e-3
    with pytest.raises(ConfigError,
                       match=r"panel\.yaml: sim\.drag is too strong for this beam: .* "
                             r"must be below sim\.sample_rate \(1000 Hz\).*, "
                             r"got '1\.8e\+04 1/s'"):
        config.loads(yaml.safe_dump(panel), "panel.yaml")
    panel["beam"]["rho"] *= 100.0  # 10 times lighter than shipped: ~180 1/s, simulated
    assert config.loads(yaml.safe_dump(panel), "panel.yaml").beam.rho == pytest.approx(0.30897)
