"""Physics of the simulated rig against independent truth: conservation laws, the backlash dead
zone, air drag against its closed-form energy loss, friction and the brake."""

from __future__ import annotations

import numpy as np
import pytest

from labrig.model.beam import CantileverModes
from labrig.model.plant import build_plant
from labrig.sim import RigSim

from sim_helpers import build_rig, clean, drive, peaks

# motor disconnected: no drive, no back-EMF, no drag
FREE = {"connected": False, "gear_drag": False}


def test_free_vibration_conserves_energy_and_momentum(panel):
    """No input, no damping, 6 coupled truth modes, hub free (brake released, motor disconnected):
    energy and angular momentum about the shaft, computed from the truth state with the matrices of
    build_plant (not the sim's), are constant over 10 s."""
    rig = build_rig(panel, sim_options=clean(motor=FREE))
    plant = build_plant(panel, n_modes=6, coupling="coupled")

    def energy_momentum(tr):
        q, v = np.r_[tr.theta, tr.q], np.r_[tr.dtheta, tr.dq]
        return 0.5 * v @ plant.M @ v + 0.5 * q @ plant.K @ q, plant.M[0] @ v

    with rig:
        rig.amplifier.release_brake()
        rig.command(0.0)
        rig.sim.fixture.tip_deflection(0.20)     # bend the panel, hold the hub ...
        rig.sim.fixture.release()                # ... and let go
        e0, p0 = energy_momentum(rig.sim.truth())
        _, _, truths = drive(rig, 0.0, 10_000, engineering=False)
    e = np.array([energy_momentum(tr)[0] for tr in truths])
    p = np.array([energy_momentum(tr)[1] for tr in truths])
    theta = np.array([tr.theta for tr in truths])
    assert truths[-1].t == pytest.approx(10.0)
    assert np.max(np.abs(e - e0)) / e0 < 1e-4
    assert np.max(np.abs(p - p0)) < 1e-9 * np.sqrt(e0)
    assert np.ptp(theta) > 0.01  # the hub really swings: energy moves between hub and beam


def _backlash_run(cfg, gap):
    rig = build_rig(cfg, sim_options=clean(truth_modes=3, backlash={"enabled": True, "gap": gap}))
    with rig:
        rig.enable()
        return drive(rig, lambda k: 3.0 if k < 500 else -3.0, 900)


def test_backlash_dead_zone_on_command_reversal(steel):
    """Hub angle (pot, through the Rig) against motor-side angle (truth): a hysteresis of exactly
    the gap — the hub lags the motor by gap/2 while driven forward and leads it by gap/2 after the
    reversal, with a free flight in between during which the hub side conserves its momentum."""
    gap = 0.01
    _, readings, truths = _backlash_run(steel, gap)
    lag = np.array([r.theta - tr.theta_motor for r, tr in zip(readings, truths)])
    contact = np.array([tr.contact for tr in truths])
    forward = contact[:500] == 1
    assert forward[100:].all()
    assert np.allclose(lag[:500][forward], -gap / 2, atol=1e-9)
    assert contact[-1] == -1 and lag[-1] == pytest.approx(gap / 2, abs=1e-9)
    assert np.ptp(lag) == pytest.approx(gap, rel=1e-6)
    free = np.flatnonzero(contact[500:] == 0) + 500
    assert free.size >= 5                   # the dead zone takes time to cross
    # In free flight the hub side is a free body: its angular momentum m[0,:]·(θ̇, q̇) is constant.
    m = build_plant(steel, n_modes=3, coupling="coupled").M.copy()
    m[0, 0] -= steel.motor.I_m * steel.motor.N_g**2
    # the first free flight, until the teeth near the far side (where an impact may follow)
    run = []
    for i in range(free[0], len(truths)):
        if contact[i] != 0 or truths[i].theta_motor - truths[i].theta < -0.9 * gap / 2:
            break
        run.append(i)
    assert len(run) >= 50
    p = np.array([m[0] @ np.r_[truths[i].dtheta, truths[i].dq] for i in run[1:]])
    assert np.ptp(p) < 1e-9 * max(1.0, np.max(np.abs(p)))


def test_backlash_off_has_no_dead_zone(steel):
    rig = build_rig(steel, sim_options=clean(truth_modes=3))
    with rig:
        rig.enable()
        _, readings, truths = drive(rig, lambda k: 3.0 if k < 200 else -3.0, 400)
    assert all(r.theta == pytest.approx(tr.theta_motor, abs=1e-12)
               for r, tr in zip(readings, truths))


