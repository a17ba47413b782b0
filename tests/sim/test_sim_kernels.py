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
                     "classified": 0, "forced": 0, "declined": 0}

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

    def forces(self, *args):
        got = self.kernel.forces(*args)
        self.seen["forced" if got else "declined"] += 1
        return got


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
    # ... and the compiled event path answered (forces, located, propagated, classified)
    assert min(seen["located"], seen["propagated"], seen["classified"], seen["forced"]) > 10, seen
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


# ---- the event path: _step.first_tick, Model.propagate, Model.classify, Model.locate -------------
#
# Each against the Python method it twins (labrig/sim/stepper.py), on seeded inputs: the same
# answers bit for bit, or the same exception with the same message.


def _outcome(fn, *args):
    """What a call gives: ("ok", value) or ("raised", exception type, message)."""
    try:
        return ("ok", fn(*args))
    except Exception as exc:              # noqa: BLE001 - the twin must raise the same
        return ("raised", type(exc), str(exc))


def _crossing_case(rng, j: int, n: int):
    """ga, gb (g at the bracket's ends and ġ per tick, as Stepper._locate's products give them), b:
    each function crosses (g0 ≤ 0 < g1) or not, at a random place, with random, consistent or
    contrary rates, over 12 decades."""
    scale = 10.0 ** rng.uniform(-9, 3)
    b = list(rng.standard_normal(j) * scale)
    g0 = -np.abs(rng.standard_normal(j)) * scale
    g1 = np.abs(rng.standard_normal(j)) * scale
    flip = rng.random(j) < 0.25                       # these do not cross
    g0[flip], g1[flip] = g1[flip], g0[flip]
    slope = (g1 - g0) / n
    rates0 = slope * rng.uniform(-1.0, 3.0, j)
    rates1 = slope * rng.uniform(-1.0, 3.0, j)
    ga = [float(x) for x in np.concatenate([g0 - b, rates0])]
    gb = [float(x) for x in np.concatenate([g1 - b, rates1])]
    return ga, gb, b


def test_the_compiled_first_tick_is_the_pythons():
    """_step.first_tick against stepper._first_tick on 20 000 seeded brackets (1–4 functions,
    n = 1 to 2^20) and the edge cases: no crossing, a crossing at the first and at the last
    tick, NaN (skipped as no crossing; a NaN rate; a NaN estimate, where int() raises), infinite
    ends, -0.0, numpy floats as offsets (Stepper._forms' b)."""
    from labrig.sim.stepper import _first_tick

    _need_compiled()
    step = kernels.step_module()
    rng = np.random.default_rng(2026)
    kinds = {"none": 0, "first": 0, "last": 0, "inside": 0}
    for case in range(20_000):
        j = 1 + case % 4
        n = (1, 2, 3, 1023, 1024)[case % 5] if case % 3 else int(rng.integers(1, 1 << 20))
        if case % 10 == 9:          # brackets of 2^40–2^60 ticks: t·n's last bits decide int()
            n = int(rng.integers(1 << 40, 1 << 60))
        ga, gb, b = _crossing_case(rng, j, n)
        want = _first_tick(ga, gb, b, n)
        assert step.first_tick(ga, gb, b, n) == want, (ga, gb, b, n)
        kinds["none" if want is None else ("first" if want == 1 else
                                           ("last" if want == n else "inside"))] += 1
    assert min(kinds.values()) > 500, kinds
    nan, inf = float("nan"), float("inf")
    edges = [
        ([-1.0, 0.5], [1.0, 0.5], [0.0], 1),                 # n = 1
        ([-1e-300, 5.0], [4.0, 5.0], [0.0], 1024),           # at the first tick
        ([-4.0, 1e-6], [1e-12, 1e-6], [0.0], 1024),          # at the last tick
        ([1.0, 0.0], [2.0, 0.0], [-0.5], 64),                # no crossing: already out
        ([-2.0, 0.0], [-1.0, 0.0], [0.5], 64),               # ... and not yet
        ([nan, 1.0], [1.0, 1.0], [0.0], 64),                 # NaN end: no crossing
        ([-1.0, nan], [1.0, 1.0], [0.0], 64),                # NaN rate: bisection steps
        ([-1.0, inf], [1.0, -inf], [0.0], 64),               # infinite rates
        ([-1.0, 0.0], [inf, 0.0], [0.0], 64),                # an infinite end
        ([-inf, 0.0], [inf, 0.0], [0.0], 64),                # NaN estimate: int() raises
        ([-0.0, 1.0], [1.0, 1.0], [0.0], 8),                 # -0.0 at the start
        ([0.0, 1.0], [1.0, 1.0], [-0.0], 8),
        ([-1.0, -3.0, 0.2, 1.0, 1.0, 1.0], [1.0, 3.0, 0.9, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0], 100),
    ]
    for ga, gb, b, n in edges:
        assert _outcome(step.first_tick, ga, gb, b, n) == _outcome(_first_tick, ga, gb, b, n), \
            (ga, gb, b, n)
    assert _outcome(_first_tick, [-inf, 0.0], [inf, 0.0], [0.0], 64)[1] is ValueError
    assert step.first_tick([-1e-300, 5.0], [4.0, 5.0], [0.0], 1024) == 1
    assert step.first_tick([-4.0, 1e-6], [1e-12, 1e-6], [0.0], 1024) == 1024
    b64 = [np.float64(-0.0005), np.float64(0.0)]
    ga, gb = [0.0, -0.01, 1e-5, 1e-5], [0.001, 0.02, 1e-5, 1e-5]
    assert step.first_tick(ga, gb, b64, 512) == _first_tick(ga, gb, b64, 512)


