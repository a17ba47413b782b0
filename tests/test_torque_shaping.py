"""Torque shaping on labrig's own design (Fig. 7; issue 17): what made the augmented design leave
the residual vibration as it was, and that the design now lowers it (docs/slew.md).

The cause, on the model: the rigid angle enters no equation of the plant, so the angle gain of an
augmented design is √(Q_θθ/r_v) with r_v the weight on the augmented input u̇, whatever weight the
command u itself carries. With Table 2's R on u and the u̇ weight chosen to place the torque pole
(labrig's first design), r_v came out at 3.26, the angle gain 3.3 times the unshaped one and the DC
stiffness g_y/|a| half of it: the slew drove mode 1 as hard as without shaping. With R on u̇ (the
paper penalises "the derivative of the torque") and the weight on u placing the pole, the angle gain
is the unshaped one ("the same gains as case 2") and the stiffness a sixth of it, as in the paper's
Fig. 7 law.

These tests use Table 2's panel weights (the issue's case), set here from the paper, so they do not
depend on the rig file's default weights.
"""

import math

import control
import numpy as np
import pytest
import scipy.linalg as sla
from scipy.optimize import brentq

from labrig import config
from labrig.config.sim import nominal_sensors
from labrig.control import design
from labrig.control.law import LawOptions
from labrig.loop import SlewLoop, SlewOptions
from labrig.rig import build_rig

# Table 2, solar panel: Q = diag[1e7, 1e6, 1, 1, 1, 1, 1, 1] × 1e-6, R = 34.7.
TABLE2 = {"Q": [10.0, 1.0, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6], "R": 34.7}
A_TS = -6.5                     # Table 3's torque-shaping constant, 1/s


def _panel():
    return config.load("solar-panel").replace(controller=TABLE2)


def _augmented(d, q_u):
    """The augmented problem's weight on z = (x, u): (CᵀQC, q_u), symmetric for python-control."""
    Qx = d.C.T @ d.Q @ d.C
    Qz = sla.block_diag(0.5 * (Qx + Qx.T), q_u)
    return Qz


def _previous_weighting(d):
    """labrig's first torque-shaping design, rebuilt with python-control: Table 2's R on u and the
    u̇ weight r_v that puts −K_u at the constant (brentq on log r_v)."""
    ts = d.torque
    Qz = _augmented(d, d.R[0, 0])

    def K(log_rv):
        return control.lqr(ts.A, ts.B, Qz, [[math.exp(log_rv)]])[0]

    log_rv = brentq(lambda lr: -K(lr)[0, -1] - A_TS, -5.0, 5.0, xtol=1e-12)
    k = K(log_rv)
    g_y = -np.linalg.solve(d.C.T, k[0, :-1])            # g = −K C⁻¹ (Eq. 42)
    return math.exp(log_rv), g_y


def test_the_angle_gain_of_an_augmented_design_is_set_by_the_weight_on_its_input_alone():
    # The (θ, θ) entry of the CARE: A's θ column is zero (no stiffness on the rigid angle), so
    # (AᵀP)_θθ = 0 and (BᵀP)_θ²/r_v = Q_θθ, K_θ = √(Q_θθ/r_v), for any weight on the command.
    cfg = _panel()
    d = design(cfg, torque_shaping=True)
    ts = d.torque
    Q_tt = (cfg.signal_chain.c_p * cfg.controller.weight_scale) ** 2 * TABLE2["Q"][0]
    for q_u in (1.0, 1e3, 1e5):
        for r_v in (1.0, 34.7):
            K = control.lqr(ts.A, ts.B, _augmented(d, q_u), [[r_v]])[0]
            assert K[0, 0] == pytest.approx(math.sqrt(Q_tt / r_v), rel=1e-8)
    # The unshaped design obeys the same identity with R: g_1 = −s√(Q₁₁/R) (Table 3's −43.48).
    s = cfg.controller.weight_scale
    assert d.g_ss[0] == pytest.approx(-s * math.sqrt(TABLE2["Q"][0] / TABLE2["R"]), rel=1e-8)
    # labrig's torque shaping: R on u̇, so its torque equation's angle gain is the unshaped one and
    # the DC stiffness g_y/|a| is the paper's Fig. 7 law's (Table 3's −43.48 over 6.5).
    assert ts.r_v == TABLE2["R"]
    assert ts.g_y[0] == pytest.approx(d.g_ss[0], rel=1e-8)
    assert ts.dc_gain[0] == pytest.approx(-43.48 / 6.5, rel=1e-3)
    # The previous weighting: R on u, the u̇ weight placing the pole. Its angle gain is √(R/r_v)
    # times the unshaped one, and its stiffness half the unshaped, not a sixth.
    r_v, g_old = _previous_weighting(d)
    assert g_old[0] == pytest.approx(d.g_ss[0] * math.sqrt(TABLE2["R"] / r_v), rel=1e-8)
    assert g_old[0] / d.g_ss[0] > 3.0
    assert 0.4 < (g_old[0] / -A_TS) / d.g_ss[0] < 0.6