def _decrements(cfg, drag: bool, zeta: float, amplitude: float, **drag_extra):
    """Hub clamped, first cantilever mode alone at ``amplitude`` (m, modal); log decrements of the
    root gauge's converter volts (no offsets: volts ∝ strain ∝ q1) and the modal peak amplitudes."""
    opts = clean(modal_damping=[zeta],
                 drag={"enabled": drag, "width": 0.0762, "Cd": 1.98, **drag_extra})
    rig = build_rig(cfg, sim_options=opts)
    with rig:
        rig.sim.fixture.set_angle(0.0)
        rig.sim.fixture.set_state(q=[amplitude])
        samples, _, _ = drive(rig, 0.0, 7500, engineering=False)
    root = cfg.wiring.strain_channels[0]
    volts = np.array([s.ai[root] for s in samples])
    a = peaks(volts * np.sign(volts[np.argmax(np.abs(volts[:100]))]))
    volts_per_q = (cfg.signal_chain.strain_gain * cfg.signal_chain.c_s[0] * cfg.beam.h
                   * abs(CantileverModes(cfg.beam.length, 1).ddphi(0.0)[0]))
    return np.log(a[:-1] / a[1:]), a / volts_per_q


def test_air_drag_raises_first_mode_decay(steel):
    """Log decrement of mode 1 with and without drag. Without: 2πζ/√(1−ζ²). With: the excess is the
    closed-form energy loss of quadratic drag on one mode, δ = (4/3) ρ_air C_d w a ∫|φ₁|³dx / (ρℓ)
    at the cycle's mean modal amplitude a (the integral by an independent quadrature here)."""
    zeta, a0 = 0.002, 0.025
    d_off, _ = _decrements(steel, False, zeta, a0)
    d_on, amps = _decrements(steel, True, zeta, a0)
    assert np.allclose(d_off, 2 * np.pi * zeta / np.sqrt(1 - zeta**2), rtol=1e-3)
    assert np.all(d_on > 1.5 * d_off[:len(d_on)])
    x = np.linspace(0.0, steel.beam.length, 40_001)
    i3 = np.trapezoid(np.abs(CantileverModes(steel.beam.length, 1).phi(x)[:, 0]) ** 3, x)
    per_metre = (4 / 3) * 1.204 * 1.98 * 0.0762 * i3 / (steel.beam.rho * steel.beam.length)
    excess = d_on - d_off[:len(d_on)]
    assert np.allclose(excess, per_metre * np.sqrt(amps[:-1] * amps[1:]), rtol=0.01)


def test_coulomb_friction_holds_below_and_slides_above(steel):
    """Friction on the motor side: a torque below the Coulomb level does not turn the shaft; above
    it, the steady speed is (τ − T_c)/(back-EMF + gear drag)."""
    tc = 1.0
    opts = clean(truth_modes=3, friction={"enabled": True, "torque": tc})
    per_volt = steel.motor.N_g * steel.motor.k_t / steel.motor.R_a
    mot = steel.motor
    damping = (mot.k_t * mot.k_b / mot.R_a + mot.c_v) * mot.N_g**2
    for volts, moving in ((0.8 * tc / per_volt, False), (3.0, True)):
        rig = build_rig(steel, sim_options=opts)
        with rig:
            rig.enable()
            _, _, truths = drive(rig, volts, 1500, engineering=False)
        if moving:
            assert truths[-1].dtheta == pytest.approx((volts * per_volt - tc) / damping, rel=1e-3)
        else:
            assert abs(truths[-1].theta) < 1e-6


def test_engaged_brake_stops_the_hub(steel):
    """safe() engages the spring brake: a slewing hub stops within about J·ω/T_brake."""
    rig = build_rig(steel, sim_options=clean(truth_modes=3))
    with rig:
        rig.enable()
        drive(rig, 10.0, 300, engineering=False)
        w0 = rig.sim.truth().dtheta
        rig.safe()
        for _ in range(400):
            rig.safe()
            rig.read()
        tr = rig.sim.truth()
    assert w0 > 0.2
    assert abs(tr.dtheta) < 1e-4
    assert not rig.sim.outputs.amplifier_live and rig.sim.outputs.brake_engaged


def test_clamp_and_tip_deflection_fixture(steel):
    """fixture.tip_deflection puts the clamped beam at rest in its static shape: the tip is where
    asked and the root strain is the beam-theory value h·F·ℓ/EI to the modal truncation (6
    modes)."""
    sim = RigSim(steel, options=clean())
    sim.fixture.set_angle(0.3)
    force = sim.fixture.tip_deflection(0.05)
    tr = sim.truth()
    assert tr.clamped and tr.theta == 0.3 and tr.tip_deflection == pytest.approx(0.05, rel=1e-12)
    # static cantilever: δ = Fℓ³/3EI, root moment Fℓ
    assert force == pytest.approx(0.05 * 3 * steel.beam.EI / steel.beam.length**3, rel=2e-3)
    assert tr.strain[0] == pytest.approx(steel.beam.h * force * steel.beam.length / steel.beam.EI,
                                         rel=0.1)
    with sim:
        for _ in range(50):
            sim.write([0.0], 0)
            sim.read(0.1)
    assert sim.truth().tip_deflection == pytest.approx(0.05, rel=1e-9)   # held: no ring-down
    assert sim.truth().theta == 0.3


