"""RigSim as a DAQ backend: the contract's device behaviour, the signal chain's constants, the
converters, determinism and the two time modes."""

from __future__ import annotations

import time

import numpy as np
import pytest

from drivers.chain import AnalogChannel
from drivers.daq import DeviceStatus, Sample
from drivers.faults import ReadTimeout
from labrig.sim import RigSim

from sim_helpers import build_rig, clean, drive


def test_power_up_and_sample_stream(steel):
    sim = RigSim(steel)
    assert (sim.n_ai, sim.n_ao, sim.sample_clock_hz, sim.watchdog_s) == (4, 1, 1000.0,
                                                                         steel.wiring.watchdog)
    with sim:
        out = sim.outputs
        assert out.ao == (0.0,) and out.do == 0 and not out.amplifier_live and out.brake_engaged
        samples = []
        for _ in range(50):
            sim.write([0.0], 0)
            samples.append(sim.read(0.1))
    assert [s.seq for s in samples] == list(range(50))
    t = np.array([s.t for s in samples])
    assert np.all(np.diff(t) > 0) and np.allclose(np.diff(t), 1e-3, atol=1e-12)
    assert sim.now() == samples[-1].t
    # normally-closed switches read high (not tripped) on both bits
    w = steel.wiring
    assert samples[-1].bit(w.limit_low_bit) and samples[-1].bit(w.limit_high_bit)
    # re-open: a fresh sequence, the clock still monotonic
    with sim:
        sim.write([0.0], 0)
        s = sim.read(0.1)
    assert s.seq == 0 and s.t > samples[-1].t


def test_deterministic_for_a_seed(steel):
    """The shipped rig (noise, drift, backlash, friction, drag all on): same seed, same samples."""
    def run(seed):
        rig = build_rig(steel, seed=seed)
        with rig:
            rig.enable()
            samples, _, _ = drive(rig, lambda k: 4.0 * np.sin(2 * np.pi * k / 700), 1500,
                                  engineering=False)
        return samples

    a, b, c = run(7), run(7), run(8)
    assert a == b
    assert a != c
    assert all(isinstance(s, Sample) for s in a)


def test_converters_match_analog_channel(steel):
    """The sim's inlined converter arithmetic is AnalogChannel's, bit for bit."""
    sim = RigSim(steel)
    rng = np.random.default_rng(0)
    volts = np.r_[rng.uniform(-12, 12, 3000), np.arange(-40, 40) * sim.instruments.adc.lsb_v / 2]
    adc = AnalogChannel(name="ref", range_v=steel.signal_chain.adc_range,
                        bits=steel.signal_chain.adc_bits)
    got, _ = sim.instruments.convert(list(volts))
    rail = sim.config.amp_rail
    assert np.array_equal(np.array(got), adc.quantize(np.clip(volts, -rail, rail)))
    dac = AnalogChannel(name="dac", range_v=steel.signal_chain.dac_range, bits=sim.config.dac_bits)
    assert [sim.instruments.dac_volts(v) for v in volts] == list(dac.quantize(volts))


def test_signal_chain_uses_the_true_constants(steel):
    """Volts at the ADC: pot c_p·MU·(θ − null) + offset; gauge strain_gain·c_s·ε + offset, with the
    sim's *true* constants (so calibration has something to find)."""
    opts = clean(true_c_p=0.1734, true_c_s=[2.70, 2.58, 2.66], pot_null=0.1,
                 offsets=[0.012, 0.031, -0.022, 0.017])
    sim = RigSim(steel, options=opts)
    sim.fixture.set_angle(0.4)
    sim.fixture.tip_deflection(0.03)
    with sim:
        sim.write([0.0], 0)
        s = sim.read(0.1)
    tr = sim.truth()
    w, chain = steel.wiring, steel.signal_chain
    assert s.ai[w.pot_channel] == pytest.approx(0.1734 * chain.machine_unit * (0.4 - 0.1) + 0.012,
                                                abs=1e-12)
    for k, (ch, cs, off) in enumerate(zip(w.strain_channels, [2.70, 2.58, 2.66],
                                          [0.031, -0.022, 0.017])):
        assert s.ai[ch] == pytest.approx(chain.strain_gain * cs * tr.strain[k] + off, abs=1e-12)
    # and the nominal Rig sensors therefore read slightly wrong: the pot by c_p_true/c_p
    rig = build_rig(steel, sim_options=opts)
    assert rig.pot.read(s) == pytest.approx((0.4 - 0.1) * 0.1734 / 0.17 + 0.012 / rig.pot.c_p,
                                            rel=1e-12)


