"""The compiled plain period (labrig/sim/_step.c, chosen by labrig.sim.kernels) against the numpy
reference path it replaces: the same inputs give the same samples and the same states, bit for
bit, through everything that switches pieces (tooth impacts, stick–slip, the brake, the amplifier
off, a tip load, the clamp, faults, the watchdog), on both shipped rigs with their rig files'
``sim:`` sections (every effect on). The reference is the numpy code, run in the same process with
the compiled path switched off; the compiled code's every outcome (the period kept, an event
located in Python, the reference path after a write) is shown to have occurred."""

from __future__ import annotations

import contextlib
import hashlib
import shutil

import numpy as np
import pytest

import labrig.sim.kernels as kernels
from labrig.sim import Fault, RigSim


def _compiler() -> bool:
    return any(shutil.which(c) for c in ("cc", "gcc", "clang"))


def _need_compiled() -> None:
    if kernels.step_module() is None:
        if not _compiler() or kernels.status().startswith("numpy (the reference path"):
            pytest.skip(f"no compiled step here: {kernels.status()}")
        pytest.fail(f"a C compiler is here but the compiled step is not used: {kernels.status()}")


class _Counting:
    """The compiled Model with its outcomes counted: the period's None (kept), -1 (reference), a
    piece (event); the event path's answers (located, propagated, classified) and its declines
    (None: a transition not built yet, the Python twin ran)."""

    def __init__(self, kernel) -> None:
        self.kernel = kernel
        self.seen = {"kept": 0, "reference": 0, "event": 0, "located": 0, "propagated": 0,
                     "classified": 0, "declined": 0}

    def period(self, *args):
        got = self.kernel.period(*args)
        self.seen["kept" if got is None else ("reference" if got == -1 else "event")] += 1
        return got

    def locate(self, *args):
        got = self.kernel.locate(*args)
        self.seen["located" if got is not None else "declined"] += 1
        return got

    def propagate(self, *args):
        got = self.kernel.propagate(*args)
        self.seen["propagated" if got is not None else "declined"] += 1
        return got

    def classify(self, *args):
        self.seen["classified"] += 1
        return self.kernel.classify(*args)


