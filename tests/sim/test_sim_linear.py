"""The simulated rig against the linear model, integrated independently (scipy solve_ivp, DOP853).

With every nonlinearity and noise off and the truth modes equal to the design modes (3, coupled),
a motor-voltage step through the whole stack (MotorAmplifier → DAC volts → sim → ADC volts →
PotBridge / StrainBridge) must reproduce build_plant(cfg, coupling='coupled') to 1e-6 relative.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from labrig.model.plant import build_plant

from sim_helpers import build_rig, clean, drive


def _reference(plant, volts: float, t: np.ndarray) -> np.ndarray:
    sol = solve_ivp(lambda _t, x: plant.A @ x + plant.B[:, 0] * volts, (0.0, t[-1]),
                    np.zeros(plant.nx), t_eval=t, method="DOP853", rtol=1e-12, atol=1e-16)
    assert sol.success
    return sol.y.T


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.mark.parametrize("rig_name", ["steel", "panel"])
def test_step_response_matches_linear_model(rig_name, request):
    cfg = request.getfixturevalue(rig_name)
    volts, n = 5.0, 2000
    rig = build_rig(cfg, sim_options=clean(truth_modes=3))
    with rig:
        rig.enable()
        samples, readings, _ = drive(rig, volts, n)
    t = np.array([r.t for r in readings])
    assert np.allclose(t, np.arange(1, n + 1) * 1e-3, rtol=0, atol=1e-12)   # sample k at k·T
    plant = build_plant(cfg, coupling="coupled")
    x = _reference(plant, volts, t)
    theta = np.array([r.theta for r in readings])
    strains = np.array([r.strains for r in readings])
    assert _rel(theta, x[:, 0]) < 1e-6
    ref_strain = plant.strain(cfg.beam.gauge_x, x[:, 1:plant.nq])
    for k in range(cfg.n_gauges):
        assert _rel(strains[:, k], ref_strain[:, k]) < 1e-6, f"gauge {k}"
    # the slew is real: the hub turned and the beam bent
    assert abs(theta[-1]) > 0.1 and np.max(np.abs(strains)) > 1e-5


def _against_the_model(cfg, volts: float, n: int, sim: dict, **plant_kw):
    """Step ``volts`` for ``n`` samples on a clean sim (``sim`` options), beside the linear model
    built with ``plant_kw``: (readings, truths, the model's states at the samples' times)."""
    rig = build_rig(cfg, sim_options=clean(truth_modes=3, **sim))
    with rig:
        rig.enable()
        _, readings, truths = drive(rig, volts, n)
    t = np.array([r.t for r in readings])
    plant = build_plant(cfg, coupling="coupled", **plant_kw)
    return readings, truths, _reference(plant, volts, t)


def test_armature_current_state_matches_linear_model(steel):
    """sim.motor.armature_current keeps L_a di/dt (Eq. 14): same as
    build_plant(armature_current=True)."""
    sim = {"motor": {"armature_current": True}}
    readings, truths, x = _against_the_model(steel, -4.0, 600, sim, armature_current=True)
    assert _rel(np.array([r.theta for r in readings]), x[:, 0]) < 1e-6
    assert _rel(np.array([tr.armature_current for tr in truths]), x[:, -1]) < 1e-6


def test_structural_damping_matches_linear_model(panel):
    """sim.modal_damping is ζ_i on the truth modes, as build_plant(modal_damping=...)."""
    zeta = [0.01, 0.02, 0.03]
    _, truths, x = _against_the_model(panel, 3.0, 1500, {"modal_damping": zeta},
                                      modal_damping=zeta)
    assert _rel(np.array([tr.q for tr in truths]), x[:, 1:4]) < 1e-6


def test_default_truth_has_more_modes_than_the_design(steel):
    """Spillover is real by default: 6 truth modes against the rig file's 3 design modes."""
    rig = build_rig(steel, sim_options={})
    assert rig.sim.model.n == 6 and steel.model.n_modes == 3
    assert rig.sim.truth().q.shape == (6,)