def test_noise_and_drift_levels(steel):
    sigma = [0.002, 0.001, 0.001, 0.001]
    sim = RigSim(steel, options=clean(noise=sigma))
    with sim:
        ai = []
        for _ in range(4000):
            sim.write([0.0], 0)
            ai.append(sim.read(0.1).ai)
    assert np.allclose(np.std(ai, axis=0), sigma, rtol=0.05)
    assert np.allclose(np.mean(ai, axis=0), 0.0, atol=1e-4)


def test_amplifier_clamps_and_gates(steel):
    w = steel.wiring
    live = (1 << w.enable_bit) | (1 << w.brake_bit)
    sim = RigSim(steel.replace(limits={"motor_voltage": 20.0}), options=clean())
    with sim:
        sim.write([2.0], live)
        assert sim.truth().armature_v == pytest.approx(2.0 * 2.7, rel=1e-15)
        sim.write([9.0], live)
        assert sim.truth().armature_v == 20.0  # ±motor_voltage clamp
        sim.write([-12.0], live)
        assert sim.truth().armature_v == -20.0
        sim.write([2.0], 1 << w.brake_bit)     # brake off, amp disabled
        assert sim.truth().armature_v == 0.0 and not sim.outputs.amplifier_live
        sim.write([2.0], 1 << w.enable_bit)    # enabled but braked
        assert sim.outputs.amplifier_live and sim.outputs.brake_engaged


def test_overrange_status_when_the_rail_reaches_the_adc_range(steel):
    sim = RigSim(steel, options=clean(amp_rail=10.0))
    sim.fixture.set_state(theta=8.0)         # 13.6 V at the pot's ADC input
    with sim:
        sim.write([0.0], 0)
        raw = sim._read(0.1)                 # the backend hook: the status before SampleCheck
    assert raw.status & DeviceStatus.OVERRANGE


def test_realtime_paces_reads_on_the_monotonic_clock(steel):
    rig = build_rig(steel, sim_options=clean(sample_rate=100.0), realtime=True)
    with rig:
        t0 = time.monotonic()
        samples = []
        for _ in range(10):
            rig.command(0.0)
            samples.append(rig.read())
        wall = time.monotonic() - t0
        with pytest.raises(ReadTimeout):
            rig.command(0.0)
            rig.read(timeout=1e-3)              # the next sample is ~10 ms away
    assert wall >= 0.009 * 10                   # paced by the sample clock (a lower bound only)
    t = np.array([s.t for s in samples])
    assert np.allclose(np.diff(t), 0.01, atol=1e-9)
    assert t[-1] <= time.monotonic()
    # writes act from their own instant, but the mechanics never run ahead of the next sample
    assert len(samples) * 0.01 <= rig.sim.time <= (len(samples) + 1) * 0.01


def test_truth_reports_state_without_the_daq(panel):
    sim = RigSim(panel, options=clean(truth_modes=4))
    sim.fixture.set_state(theta=0.2, q=[0.01, -0.002])
    tr = sim.truth()
    phi_tip = sim.model.modes.phi(panel.beam.length)
    assert tr.theta == 0.2 and tr.q.tolist() == [0.01, -0.002, 0.0, 0.0]
    assert tr.tip_deflection == pytest.approx(phi_tip[0] * 0.01 - phi_tip[1] * 0.002)
    assert tr.strain.shape == (3,) and tr.t == 0.0


def _drive_with_idle(rig, volts, n, *, idle, faults=(), errors=None):
    """``drive`` with ``DAQ.idle()`` after every write, as the real-time loop calls it; a fault
    raised by a read is appended to ``errors`` (as its type and the read's index) and the run goes
    on."""
    for f in faults:
        rig.sim.inject(f)
    samples = []
    for k in range(n):
        rig.command(volts(k))
        if idle:
            rig.daq.idle()
        try:
            samples.append(rig.read())
        except Exception as exc:
            if errors is None:
                raise
            errors.append((k, type(exc).__name__))
    return samples