def test_oscillatory_flow_drag_follows_the_keulegan_carpenter_law(steel):
    """With ``kc_coefficient`` a, each point's C_d is a·KC^(−1/3) (clipped to [Cd, Cd_max]) with
    KC = 2πA/w from its last half-cycle amplitude A = a_q|φ₁(x)|. The log decrement's excess is then
    the closed form above with C_d inside the integral:
    (4/3) ρ_air w a_q ∫ C_d(x)|φ₁|³ dx / (ρℓ)."""
    zeta, a0, kc_a, w = 0.002, 0.025, 8.0, 0.0762
    d_off, _ = _decrements(steel, False, zeta, a0)
    d_const, _ = _decrements(steel, True, zeta, a0)
    d_kc, amps = _decrements(steel, True, zeta, a0, kc_coefficient=kc_a)
    n = len(d_kc)
    assert n >= 4
    x = np.linspace(0.0, steel.beam.length, 40_001)
    phi = np.abs(CantileverModes(steel.beam.length, 1).phi(x)[:, 0])
    # The first decrement starts from rest (no half cycle yet: steady C_d), the rest are
    # oscillatory.
    for k in range(2, n):
        a_prev = amps[k]  # amplitude of the half cycle before this cycle (≈ the cycle's)
        cd = np.clip(kc_a * (2 * np.pi * a_prev * np.maximum(phi, 1e-12) / w) ** (-1 / 3),
                     1.98, 20.0)
        i3 = np.trapezoid(cd * phi**3, x)
        expected = ((4 / 3) * 1.204 * w * i3 / (steel.beam.rho * steel.beam.length)
                    * np.sqrt(amps[k] * amps[k + 1]))
        assert d_kc[k] - d_off[k] == pytest.approx(expected, rel=0.01)
    # Short strokes drag much harder than the steady coefficient says (KC ~ 0.5–2 here).
    assert np.all(d_kc[2:n] - d_off[2:n] > 2.0 * (d_const[2:n] - d_off[2:n]))


def _drag_track_reference(m, z, st):
    """The oscillatory-flow bookkeeping of TruthModel.drag_track as whole-array operations (its
    first formulation), on its own state ``st``; returns C_d."""
    a, w, cd_lo, cd_hi, half_min = m._kc
    uv = m._drag_UV @ z
    n = uv.size // 2
    u, v = uv[:n], uv[n:]
    if st.get("turn") is None:
        st.update(turn=u.copy(), sign=np.sign(v), amp=np.full(n, np.inf), cd=m.drag_cd)
        return st["cd"]
    sign = st["sign"]
    unset = sign == 0.0
    sign[unset] = np.sign(v[unset])
    half = 0.5 * np.abs(u - st["turn"])
    rev = (v * sign < 0.0) & (half >= half_min)
    st["amp"][rev] = half[rev]
    st["turn"][rev] = u[rev]
    sign[rev] = -sign[rev]
    half[rev] = 0.0
    if rev.any() or (half > st["amp"]).any():
        kc = np.maximum(np.maximum(st["amp"], half) * (2.0 * np.pi / w), 1e-12)
        st["cd"] = np.clip(a * kc ** (-1.0 / 3.0), cd_lo, cd_hi)
    return st["cd"]


def test_drag_tracking_matches_its_array_formulation(steel):
    """drag_track keeps its per-point stroke bookkeeping in Python floats (cheaper than a dozen
    small array operations); C_d must be, to the bit, what the whole-array formulation gives,
    through a slew, its reversals and a ring-down."""
    sim = RigSim(steel)                             # the rig file's sim: KC-law drag, backlash
    m = sim.model
    assert m._kc is not None
    gain = steel.signal_chain.motor_gain
    w = steel.wiring
    live = (1 << w.enable_bit) | (1 << w.brake_bit)
    ref: dict = {}
    updates = 0
    with sim:
        for k in range(1200):
            volts = 0.0 if k < 5 or k > 800 else (4.0 if (k // 150) % 2 else -4.0)
            sim._write(np.array([volts / gain]), live)
            sim._read(0.1)
            if not sim._k & 3:                       # _acquire tracked C_d at this sample
                before = ref.get("cd")
                want = _drag_track_reference(m, sim.stepper.z, ref)
                updates += want is not before
                assert np.array_equal(m.drag_cd, want), k
    assert updates > 10
