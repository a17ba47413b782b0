"""The truth model's transition cache: every piece and every step size (the period, the substeps,
each event bisection T/2^k) built when the DAQ opens, never inside a sample, and bit for bit the
matrix exponential computed afresh — so caching changes no result, only when the work is done."""

from __future__ import annotations

import numpy as np
import pytest

import labrig.sim.physics as physics
import labrig.sim.signals as signals
from labrig.sim import Fault, RigSim

from sim_helpers import clean

VARIANTS = {
    "rig file": None,  # backlash, friction, drag, i_a
    "defaults": {},    # linear pieces + the brake
    "substeps": {"substeps": 4, "event_bisections": 3, "backlash": {"enabled": True},
                 "friction": {"enabled": True}, "truth_modes": 3},
    "disconnected": clean(motor={"connected": False}, friction={"enabled": True}, truth_modes=2),
}


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a).tobytes()


def _levels(m, r):
    return range(m.base(r), m.max_level + 1)


@pytest.mark.parametrize("rig, variant", [("steel", v) for v in VARIANTS] + [("panel", "rig file")])
def test_cached_transitions_are_bit_identical_to_a_fresh_expm(rig, variant, request):
    cfg = request.getfixturevalue(rig)
    sim = RigSim(cfg, options=VARIANTS[variant])
    m = sim.model
    m.warm()                                          # both clamp states
    want = {(r, level) for r in m.regions() for level in _levels(m, r)}
    assert set(m._steps) == want                      # every piece, every level, nothing else
    for r, level in want:
        S = m.step_matrix(r, level)
        fresh = m._build_step(r, m.period / 2**level)
        assert _bits(S) == _bits(fresh), (r, level)
        assert not S.flags.writeable                  # shared between pieces and models


def test_open_warms_every_piece_of_the_clamp_state(steel):
    sim = RigSim(steel)
    assert not sim.model._steps
    with sim:
        m = sim.model
        assert set(m._steps) == {(r, level) for r in m.regions(clamp=False)
                                 for level in _levels(m, r)}
        assert len(m.regions(clamp=False)) == 2 * 2 * 3 * 3    # driven, brake, contact, slip