def test_idle_computes_the_same_samples_ahead(steel):
    """DAQ.idle() moves the next sample's physics and conversion before the read: the samples are
    the same, bit for bit (shipped sim section: noise, drift, backlash, friction, drag), and the
    faults still surface at their instants."""
    from labrig.sim import Fault

    def run(idle, faults=()):
        rig = build_rig(steel, seed=3)
        errors = []
        with rig:
            rig.enable()
            samples = _drive_with_idle(rig, lambda k: 4.0 * np.sin(2 * np.pi * k / 700), 1200,
                                       idle=idle, faults=faults, errors=errors)
        return samples, errors

    assert run(True) == run(False)
    faults = [Fault(kind="stale", at=0.300), Fault(kind="drop", at=0.500, count=3)]
    (a, err_a), (b, err_b) = run(True, faults), run(False, faults)
    assert a == b and err_a == err_b
    kinds = [e[1] for e in err_a]
    assert kinds[0] == "StaleSample" and "DroppedSamples" in kinds


def test_a_fixture_edit_after_idle_voids_the_sample_computed_ahead(steel):
    rig = build_rig(steel, seed=3)
    with rig:
        rig.enable()
        _drive_with_idle(rig, lambda k: 2.0, 100, idle=True)
        rig.command(2.0)
        rig.daq.idle()
        assert rig.read() is rig.sim._last                 # no edit: the sample computed ahead
        rig.command(2.0)
        rig.daq.idle()
        ahead = rig.sim._ready[1]
        rig.sim.fixture.set_state(q=[0.02])
        s = rig.read()
    assert s.t == ahead.t and s.seq == ahead.seq
    root = steel.wiring.strain_channels[0]
    # the bent beam (q1 = 2 cm: ~35 noise σ at the root gauge), not the sample before the edit
    assert abs(s.ai[root] - ahead.ai[root]) > 0.01


@pytest.mark.parametrize("rig", ["panel", "steel"])
def test_a_write_of_floats_is_the_write_of_their_array(rig, request):
    """DAQ.write's clean case reaches RigSim through _write_floats (the floats themselves, no
    array); every write of the same volts through the general path (an array: RigSim._write)
    gives the same outputs, states and samples, bit for bit — repeats (the keep-alive), the
    amplifier and the brake switched, −0.0, the DAC's ends and beyond, a trip and a re-open."""
    cfg = request.getfixturevalue(rig)
    fast, ref = RigSim(cfg, seed=4), RigSim(cfg, seed=4)
    seen = []
    hook = fast._write_floats

    def counted(ao, do):
        seen.append(do)
        hook(ao, do)

    fast._write_floats = counted
    w = cfg.wiring
    live, braked = (1 << w.enable_bit) | (1 << w.brake_bit), 1 << w.enable_bit
    gain = cfg.signal_chain.motor_gain
    rng = np.random.default_rng(7)
    volts = [0.0, -0.0, 1.0, 1.0, -3.0, 50.0, -50.0, 1e-9, -1e-9]
    volts += (rng.standard_normal(200) * 4.0).tolist()
    with fast, ref:
        for k, v in enumerate(volts):
            do = braked if k % 17 == 5 else (0 if k % 29 == 7 else live)
            n = fast.n_ao
            fast.write([v / gain] + [0.0] * (n - 1), do)
            ref.write(np.array([v / gain] + [0.0] * (n - 1)), do)
            assert fast.outputs == ref.outputs
            assert fast.stepper.z.tobytes() == ref.stepper.z.tobytes()
            assert fast.read(0.1) == ref.read(0.1)
        # the watchdog trips both alike (no write for longer than it), and a re-open clears it
        for _ in range(int(w.watchdog * fast.sample_clock_hz) + 3):
            assert fast._read(0.1) == ref._read(0.1)          # the device's side: tripped too
        assert fast._tripped and ref._tripped
    assert len(seen) == len(volts)
    with fast, ref:
        fast.write([0.5 / gain] + [0.0] * (fast.n_ao - 1), live)
        ref.write(np.array([0.5 / gain] + [0.0] * (ref.n_ao - 1)), live)
        assert fast.outputs == ref.outputs and not fast._tripped
        assert fast.read(0.1) == ref.read(0.1)