def _event_stepper(cfg):
    """A compiled stepper of the rig file's sim (backlash, friction, drag: every effect on) with
    every transition built, and states of a slew's reversals in every piece it met."""
    sim = RigSim(cfg, seed=5)
    st = sim.stepper
    gain = cfg.signal_chain.motor_gain
    w = cfg.wiring
    states = []
    with sim:
        st.warm()
        for k in range(1200):
            v = 4.0 if (k // 150) % 2 else -4.0
            sim._write(np.array([v / gain]), (1 << w.enable_bit) | (1 << w.brake_bit))
            sim._read(0.1)
            states.append(st.z.copy())
    return st, states


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@pytest.mark.parametrize("rig", ["steel", "panel"])
def test_the_compiled_propagate_and_classify_are_the_pythons(rig, request):
    """Model.propagate against Stepper._propagate (every piece, n = 1 … a period, bit for bit; a
    transition not built: declined, its output untouched, and _propagate_c then builds it) and
    Model.classify against Stepper._classify (states about each piece's boundaries, NaN ones)."""
    _need_compiled()
    st, states = _event_stepper(request.getfixturevalue(rig))
    m, P = st.m, st.ticks_per_sample
    rng = np.random.default_rng(17)
    st._warm_pieces(True)                         # the clamped pieces' transitions too
    regions = [r for r in m.regions() if m.split or r.slip is not None]
    left = 0
    for case in range(3000):
        r = regions[case % len(regions)]
        z = states[rng.integers(len(states))] * rng.uniform(0.5, 1.5)
        z[m.ic] = 1.0
        n = (1, 2, 3, P - 1, P, int(rng.integers(1, P + 1)))[case % 6]
        out = np.empty(m.nz)
        got = st._kernel.propagate(st._ramped[r], z, n, out)
        assert got is out and out.tobytes() == st._propagate(r, z, n).tobytes(), (r, n)
        if case % 7 == 0:
            z[rng.integers(m.nz)] = np.nan
        elif case % 7 == 1:         # on a boundary exactly: |θ_m − θ| = gap/2, θ̇_m = ±0
            z[m.ih] = 0.0
            z[m.im] = (m.half_gap, -m.half_gap)[case % 2] if m.split else z[m.im]
            z[st._iwm] = (0.0, -0.0)[case % 3 % 2]
        elif case % 7 == 2 and m.split:              # just beyond it
            z[m.ih] = 0.0
            z[m.im] = np.nextafter(m.half_gap, 1.0) * (1, -1)[case % 2]
        want = st._classify(z, r)
        assert st._classify_c(z, r) is want, (r, z)
        left += want is not r
    assert left > 100, left                       # classified out of the piece many times
    # n = 0 and a transition not built: declined, nothing written; the wrapper's Python path
    fresh = RigSim(request.getfixturevalue(rig), seed=5).stepper      # not opened: not warm
    r, z = fresh.region, states[-1].copy()
    assert fresh._ramped.get(r) is None
    row = [None] * (fresh.L + 1)
    row[fresh.L] = st._ramped[r][fresh.L]          # one tick built, not four
    out = np.full(m.nz, 7.0)
    assert fresh._kernel.propagate(row, z, 5, out) is None
    assert fresh._kernel.propagate(row, z, 1, out) is out
    assert out.tobytes() == st._propagate(r, z, 1).tobytes()
    out.fill(7.0)
    assert fresh._kernel.propagate(st._ramped[r], z, 0, out) is None
    assert (out == 7.0).all()
    assert fresh._propagate_c(r, z, 5).tobytes() == st._propagate(r, z, 5).tobytes()
    assert fresh._ramped[r][fresh.L - 2] is not None          # built by the Python path


def _locate_both(st, r, z, n, zn, rn):
    """Stepper._locate and its compiled twin on copies of the same inputs: their outcomes as
    (k, state bytes, piece) — or the exception — and whether the twin answered zn itself."""
    def py():
        k, zk, rk = st._locate(r, z.copy(), n, zn.copy(), rn)
        return k, zk.tobytes(), rk

    M, b = st._forms(r, rn.contact != r.contact, rn.slip != r.slip)
    piece = st._epieces.get(r) or st._piece(r, True)
    zc, znc = z.copy(), zn.copy()
    raw = _outcome(st._kernel.locate, piece, st._ramped[r], M, b, zc, n, znc, np.empty(st.m.nz))
    assert raw[0] == "raised" or raw[1] is not None, "declined with every transition built"
    if raw[0] == "ok":
        k, zk, c, s = raw[1]
        assert (zk is znc) == (c is None)
        compiled = ("ok", (k, zk.tobytes(), rn if c is None else st._moved(r, c, s)))
    else:
        compiled = raw
    assert zc.tobytes() == z.tobytes() and znc.tobytes() == zn.tobytes()    # inputs untouched
    return compiled, _outcome(py), raw[0] == "ok" and raw[1][2] is None


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@pytest.mark.parametrize("rig", ["steel", "panel"])
def test_the_compiled_locate_is_the_pythons(rig, request, monkeypatch):
    """Model.locate against Stepper._locate: on every event of a slew with reversals (the inputs
    _segment handed it), on brackets made from each (ending at its crossing; n = 1 before it;
    nearby trajectories; NaN in the state) and on seeded brackets in every switching piece from
    that slew's states: the answer at the first tick, at the last, in between, zn itself; the
    same answer or the same error."""
    import labrig.sim.stepper as stepper_mod

    _need_compiled()
    cfg = request.getfixturevalue(rig)
    calls = []
    real = stepper_mod.Stepper._locate_c

    def spy(self, r, z, n, zn, rn):
        calls.append((self, r, z.copy(), n, zn.copy(), rn))
        return real(self, r, z, n, zn, rn)

    monkeypatch.setattr(stepper_mod.Stepper, "_locate_c", spy)
    st, states = _event_stepper(cfg)
    monkeypatch.undo()
    assert len(calls) > 20, len(calls)
    m, P = st.m, st.ticks_per_sample
    rng = np.random.default_rng(29)
    kinds = {"first": 0, "last": 0, "inside": 0, "zn": 0, "n1": 0, "raised": 0, "nan": 0}

    def check(r, z, n, zn, rn):
        compiled, python, is_zn = _locate_both(st, r, z, n, zn, rn)
        assert compiled == python, (r, n)
        kinds["nan"] += bool(np.isnan(z).any() or np.isnan(zn).any())
        if python[0] == "raised":
            kinds["raised"] += 1
            return None
        k = python[1][0]
        kinds["n1" if n == 1 else ("first" if k == 1 else ("last" if k == n else "inside"))] += 1
        kinds["zn"] += is_zn
        return k

    def bracket(r, z, n):
        zn = st._propagate(r, z, n)
        rn = st._classify(zn, r)
        if rn is not r:
            check(r, z, n, zn, rn)

    for _, r, z, n, zn, rn in calls:
        k = check(r, z, n, zn, rn)                   # the slew's own events
        assert k is not None
        bracket(r, z, k)                             # its crossing at the bracket's last tick
        if k > 1:
            bracket(r, st._propagate(r, z, k - 1), 1)              # n = 1
        for _ in range(3):                           # nearby trajectories, other brackets
            zp = z * (1.0 + rng.standard_normal(m.nz) * 10.0 ** rng.uniform(-9, -3))
            zp[m.ic] = 1.0
            bracket(r, zp, int(rng.integers(1, n + 1)))
        for bad in (np.nan, np.inf, -np.inf):         # the start not finite, the end as it was
            zp = z.copy()
            zp[rng.integers(m.nq)] = bad
            check(r, zp, n, zn, rn)
    regions = [r for r in m.regions(False) if m.split or r.slip is not None]
    for case in range(4000):                         # every switching piece, far and near
        r = regions[case % len(regions)]
        z = states[rng.integers(len(states))] * rng.uniform(0.8, 1.2)
        z[m.ic] = 1.0
        if case % 11 == 0:
            z[rng.integers(m.nq)] = np.nan if case % 2 else np.inf
        n = (1, 2, 3, 64, P, int(rng.integers(1, P + 1)))[case % 6]
        bracket(r, z, n)
        # An end that is not on z's trajectory: the fit misses, the rounds run out, bisection
        zn = states[rng.integers(len(states))] * rng.uniform(0.5, 2.0)
        zn[m.ic] = 1.0
        rn = st._classify(zn, r)
        if rn is not r and n > 1:
            check(r, z, n, zn, rn)
    assert min(kinds[x] for x in ("first", "last", "inside", "zn", "n1", "nan")) > 10, kinds


@pytest.mark.parametrize("rig", ["steel", "panel"])
def test_the_compiled_forces_are_the_pythons(rig, request):
    """Model.forces against Stepper._forces: two steppers of one seed handed the same states
    (over five decades, NaN ones), with and without drag history, with and without a tip load:
    the same f and ġ in the same tail, bit for bit, every call answered by the compiled one."""
    _need_compiled()
    cfg = request.getfixturevalue(rig)
    a, b = RigSim(cfg, seed=5).stepper, RigSim(cfg, seed=5).stepper
    assert a._drag and a.compiled
    counting = a._kernel = _Counting(a._kernel)
    m = a.m
    rng = np.random.default_rng(41)
    for case in range(2000):
        if case % 200 == 100:
            load = rng.standard_normal(m.nq) * 0.1 if case % 400 == 100 else np.zeros(m.nq)
            a.set_load(load)
            b.set_load(load)
        if case % 7 == 0:
            a._reset_history()
            b._reset_history()
        z = rng.standard_normal(m.nz) * 10.0 ** rng.uniform(-3, 2)
        if case % 97 == 3:
            z[rng.integers(m.nz)] = np.nan
        a._h_prev = b._h_prev = float(rng.uniform(1e-6, 1e-3))
        fg_a, f_a = a._forces_c(z)
        fg_b, f_b = b._forces(z)
        assert a._tail_k == b._tail_k and fg_a is a._tails[a._tail_k][0]
        assert fg_a.tobytes() == fg_b.tobytes(), case
        a._f_prev, b._f_prev = f_a, f_b          # the history, as _segment leaves it
    assert counting.seen["forced"] == 2000 and counting.seen["declined"] == 0, counting.seen