def test_labrig_torque_shaping_is_the_solution_of_its_own_care_and_places_the_torque_pole():
    d = design(_panel(), torque_shaping=True)
    ts = d.torque
    K = control.lqr(ts.A, ts.B, _augmented(d, ts.q_u), [[ts.r_v]])[0]
    np.testing.assert_allclose(ts.K, K, rtol=1e-7, atol=1e-10 * np.abs(K).max())
    assert ts.constant == pytest.approx(A_TS, abs=1e-6)
    assert np.all(np.linalg.eigvals(d.closed_loop(d.mask_for("all"))).real < 0)


def _closed(P, a=None, g=None):
    """The plant closed with u = g·y (static) or u̇ = a·u + g·y (the command a state), by
    python-control's interconnection (not labrig's closed_loop_matrix)."""
    if a is None:
        K = control.ss([], [], [], np.asarray(g)[None, :])
    else:
        K = control.ss([[a]], np.asarray(g)[None, :], [[1.0]], np.zeros((1, len(g))))
    return control.feedback(P, K, sign=+1)


def _mode1(cl):
    wn, zeta, poles = control.damp(cl, doprint=False)
    osc = sorted((w, z) for w, z, p in zip(wn, zeta, poles) if p.imag > 1e-9)
    return osc[0]                      # (ω, ζ) of the slowest oscillatory pair


def _command_at(cl, x0_plant, omega, g=None):
    """|U(jω)| of the command for the slew's initial state: the exact Fourier transform of the
    linear closed loop's free response, C_u (jωI − A)⁻¹ x0 (MU·s)."""
    x0 = np.concatenate([x0_plant, np.zeros(cl.A.shape[0] - len(x0_plant))])
    X = np.linalg.solve(1j * omega * np.eye(cl.A.shape[0]) - cl.A, x0)
    return abs(np.asarray(g) @ (cl.C @ X)) if g is not None else abs(X[-1])


def test_on_the_model_the_shaped_loop_drives_mode_1_less_and_damps_it_more():
    # The slew on the design model is the free response from θ = −30°: its command's content at
    # the first mode's frequency is what drives the first mode. A 1 Hz torque pole passes 0.37 Hz
    # almost whole (|1/(1 + jω/6.5)| = 0.94), so only the lower stiffness can cut it.
    cfg = _panel()
    d0 = design(cfg)
    d = design(cfg, torque_shaping=True)
    P = control.ss(d0.A, d0.B, d0.C, np.zeros((d0.C.shape[0], 1)))
    plain = _closed(P, g=d0.g_ss)
    shaped = _closed(P, a=d.torque.constant, g=d.torque.g_y)
    _, g_old = _previous_weighting(d)
    old = _closed(P, a=A_TS, g=g_old)
    w1, z_plain = _mode1(plain)
    x0 = np.zeros(d0.A.shape[0])
    x0[0] = -cfg.controller.slew_angle
    u_plain = _command_at(plain, x0, w1, g=d0.g_ss)
    u_old, u_new = _command_at(old, x0, w1), _command_at(shaped, x0, w1)
    assert u_old > 0.7 * u_plain              # the previous weighting: 0.82 of the unshaped
    assert u_new < 0.3 * u_plain              # labrig's: 0.17
    z_old, z_new = _mode1(old)[1], _mode1(shaped)[1]
    assert z_old < 1.3 * z_plain              # 15.7 % against 13.4 %
    assert z_new > 2.5 * z_plain              # 37.9 %
    # labrig's own closed loop (closed_loop_matrix) agrees with python-control's interconnection.
    ours = np.sort_complex(np.linalg.eigvals(d.closed_loop(d.mask_for("all"))))
    np.testing.assert_allclose(ours, np.sort_complex(np.linalg.eigvals(shaped.A)), rtol=1e-8)