def _script(sim: RigSim, cfg):
    """The inputs: reversals (impacts, stick–slip), the brake on while driven, the amplifier off,
    an amplifier fault and a noise burst, a tip load, the clamp and its release, the watchdog's
    trip and a re-open. Yields after each read: (sample, state, piece)."""
    w = cfg.wiring
    gain = cfg.signal_chain.motor_gain
    live, braked, off = (1 << w.enable_bit) | (1 << w.brake_bit), 1 << w.enable_bit, 0

    def run(n, volts, do, write=True):
        for k in range(n):
            if write:
                v = volts(k) if callable(volts) else volts
                sim._write(np.array([v / gain]), do)
            s = sim._read(0.1)
            yield s, sim.stepper.z.copy(), sim.stepper.region

    with sim:
        yield from run(5, 0.0, off)
        yield from run(900, lambda k: 4.0 if (k // 150) % 2 else -4.0, live)
        yield from run(60, 4.0, braked)
        yield from run(80, 0.0, off)
        sim.inject(Fault(kind="amp_fault", at=sim.time + 0.002, duration=0.02))
        sim.inject(Fault(kind="noise_burst", channel=w.strain_channels[0], sigma=0.05,
                         at=sim.time + 0.001, duration=0.01))
        yield from run(60, 4.0, live)
        sim.fixture.tip_load(0.2)
        yield from run(200, lambda k: 3.0 if k % 80 < 40 else -3.0, live)
        # Held by the brake under a tip load beyond the Coulomb torque, then released: the write
        # leaves the stuck piece (the reference path's _settle breaks it away).
        sim.fixture.tip_load(2.0)
        yield from run(300, 0.0, off)
        yield from run(100, 0.0, live)
        sim.fixture.set_angle(0.05)
        yield from run(100, lambda k: 4.0 if k % 20 < 10 else -4.0, live)
        sim.fixture.release()
        sim.fixture.tip_load(0.0)
        yield from run(200, 2.0, live)
        yield from run(int(w.watchdog * sim.config.sample_rate) + 20, 0.0, live, write=False)
        sim.close()
        sim.open()
        yield from run(300, lambda k: -4.0 if k < 150 else 4.0, live)


def _run(cfg, compiled: bool):
    with contextlib.nullcontext() if compiled else kernels.reference():
        sim = RigSim(cfg, seed=7)
    assert sim.stepper.compiled == compiled
    assert (sim.instruments._volts is not None) == compiled
    counting = None
    if compiled:
        counting = sim.stepper._kernel = _Counting(sim.stepper._kernel)
    out = [(s.t, s.seq, np.asarray(s.ai).tobytes(), s.di, int(s.status), z.tobytes(), r)
           for s, z, r in _script(sim, cfg)]
    return out, counting


@pytest.mark.parametrize("rig", ["steel", "panel"])
def test_the_compiled_step_gives_the_numpy_paths_samples_and_states_bit_for_bit(rig, request):
    _need_compiled()
    cfg = request.getfixturevalue(rig)
    want, _ = _run(cfg, False)
    got, counting = _run(cfg, True)
    assert len(got) == len(want)
    first = next((k for k, (a, b) in enumerate(zip(got, want)) if a != b), None)
    assert first is None, f"{rig}: sample {first} differs: {got[first]} vs {want[first]}"
    # Every outcome of the compiled period happened (so each was compared), most periods kept.
    seen = counting.seen
    assert seen["event"] > 10 and seen["reference"] > 0 and seen["kept"] > 0.8 * len(got), seen
    # ... and the compiled event path answered (located, propagated, classified) many times
    assert min(seen["located"], seen["propagated"], seen["classified"]) > 10, seen
    pieces = {(r.driven, r.brake, r.clamp, r.contact, r.slip) for *_, r in got}
    assert {p[3] for p in pieces} == {-1, 0, 1} and {p[4] for p in pieces} == {-1, 0, 1}
    assert {p[2] for p in pieces} == {False, True}


def test_two_compiled_runs_of_one_seed_are_the_same_bits(steel):
    _need_compiled()
    digests = []
    for _ in range(2):
        got, _ = _run(steel, True)
        h = hashlib.sha256()
        for t, seq, ai, di, status, z, _r in got:
            h.update(np.array([t, seq, di, status], dtype=float).tobytes() + ai + z)
        digests.append(h.hexdigest())
    assert digests[0] == digests[1]


def test_the_binding_products_are_numpys():
    """The bound BLAS gives numpy's own products; another library is refused in one line."""
    _need_compiled()
    step = kernels.step_module()
    assert kernels._self_check(step) is None
    rng = np.random.default_rng(3)
    for m, n in ((35, 35), (4, 23), (16, 8)):
        a, x = rng.standard_normal((m, n)), rng.standard_normal(n)
        y = np.empty(m)
        step.gemv(a, m, n, x, y)
        assert y.tobytes() == a.dot(x).tobytes()
        assert step.dot(a[1], x) == a[1].dot(x)
    with pytest.raises(OSError, match="not loaded in this process"):
        step.bind("/nonexistent/libblas.so", "cblas_dgemv", "cblas_ddot")
    with pytest.raises(ValueError, match="S must be 1225 float64 values"):
        step.Piece(35, np.zeros(34), None, None, 0.0, 0, None)


def test_the_environment_forces_the_reference_path(monkeypatch):
    monkeypatch.setenv(kernels.ENV, "numpy")
    mod, why = kernels._load()
    assert mod is None and why == "numpy (the reference path: LABRIG_SIM_KERNEL=numpy)"
    monkeypatch.delenv(kernels.ENV)
    mod, why = kernels._load()
    assert (mod is None) == why.startswith("numpy")


def test_reference_forces_the_numpy_path_inside_only(steel):
    _need_compiled()
    with kernels.reference():
        inside = RigSim(steel)
        assert kernels.status() == "numpy (the reference path: kernels.reference())"
    after = RigSim(steel)
    assert not inside.stepper.compiled and inside.instruments._volts is None
    assert inside.model._track is None
    assert after.stepper.compiled and after.instruments._volts is not None
    assert after.model._track is not None
    assert kernels.status().startswith("compiled")


def test_substeps_take_the_reference_path(steel):
    # The compiled period is one segment; with substeps the numpy path steps (and says so).
    sim = RigSim(steel, options={"substeps": 2, "backlash": {"enabled": True}})
    assert not sim.stepper.compiled


@pytest.mark.parametrize("rig", ["solar-panel", "steel-beam"])
def test_the_compiled_drive_holds_the_volts_the_python_drive_holds(rig):
    """RigSim._apply's compiled drive (the DAC count, its clip, the gain, the clamp, z's held
    volts) against its Python path on the values where they could part: half-LSB ties both ways,
    counts that round to zero from below (+0.0, never −0.0), the DAC's ends and beyond, the
    armature clamp, and a command no count can take (both raise the same)."""
    from labrig import config

    _need_compiled()
    cfg = config.load(rig)
    fast, ref = RigSim(cfg, seed=1), RigSim(cfg, seed=1)
    assert fast._drive is not None
    ref._drive = None
    w = cfg.wiring
    live, braked = (1 << w.enable_bit) | (1 << w.brake_bit), 1 << w.enable_bit
    lsb, lo, hi = fast._dac_q
    iu = fast._iu
    values = [0.0, -0.0, 0.3 * lsb, -0.3 * lsb, 0.5 * lsb, -0.5 * lsb, 1.5 * lsb, -1.5 * lsb,
              2.5 * lsb, -2.5 * lsb, (lo - 3) * lsb, hi * lsb, (hi + 0.5) * lsb, 1e3, -1e3,
              cfg.limits.motor_voltage / cfg.signal_chain.motor_gain * 0.999, 1e-300, 7.77]
    with fast, ref:
        for k, v in enumerate(values):
            for sim in (fast, ref):
                sim._write(np.array([v]), live if k % 3 else braked)
            zf, zr = fast.stepper.z, ref.stepper.z
            assert zf[iu].hex() == zr[iu].hex(), v
            assert fast.stepper.region == ref.stepper.region, v
            assert zf.tobytes() == zr.tobytes(), v
            fast._read(0.1), ref._read(0.1)
        for sim in (fast, ref):
            with pytest.raises(OverflowError):
                sim._write(np.array([1e306]), live)


def test_the_compiled_cd_update_is_numpys():
    """TruthModel._update_cd compiled (_step.kc_cd) against its numpy expression, on the solar
    panel's drag constants and amplitudes over many decades (a stroke's, and the still air's
    infinity): bit for bit; and a compiled sim uses it."""
    from labrig import config

    _need_compiled()
    cd = kernels.cd_kernel()
    if cd is None:
        pytest.skip("numpy's power loop here is not libm's pow: the numpy update runs")
    sim = RigSim(config.load("solar-panel"), seed=2)
    m = sim.model
    assert m._cd_kernel is cd
    a, w, lo, hi, _ = m._kc
    rng = np.random.default_rng(11)
    for _ in range(50):
        amp = np.abs(rng.standard_normal(m.drag_cd.size)) * 10.0 ** rng.uniform(-9, 2)
        amp[rng.integers(0, amp.size)] = np.inf if rng.random() < 0.3 else 0.0
        got, want = np.empty_like(amp), np.empty_like(amp)
        assert cd(amp, got, a, 2.0 * np.pi / w, lo, hi) is True
        np.minimum(np.maximum(a * np.maximum(amp * (2.0 * np.pi / w), 1e-12) ** (-1.0 / 3.0),
                              lo), hi, out=want)
        assert got.tobytes() == want.tobytes()
        m._update_cd(amp)                       # the model's own update: the compiled one
        assert m.drag_cd.tobytes() == want.tobytes()
    assert cd([0.1] * m.drag_cd.size, got, a, 1.0, lo, hi) is None     # not an array: declined


@pytest.mark.parametrize("rig", ["solar-panel", "steel-beam"])
def test_the_packed_volts_are_the_listed_volts(rig):
    """Volts.packed (RigSim's compiled sample: Sample.from_packed) against Volts.sample (the list
    Sample.from_floats took) on two sims of one seed, state by state: the same doubles (packed in
    native order, as struct.pack of the list), the same digital inputs, the same drift and noise
    rows consumed, the block's end met on the same call; states inside and far beyond the rails,
    and a state gone NaN, where packed gives the list itself (its volts are not all finite, and
    Sample's own check refuses them as before)."""
    import struct

    from labrig import config

    _need_compiled()
    cfg = config.load(rig)
    a, b = RigSim(cfg, seed=3), RigSim(cfg, seed=3)
    va, vb = a.instruments._volts, b.instruments._volts
    assert va is not None and vb is not None and a._volts_sample == va.packed
    rng = np.random.default_rng(11)
    nz = a.model.nz
    packed_n = listed_n = ends = 0
    for k in range(2 * 4096 + 50):
        scale = (1e-3, 1.0, 1e3)[k % 3]
        z = rng.standard_normal(nz) * scale
        if k % 97 == 5:
            z[rng.integers(nz)] = np.nan
        got, want = va.packed(z), vb.sample(z)
        if want is None:                   # the block is used up: both, then the next one
            assert got is None
            ends += 1
            a.instruments._refill(), b.instruments._refill()
            got, want = va.packed(z), vb.sample(z)
        raw, di = got
        volts, di_want = want
        assert di == di_want and type(di) is int
        if all(map(np.isfinite, volts)):
            assert type(raw) is bytes and raw == struct.pack(f"={len(volts)}d", *volts)
            packed_n += 1
        else:
            assert type(raw) is list and np.array(raw).tobytes() == np.array(volts).tobytes()
            listed_n += 1
        assert a.instruments._drift.tobytes() == b.instruments._drift.tobytes()
        assert va.i == vb.i
    assert packed_n > 8000 and listed_n > 50 and ends >= 1
    with pytest.raises(ValueError, match="must be finite volts"):
        from drivers.sample import Sample

        Sample.from_floats(0.0, 0, va.packed(np.full(nz, np.nan))[0], 0, 0)