def test_no_matrix_exponential_inside_a_sample(steel, monkeypatch):
    """Through everything that switches pieces — backlash contact and separation, stick and slip,
    brake on while driven, the amplifier off, an amplifier fault, the watchdog, writes between
    sample instants — no sample computes a transition once the DAQ is open; a fixture clamp builds
    the clamped pieces in the fixture call, not in the samples after it."""
    calls = []
    real = physics.sla.expm
    monkeypatch.setattr(physics, "_SHARED_STEPS", {})      # nothing built by earlier tests
    monkeypatch.setattr(physics.sla, "expm", lambda a: calls.append(1) or real(a))
    sim = RigSim(steel)                            # the rig file's sim: every effect on
    w = steel.wiring
    rate = sim.config.sample_rate
    live, braked, off = (1 << w.enable_bit) | (1 << w.brake_bit), 1 << w.enable_bit, 0
    seen = set()
    real_step = sim.model.step_matrix

    def step_matrix(r, level):
        seen.add((r.driven, r.brake, r.contact, r.slip))
        return real_step(r, level)

    sim.model.step_matrix = step_matrix
    gain = steel.signal_chain.motor_gain

    def run(n, volts, do, write=True):
        for k in range(n):
            if write:
                sim._write(np.array([(volts(k) if callable(volts) else volts) / gain]), do)
            sim._read(0.1)

    with sim:
        n_open = len(calls)
        run(5, 0.0, off)
        run(400, lambda k: 4.0 if (k // 50) % 2 else -4.0, live)  # reversals: contact, stick–slip
        run(50, 4.0, braked)                                      # brake on while driven
        run(50, 0.0, off)
        sim.inject(Fault(kind="amp_fault", at=sim.time + 0.002, duration=0.02))
        run(40, 4.0, live)
        run(int(w.watchdog * rate) + 20, 0.0, live, write=False)   # trips
        sim.close()
        sim.open()
        run(20, 3.0, live)
        st = sim.stepper
        for ticks in (3, 517, st.ticks_per_sample + 5, 1):        # real-time writes: off-grid steps
            sim._write(np.array([-3.0 / gain]), live)
            st.advance(ticks)
        run(20, -3.0, live)
        assert len(calls) == n_open
        sim.fixture.set_angle(0.1)                                    # the clamped pieces, now
        n_clamp = len(calls)
        run(50, lambda k: 4.0 if k % 20 < 10 else -4.0, live)
        sim.fixture.release()
        run(50, 2.0, live)
        assert len(calls) == n_clamp
    assert {c for _, _, c, _ in seen} == {-1, 0, 1}
    assert {s for _, _, _, s in seen} == {-1, 0, 1}
    assert {(d, b) for d, b, _, _ in seen} == {(True, False), (True, True), (False, False),
                                               (False, True)}


def test_a_cached_run_is_bit_identical_to_an_uncached_one(steel):
    """Sample for sample and state for state, with events (tooth impacts, stick–slip) and drag."""
    def run(cached: bool):
        sim = RigSim(steel)
        m = sim.model
        if not cached:
            m.step_matrix = lambda r, level: m._build_step(r, m.period / 2**level)
        w = steel.wiring
        live = (1 << w.enable_bit) | (1 << w.brake_bit)
        out = []
        with sim:
            for k in range(160):
                v = 0.0 if k < 5 else (4.0 if k < 70 else -4.0)
                sim._write(np.array([v / steel.signal_chain.motor_gain]), live)
                s = sim._read(0.1)
                out.append(_bits(np.asarray(s.ai)) + _bits(sim.stepper.z))
        return out, sim.stepper

    cached, st = run(True)
    uncached, _ = run(False)
    assert cached == uncached
    assert st.region.contact == -1                   # the reversal crossed the dead zone


def test_noise_does_not_depend_on_the_block_size(steel, monkeypatch):
    """The noise and drift are drawn in blocks; a small block (so a refill fits in a sample period)
    gives the same streams, to the bit."""
    def stream(block):
        monkeypatch.setattr(signals, "BLOCK", block)
        inst = RigSim(steel).instruments
        return [inst.additive() for _ in range(2500)]

    ref = stream(1024)
    assert stream(64) == ref
    assert stream(7) == ref


def test_no_switching_function_is_built_inside_a_sample(steel):
    """The stepper's own per-piece data (ramped transitions, switching functions, constraint rows)
    is built with the model's transitions when the DAQ opens (and for the clamped pieces in the
    fixture call): the events of a run only look it up."""
    sim = RigSim(steel)
    st = sim.stepper
    gain = steel.signal_chain.motor_gain
    w = steel.wiring
    live = (1 << w.enable_bit) | (1 << w.brake_bit)

    def sizes():
        return (len(st._form_cache),
                sum(S is not None for row in st._ramped.values() for S in row),
                len(st._row_cache))

    def run(n, volts):
        contacts = set()
        for k in range(n):
            sim._write(np.array([volts(k) / gain]), live)
            sim._read(0.1)
            contacts.add(st.region.contact)
        return contacts

    with sim:
        built = sizes()
        assert built[0] > 0
        # impacts, partings
        assert run(400, lambda k: 4.0 if (k // 50) % 2 else -4.0) == {-1, 0, 1}
        assert sizes() == built
        sim.fixture.set_angle(0.1)
        clamped = sizes()
        run(50, lambda k: 4.0 if k % 20 < 10 else -4.0)
        assert sizes() == clamped


def test_noise_is_the_block_filtered_stream(steel):
    """The per-sample drift recursion gives, to the bit, what filtering each block of innovations
    with lfilter([1], [1, −a]) gives (how the streams were defined first)."""
    from scipy.signal import lfilter

    inst = RigSim(steel).instruments
    got = [inst.additive() for _ in range(3 * signals.BLOCK + 5)]
    ref = RigSim(steel).instruments                  # the same seeds, untouched
    n, a = ref.n_ai, ref._a
    drift = np.asarray(ref._drift)
    want = []
    while len(want) < len(got):
        white = ref._rng_noise.standard_normal((signals.BLOCK, n)) * ref.sigma
        xi = ref._rng_drift.standard_normal((signals.BLOCK, n)) * (ref._b * ref.drift_sigma)
        d, _ = lfilter([1.0], [1.0, -a], xi, axis=0, zi=(a * drift)[None, :])
        drift = d[-1]
        want += (ref.offsets + d + white).tolist()
    assert got == want[:len(got)]
