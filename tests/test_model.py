"""The beam/plant model against closed forms and independent quadrature (Eqs. 1–26)."""

import numpy as np
import pytest
from scipy.integrate import quad

from labrig import config
from labrig.model import CantileverModes, build_plant, cantilever_roots


def test_cantilever_roots_match_the_closed_form_table():
    # Roots of cos βℓ cosh βℓ = −1 as tabulated (Blevins): 1.87510, 4.69409, 7.85476, 10.99554.
    np.testing.assert_allclose(cantilever_roots(4),
                               [1.875104069, 4.694091133, 7.854757438, 10.995540735], rtol=1e-9)
    b = cantilever_roots(12)
    # cos βℓ cosh βℓ = −1 written without overflow: cos βℓ + 1/cosh βℓ = 0.
    np.testing.assert_allclose(np.cos(b) + 1.0 / np.cosh(b), 0.0, atol=1e-14)


def test_steel_beam_open_loop_frequencies_within_0p1_percent_of_the_closed_form():
    cfg = config.load("steel-beam")
    p = build_plant(cfg)
    # ω_i = (β_iℓ)² √(EI/(ρℓ⁴)) with the rig's own numbers, and the paper's 0.6748 / 4.2287 /
    # 11.840 Hz.
    EI, rho, L = 0.7060, 0.4792, 1.0033
    closed = np.array([1.87510, 4.69409, 7.85476]) ** 2 * np.sqrt(EI / (rho * L**4)) / (2 * np.pi)
    np.testing.assert_allclose(p.omega / (2 * np.pi), closed, rtol=1e-5)
    np.testing.assert_allclose(p.omega / (2 * np.pi), [0.6748, 4.2287, 11.840], rtol=1e-3)
    # The decoupled plant's flexible eigenvalues are exactly the cantilever frequencies.
    lam = np.linalg.eigvals(p.A)
    osc = np.sort(np.abs(lam[lam.imag > 1e-6])) / (2 * np.pi)
    np.testing.assert_allclose(osc, [0.6748, 4.2287, 11.840], rtol=1e-3)


@pytest.mark.parametrize("n", [1, 3, 12])
def test_mode_integrals_match_quadrature_to_1e10(n):
    L = 1.7
    m = CantileverModes(L, n)

    def f(x, i):
        return m.phi(x)[i]

    def integral(g, *args):
        # The mode indices go through quad's args, so no closure holds a loop variable.
        return quad(g, 0, L, args=args, limit=500, epsabs=1e-13, epsrel=1e-13)[0]

    for i in range(n):
        assert integral(lambda x, i: f(x, i) ** 2, i) == pytest.approx(L, rel=1e-10)
        assert integral(lambda x, i: x * f(x, i), i) == pytest.approx(m.first_moment()[i],
                                                                      rel=1e-10, abs=1e-12)
        assert integral(lambda x, i: m.ddphi(x)[i] ** 2, i) == pytest.approx(m.beta[i] ** 4 * L,
                                                                             rel=1e-10)
        for j in range(i):
            assert abs(integral(lambda x, i, j: f(x, i) * f(x, j), i, j)) < 1e-10 * L


def test_mode_shapes_satisfy_the_clamped_free_boundary_conditions():
    m = CantileverModes(2.0, 10)
    np.testing.assert_allclose(m.phi(0.0), 0, atol=1e-12)
    np.testing.assert_allclose(m.dphi(0.0), 0, atol=1e-11)
    np.testing.assert_allclose(m.ddphi(2.0) / m.beta**2, 0, atol=1e-10)     # no moment at the tip
    # The tip value is ±2 in this normalisation.
    np.testing.assert_allclose(np.abs(m.phi(2.0)), 2.0, rtol=1e-10)
    # Curvature from the analytic second derivative agrees with a finite difference of φ.
    x, h = 0.7, 1e-4
    fd = (m.phi(x + h) - 2 * m.phi(x) + m.phi(x - h)) / h**2
    np.testing.assert_allclose(m.ddphi(x), fd, rtol=1e-5)


def test_mass_matrix_and_motor_terms_follow_eq_19():
    cfg = config.load("solar-panel")
    p = build_plant(cfg)
    rho, L = cfg.beam.rho, cfg.beam.length
    mot = cfg.motor
    assert p.M[0, 0] == pytest.approx(rho * L**3 / 3 + mot.I_m * mot.N_g**2, rel=1e-12)
    c = [quad(lambda x, i: rho * x * p.modes.phi(x)[i], 0, L, args=(i,), epsabs=1e-13)[0]
         for i in range(3)]
    np.testing.assert_allclose(p.M[1:, 0], c, rtol=1e-10)
    np.testing.assert_allclose(p.M[0, 1:], c, rtol=1e-10)          # coupled
    assert p.D[0, 0] == pytest.approx((mot.k_t * mot.k_b / mot.R_a + mot.c_v) * mot.N_g**2,
                                      rel=1e-12)
    assert p.b[0] == pytest.approx(mot.N_g * mot.k_t / mot.R_a, rel=1e-12)
    # c_v is "4 % of the back-EMF term".
    assert mot.c_v == pytest.approx(0.04 * mot.k_t * mot.k_b / mot.R_a, rel=1e-3)
    dec = build_plant(cfg, coupling="decoupled")
    assert np.all(dec.M[0, 1:] == 0) and np.all(dec.M[1:, 0] != 0)


def test_measurement_matrix_is_eq_26_at_any_gauge_positions():
    cfg = config.load("steel-beam")
    cfg2 = cfg.replace(beam={"gauges": [0.1, 0.35, 0.6, 0.9]},
                       signal_chain={"c_s": [1.0, 2.0, 3.0, 4.0]},
                       wiring={"strain_channels": [1, 2, 3, 4]}, controller={"Q": [1.0] * 10})
    p = build_plant(cfg2, n_modes=4)
    x = np.array([0.1, 0.35, 0.6, 0.9]) * cfg.beam.length
    assert p.C_hat.shape == (5, 5)
    assert p.C_hat[0, 0] == cfg.signal_chain.c_p
    for k in range(4):
        for i in range(4):
            expect = (k + 1) * cfg.beam.h * p.modes.ddphi(x[k])[i]
            assert p.C_hat[1 + k, 1 + i] == pytest.approx(expect, rel=1e-14)
    # C = blockdiag(Ĉ, Ĉ) maps (q, q̇) to (e, ė).
    np.testing.assert_array_equal(p.C[:5, :5], p.C_hat)
    np.testing.assert_array_equal(p.C[5:, 5:], p.C_hat)
    assert not p.C[:5, 5:].any() and not p.C[5:, :5].any()


def test_armature_current_state_reduces_to_the_paper_model_when_la_is_small():
    cfg = config.load("steel-beam")
    slow = build_plant(cfg)
    fast = build_plant(cfg.replace(motor={"L_a": 1e-7}), armature_current=True)
    # The extra pole sits at about −R_a/L_a; the others are those of the paper's model.
    lam_slow = np.sort_complex(np.linalg.eigvals(slow.A))
    lam_fast = np.linalg.eigvals(fast.A)
    assert np.min(lam_fast.real) < -0.5 * 3.7 / 1e-7
    kept = np.sort_complex(lam_fast[np.abs(lam_fast) < 1e4])
    np.testing.assert_allclose(kept, lam_slow, rtol=1e-4, atol=1e-6)
