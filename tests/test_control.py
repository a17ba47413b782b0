"""Controller design against independent solvers and the paper (Eqs. 27–43, Tables 3–5)."""

import numpy as np
import pytest
import scipy.linalg as sla

from labrig import config
from labrig.control import design, modal_table
from labrig.control.simulate import slew_linear

# The test extra installs python-control: an oracle independent of scipy's CARE.
control = pytest.importorskip("control")

RIGS = ["steel-beam", "solar-panel"]


@pytest.fixture(scope="module", params=RIGS)
def rig(request):
    return config.load(request.param)


def test_care_residual_and_state_gain_match_python_control(rig):
    d = design(rig)
    assert d.residual <= 1e-9
    Qx = d.C.T @ d.Q @ d.C
    K, S, E = control.lqr(d.A, d.B, 0.5 * (Qx + Qx.T), d.R)
    np.testing.assert_allclose(d.K, K, rtol=1e-8, atol=1e-12 * np.abs(K).max())
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(d.Abar)), np.sort_complex(E),
                               rtol=1e-7)


def test_output_gains_reproduce_the_state_gain_through_c():
    d = design(config.load("solar-panel"))
    np.testing.assert_allclose(-(d.g_ss @ d.C), d.K[0], rtol=1e-10, atol=1e-12)   # Eq. 42–43


def test_angle_gain_is_the_rigid_body_closed_form_and_reproduces_table_3(rig):
    # For a free rigid angle the LQR gain on e_1 is −√(Q₁₁/R) (in the design's weights, s²·Q).
    d = design(rig)
    expect = -np.sqrt(d.Q[0, 0] / d.R[0, 0])
    assert d.g_ss[0] == pytest.approx(expect, rel=1e-4)
    # With the inferred scale s this is Table 3's angle gain (s is inferred from exactly this).
    assert d.g_ss[0] == pytest.approx(rig.paper.gains[0], rel=2e-3)


def test_angle_only_feedback_leaves_the_decoupled_steel_beam_undamped():
    # Table 4, upper half: the grounded coupling terms leave no path from the hub to the beam's
    # damping.
    d = design(config.load("steel-beam"), feedback="angle")
    modes, real = d.closed_loop_modes()
    assert len(modes) == 3
    for m, f in zip(modes, [0.6748, 4.2287, 11.840]):
        assert abs(m.damping_percent) < 1e-6
        assert m.frequency_hz == pytest.approx(f, rel=1e-3)
    assert all(r < 0 for r in real)                          # the rigid angle itself is stable


def test_paper_gains_damp_the_steel_beam_with_strain_feedback():
    # Closing Table 3's gains on the model (κ = 27 V/MU) damps every flexible mode once strains are
    # fed back.
    cfg = config.load("steel-beam")
    d = design(cfg)
    g = np.concatenate([cfg.paper.gains, np.zeros(4)])
    modes, real = modal_table(d.A + d.B @ g[None, :] @ d.C)
    assert all(m.damping_percent > 0.05 for m in modes) and all(r < 0 for r in real)


def test_coupled_panel_angle_feedback_damps_through_the_motor():
    # Table 5: with coupling the beam's energy reaches the back-EMF, so angle feedback alone damps.
    d = design(config.load("solar-panel"), feedback="angle")
    modes, _ = d.closed_loop_modes()
    assert all(m.damping_percent > 0.5 for m in modes[:3])


def test_torque_shaping_places_the_torque_pole_at_the_table_3_constant():
    cfg = config.load("solar-panel")
    d = design(cfg, torque_shaping=True)
    assert d.torque.constant == pytest.approx(-6.5, abs=1e-6)
    # The augmented Riccati solution is a real solution of its own CARE.
    ts = d.torque
    Qz = sla.block_diag(d.C.T @ d.Q @ d.C, ts.q_u)
    Qz = 0.5 * (Qz + Qz.T)
    K, _, _ = control.lqr(ts.A, ts.B, Qz, np.array([[ts.r_v]]))
    np.testing.assert_allclose(ts.K, K, rtol=1e-7, atol=1e-10 * np.abs(K).max())
    assert np.all(np.linalg.eigvals(d.closed_loop(d.mask_for("all"))).real < 0)