def _slew(cfg, *, torque_shaping, sim_extra=None):
    sim = nominal_sensors(cfg.sim, **(sim_extra or {}))
    loop = SlewLoop(build_rig(cfg, sim_options=sim), design(cfg, torque_shaping=torque_shaping),
                    SlewOptions(target=cfg.controller.slew_angle, realtime=False, record_root=None,
                                duration=10.0, install_signals=False,
                                law=LawOptions(feedback="all", torque_shaping=torque_shaping)))
    res = loop.run()
    assert res.exit_code == 0, res.exit_status
    return res.summary


def _friction_band(cfg, d):
    """The angle error the hub can stop at against Coulomb friction: at rest the law commands
    e_a = κ·(dc gain on e_1)·c_p·Δθ, the stalled motor gives N_g k_t e_a/R_a at the output shaft,
    and the hub stays put while that is below the friction torque; plus the backlash half-gap the
    pot's hub can sit in. Degrees."""
    m, sim = cfg.motor, cfg.sim
    stiffness = (cfg.signal_chain.command_scale * abs(d.torque.dc_gain[0]) * cfg.signal_chain.c_p
                 * m.N_g * m.k_t / m.R_a)                            # N·m per rad of error
    return math.degrees(sim["friction"]["torque"] / stiffness + sim["backlash"]["gap"] / 2)


def test_on_the_simulated_rig_labrig_torque_shaping_lowers_the_residual_vibration():
    # The panel, 30° in 3.5 s, 10 s, the rig file's simulated physics (6 truth modes, backlash,
    # Coulomb friction, air drag, armature current, noise), labrig's design with Table 2's weights,
    # with and without torque shaping. Measured when written: residual 13.8 → 2.5 µε RMS (5.6×),
    # peak strain 455 → 192 µε, peak command rate 5000 → 103 V/s; the shaped slew never reaches the
    # 27 V clamp (13 V) where the unshaped sits on it.
    cfg = _panel()
    plain = _slew(cfg, torque_shaping=False)
    shaped = _slew(cfg, torque_shaping=True)
    assert shaped["residual_rms_root_strain"] < 0.3 * plain["residual_rms_root_strain"]
    assert shaped["peak_command_rate_v_per_s"] < 0.1 * plain["peak_command_rate_v_per_s"]
    assert shaped["peak_root_strain"] < 0.6 * plain["peak_root_strain"]
    assert shaped["peak_command_v"] < cfg.limits.motor_voltage <= plain["peak_command_v"]
    # Its price: a sixth of the stiffness stops the hub anywhere within the friction's dead band
    # (0.73° here, against 0.20° for the unshaped design's stiffness); the unshaped lands.
    band = _friction_band(cfg, design(cfg, torque_shaping=True))
    assert abs(shaped["final_error_deg"]) < band
    assert abs(plain["final_error_deg"]) < 0.2


def test_without_friction_the_shaped_slew_lands():
    # The same shaped slew with the simulated Coulomb friction switched off ends within 0.1° (0.04°
    # when written): the stop short of the target above is the friction's dead band, not the law.
    cfg = _panel()
    sim = dict(cfg.sim)
    shaped = _slew(cfg, torque_shaping=True,
                   sim_extra={"friction": {**sim["friction"], "enabled": False}})
    assert abs(shaped["final_error_deg"]) < 0.1
    assert shaped["residual_rms_root_strain"] < 4e-6