def test_torque_shaping_with_table_3_gains_is_the_closed_loop_torque_equation():
    """Fig. 7: u̇ = a·u + g·e with a = −6.5 1/s and g case 2's Table 3 gains. For a constant e the
    command is the closed form u(t) = (g·e/−a)(1 − e^{a t}), one sample late (u holds over a
    tick)."""
    from labrig.control.law import ControlLaw, LawOptions

    cfg = config.load("solar-panel")
    dt = 1e-3
    law = ControlLaw(design(cfg), dt,
                     LawOptions(feedback="all", gains="paper", torque_shaping=True))
    e = np.array([0.05, 0.01, -0.02, 0.004])
    law.reset(e)
    u = np.array([law.step(k * dt, e) for k in range(3001)])
    a = -6.5
    g = np.asarray(cfg.paper.gains)
    t = np.arange(3001) * dt
    np.testing.assert_allclose(u, g @ e / -a * (1.0 - np.exp(a * t)), rtol=1e-9, atol=1e-12)


def test_terminal_law_equals_an_independent_riccati_recursion_far_from_tf():
    """P_ss + Z_m⁻¹(t) (Eq. 40) against a backward discrete Riccati recursion on a fine grid with a
    stiff terminal penalty ρ·(HC)ᵀ(HC): an independent solver of the same constrained problem."""
    from labrig.control.simulate import zoh

    cfg = config.load("solar-panel").replace(controller={"H": "identity"})   # the paper's rank-4 H
    d = design(cfg)
    tf, dt_s = 2.0, 1e-3
    sched = d.gain_schedule(dt=dt_s, t_f=tf, freeze=0.5)
    G = np.hstack([np.eye(4), np.zeros((4, 4))]) @ d.C
    h = 5e-5
    Ad, Bd = zoh(d.A, d.B, h)
    Qd, Rd = d.C.T @ d.Q @ d.C * h, d.R * h
    P = 1e12 * G.T @ G
    checks = {int(round((tf - t) / h)): t for t in (0.0, 0.5, 1.0)}
    for k in range(1, max(checks) + 1):
        K = np.linalg.solve(Rd + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
        P = Qd + Ad.T @ P @ (Ad - Bd @ K)
        P = 0.5 * (P + P.T)
        if k in checks:
            t = checks[k]
            ours = d.K[0] + sched.Kx[int(round(t / dt_s)), 0]
            np.testing.assert_allclose(ours, K[0], rtol=2e-3, atol=2e-3 * np.abs(K).max())


@pytest.mark.parametrize("absolute", [False, True])
def test_time_varying_law_meets_the_terminal_constraint_on_a_fast_slew(absolute):
    # Steel beam 45° in 0.5 s: the constant gains miss; Eqs. 40–41 (ending with the frozen
    # multiplier) do not.
    cfg = config.load("steel-beam").replace(controller={"H": "identity"})   # the paper's rank-4 H
    d = design(cfg)
    angle = cfg.controller.slew_angle
    target = cfg.signal_chain.c_p * angle if absolute else 0.0
    tv = slew_linear(d, t_f=0.5, absolute=absolute)
    const = slew_linear(d, t_f=0.5, time_varying=False, absolute=absolute)
    # H e(t_f) − ψ, expressed as angle (e_1/c_p) and as strains in the same angular scale.
    scale = np.r_[cfg.signal_chain.c_p, cfg.signal_chain.c_s]
    err_tv = np.abs(tv.e[-1] - np.r_[target, 0, 0, 0]) / scale
    err_const = abs(const.e[-1][0] - target) / cfg.signal_chain.c_p
    assert err_tv.max() <= 1e-3 * angle
    assert err_const > 0.2 * angle


def test_at_the_paper_slew_times_the_time_varying_part_changes_little():
    # "when the slewing time is longer than the time constant of the strongly excited modes ...
    # the time-varying feedback becomes negligible": both laws end within 10 % of the slew angle,
    # while on the fast slew above the constant law misses by more than 20 %.
    for name in RIGS:
        cfg = config.load(name)
        d = design(cfg)
        a = cfg.controller.slew_angle
        tv = slew_linear(d).e[-1][0] / cfg.signal_chain.c_p
        const = slew_linear(d, time_varying=False).e[-1][0] / cfg.signal_chain.c_p
        assert abs(tv) < 1e-3 * a
        assert abs(const - tv) < 0.10 * a


def test_schedule_gains_are_finite_and_grow_toward_tf():
    # Table 2's design (--gains table2): its strains weigh 1e-6 of the angle, so the constant loop
    # leaves the beam undamped and the terminal gains must do the work near t_f.
    d = design(config.with_gains(config.load("steel-beam"), "table2"))
    s = d.gain_schedule(dt=1e-3)
    assert np.all(np.isfinite(s.g)) and np.all(np.isfinite(s.Lff))
    norms = np.abs(s.Kx[:, 0, :]).max(axis=1)
    assert norms[-1] > 10 * norms[0]
    assert len(s.Kx) + len(s.Lff) == 1500
    assert s.phase(1.6) == ("const", -1) and s.phase(1.3)[0] == "ff" and s.phase(0.1)[0] == "tv"


def test_nearest_unique_matches_greedily_in_log_frequency_each_candidate_once():
    from labrig.control.modes import Mode, match_modes, nearest_unique

    # 1.0 Hz takes 0.9 (|ln 0.9| < |ln 1.2|); 1.1 Hz then gets 1.2, the nearest left
    assert nearest_unique([1.0, 1.1], [1.2, 0.9]) == [1, 0]
    # in the other order 1.1 Hz takes 1.2 first (|ln(1.2/1.1)| < |ln(0.9/1.1)|), 1.0 Hz gets 0.9
    assert nearest_unique([1.1, 1.0], [1.2, 0.9]) == [0, 1]
    # log distance, not linear: 2 Hz is nearer 1 Hz than 0.4 Hz is (ln 2 < ln 2.5)
    assert nearest_unique([1.0], [0.4, 2.0]) == [1]
    # more references than candidates: the first reference takes it, however far (no tolerance)
    assert nearest_unique([1.0, 5.0, 9.0], [4.0]) == [0, None, None]
    # a tolerance: within 30 % only
    assert nearest_unique([1.0, 5.0], [1.25, 7.0], max_ratio=1.3) == [0, None]
    assert nearest_unique([1.0], [1.31], max_ratio=1.3) == [None]
    modes = [Mode(0.3, 10.0), Mode(4.0, 2.0)]
    assert match_modes(modes, [4.2, 0.25, 12.0]) == [modes[1], modes[0], None]


def test_unstable_poles_finds_negative_damping_and_right_half_plane_poles_only():
    from labrig.control.modes import is_unstable, unstable_poles

    def pair(f_hz, zeta):                      # ẍ + 2ζω ẋ + ω² x = 0: poles −ζω ± iω√(1−ζ²)
        w = 2 * np.pi * f_hz
        return np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]])

    A = sla.block_diag(pair(0.5, 0.02), pair(7.0, -0.03), pair(3.0, 0.0),
                       [[0.0]], [[0.4]], [[-2.0]])
    modes, real = unstable_poles(A)
    assert (len(modes) == 1 and modes[0].frequency_hz == pytest.approx(7.0)
            and modes[0].damping_percent == pytest.approx(-3.0))
    assert real == [pytest.approx(0.4)]        # not the rigid pole at 0, nor the undamped 3 Hz pair
    assert is_unstable({"frequency_hz": 1.0, "damping_percent": -1e-3})
    # -1e-14 is the rounding of an undamped mode.
    assert not is_unstable({"frequency_hz": 1.0, "damping_percent": -1e-14})
