"""The 1 kHz fast paths (Sample, SampleCheck, DAQ.read/write, bridge reads, amplifier, switches)
give exactly what the general paths give: same values, same exceptions, same messages.

Each fast path is taken only for the exact driver types, so a trivial subclass (of Sample, of
AnalogChannel, of LimitSwitch) forces the general path: the tests compare the two on the same
inputs. Timing lives in benchmarks/drivers.py, never here.
"""

from __future__ import annotations

import dataclasses
import math
import pickle
import struct

import numpy as np
import pytest

from drivers import _checks
from drivers.amplifier import AmplifierConfig, AmpOutput, MotorAmplifier
from drivers.chain import AnalogChannel
from drivers.daq import (
    DeviceFault,
    DeviceStatus,
    Disconnected,
    DroppedSamples,
    Sample,
    SampleCheck,
    StaleSample,
)
from drivers.faults import OpenBridge, SensorRail
from drivers.sample import _STATUS, _STATUS_MAX
from drivers.sensors import PotBridge, StrainBridge
from drivers.switches import LimitSwitch, LimitSwitchConfig

from fake_daq import FakeDAQ


class SlowSample(Sample):
    """Not exactly a Sample: SampleCheck and the bridges take their general paths for it."""


class SlowChannel(AnalogChannel):
    """Not exactly an AnalogChannel: the bridges' read() takes the general path."""


def _outcome(fn, *args):
    try:
        return ("ok", fn(*args))
    except Exception as e:  # noqa: BLE001 - the comparison is the point
        return (type(e), str(e), getattr(e, "volts", None), getattr(e, "rail_v", None))


# ---- _checks ---------------------------------------------------------------------------------

def test_all_finite_is_exact():
    assert _checks.all_finite(np.array([1.0, -2.0, 3.5]))
    assert _checks.all_finite(np.array([]))
    assert _checks.all_finite(np.array([1.7e308, 1.7e308]))  # the sum overflows, the values don't
    assert _checks.all_finite(np.array([-1.7e308, -1.7e308, 0.0]))
    for bad in (math.nan, math.inf, -math.inf):
        for n in (1, 4, 64, 65, 500):
            for k in (0, n - 1):
                a = np.zeros(n)
                a[k] = bad
                assert not _checks.all_finite(a)
    a = np.array([math.inf, -math.inf])      # sum is NaN: still not finite
    assert not _checks.all_finite(a)


@pytest.mark.parametrize("value", [1.5, 3, np.float64(2.0), np.float32(0.5), np.int16(4)])
def test_finite_fast_and_general_agree(value):
    assert _checks.finite("o", "f", value) == float(value)
    assert type(_checks.finite("o", "f", value)) is float


@pytest.mark.parametrize("value", [math.nan, math.inf, True, np.bool_(False), "1.0", None])
def test_finite_still_refuses(value):
    with pytest.raises(ValueError, match="f must be a finite number"):
        _checks.finite("o", "f", value)


def test_integer_fast_path_keeps_bounds_and_refuses_bools():
    assert _checks.integer("o", "i", 5, lo=0, hi=5) == 5
    with pytest.raises(ValueError, match="i must be <= 5"):
        _checks.integer("o", "i", 6, lo=0, hi=5)
    with pytest.raises(ValueError, match="i must be >= 0"):
        _checks.integer("o", "i", -1, lo=0)
    with pytest.raises(ValueError, match="i must be an integer"):
        _checks.integer("o", "i", True, lo=0)


# ---- Sample --------------------------------------------------------------------------------------

def test_sample_is_still_a_frozen_dataclass_of_five_fields():
    s = Sample(t=1.0, seq=2, ai=[0.5, 0.25], di=3, status=0)
    assert [f.name for f in dataclasses.fields(Sample)] == ["t", "seq", "ai", "di", "status"]
    assert repr(s) == ("Sample(t=1.0, seq=2, ai=array([0.5 , 0.25]), di=3, "
                       "status=<DeviceStatus.OK: 0>)")
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.t = 2.0  # type: ignore[misc]
    r = dataclasses.replace(s, seq=3)
    assert r.seq == 3 and r.t == 1.0 and r.ai.tolist() == [0.5, 0.25] and not r.ai.flags.writeable
    assert pickle.loads(pickle.dumps(s)) == s
    assert Sample(1.0, 2, [0.5, 0.25], 3) == s                       # positional, as before
    assert s.status is DeviceStatus.OK and type(s.t) is float and type(s.seq) is int


@pytest.mark.parametrize("field, value, match", [
    ("t", True, "t must be a finite number"),
    ("t", np.float64(math.inf), "t must be a finite number, got inf"),
    ("seq", True, "seq must be an integer"),
    ("seq", 2.0, "seq must be an integer"),
    ("di", np.int64(-1), "di must be >= 0"),
    ("status", -1, "status must be >= 0"),
    ("status", False, "status must be an integer"),
])
def test_sample_general_path_messages(field, value, match):
    kw = dict(t=1.0, seq=0, ai=[0.0], di=0, status=0)
    kw[field] = value
    with pytest.raises(ValueError, match=match):
        Sample(**kw)


def test_sample_ai_checks():
    with pytest.raises(ValueError, match=r"ai\[2\] must be finite volts, got inf \(seq 7\)"):
        Sample(t=1.0, seq=7, ai=[0.0, 1.0, math.inf])
    with pytest.raises(ValueError, match=r"ai\[0\] must be finite volts, got nan"):
        Sample(t=1.0, seq=7, ai=np.full(100, math.nan))
    with pytest.raises(ValueError, match="ai must be a sequence of volts"):
        Sample(t=1.0, seq=7, ai=["x"])
    with pytest.raises(ValueError, match="one-dimensional"):
        Sample(t=1.0, seq=7, ai=1.0)
    big = Sample(t=1.0, seq=7, ai=[1.7e308, 1.7e308])  # finite, though their sum is not
    assert big.ai.tolist() == [1.7e308, 1.7e308]


_FLOATS_CASES = [
    (1.0, 2, [0.5, 0.25], 3, 0),
    (0.001, 0, [-0.0, 0.0, 5e-324, -1.5], 0, 0),                # signed zero, a denormal: bits
    (2.5, 10**12, (1.0, 2.0, 3.0, 4.0), 7, 0x204),             # a tuple, an unnamed status bit
    (1.0, 0, [1.7e308, 1.7e308], 0, 0),                        # finite, their sum is not
    (1.0, 0, [1, True, np.float64(0.1)], 0, 0),                # numbers np.array converts too
    (1.0, 0, [float(k) for k in range(64)], 0, 0),
    (1.0, 0, [float(k) for k in range(65)], 0, 0),             # beyond the fast path's 64
    (1.0, 0, [0.0, math.inf], 0, 0),
    (1.0, 7, [math.nan], 0, 0),
    (1.0, 7, ["x"], 0, 0),
    (1.0, 7, [10**400], 0, 0),
    (1.0, 7, [], 0, 0),
    (math.nan, 0, [0.0], 0, 0),
    (np.float64(1.0), 0, [0.0], 0, 0),
    (1.0, True, [0.0], 0, 0),
    (1.0, -1, [0.0], 0, 0),
    (1.0, 0, [0.0], -1, 0),
    (1.0, 0, [0.0], 0, -1),
    (1.0, 0, [0.0], 0, DeviceStatus.AMP_FAULT),
    (1.0, 0, [0.0], np.int64(3), np.uint16(2)),
    (1.0, 0, 1.0, 0, 0),                                       # not a sequence
    (1.0, 0, np.array([0.5, 0.25]), 0, 0),                     # an array: Sample() itself
    (1.0, 0, [[0.5]], 0, 0),
]


@pytest.mark.parametrize("args", _FLOATS_CASES)
def test_sample_from_floats_is_sample(args):
    """The backends' constructor gives what Sample() gives: the same fields bit for bit, or the
    same exception and message."""
    _same_sample(_outcome(Sample.from_floats, *args), _outcome(Sample, *args))


def _same_sample(fast, general):
    """A fast constructor's outcome against Sample()'s: the same exception and message, or equal
    Samples field for field and bit for bit (read-only float64 volts, the same field types);
    the two Samples, or None after an exception."""
    assert fast[0] == general[0]
    if fast[0] != "ok":
        assert fast == general
        return None
    a, b = fast[1], general[1]
    assert type(a) is Sample and a == b
    assert a.ai.tobytes() == b.ai.tobytes() and a.ai.dtype == np.float64 and a.ai.ndim == 1
    assert not a.ai.flags.writeable
    assert type(a.t) is type(b.t) and type(a.seq) is type(b.seq) and type(a.di) is type(b.di)
    assert type(a.status) is DeviceStatus and a.status == b.status
    assert pickle.loads(pickle.dumps(a)) == a and hash(a) == hash(b)
    return a, b


def _packed(volts):
    return struct.pack(f"={len(volts)}d", *volts)


# (t, seq, raw, di, status): raw as a compiled backend hands it over (finite float64s), and what
# is off that case (wrong types, lengths, a t, seq, di or status the fast path leaves to Sample).
_PACKED_CASES = [
    (1.0, 2, _packed([0.5, 0.25]), 3, 0),
    (0.001, 0, _packed([-0.0, 0.0, 5e-324, -1.5]), 0, 0),          # signed zero, a denormal
    (2.5, 10**12, _packed([1.0, 2.0, 3.0, 4.0]), 7, 0x204),       # an unnamed status bit
    (1.0, 0, _packed([1.7e308, 1.7e308]), 0, 0),
    (1.0, 0, _packed([float(k) for k in range(64)]), 0, 0),
    (1.0, 0, _packed([float(k) for k in range(65)]), 0, 0),       # beyond the fast path's 64
    (1.0, 0, b"", 0, 0),                                           # no volts: Sample decides
    (1.0, 0, b"\x00" * 7, 0, 0),                                   # not whole doubles
    (1.0, 0, bytearray(_packed([0.5])), 0, 0),                     # not bytes: Sample decides
    (1.0, 0, "abcdefgh", 0, 0),
    (1.0, 0, None, 0, 0),
    (math.nan, 0, _packed([0.0]), 0, 0),
    (np.float64(1.0), 0, _packed([0.0]), 0, 0),
    (1.0, True, _packed([0.0]), 0, 0),
    (1.0, -1, _packed([0.0]), 0, 0),
    (1.0, 0, _packed([0.0]), -1, 0),
    (1.0, 0, _packed([0.0]), 0, -1),
    (1.0, 0, _packed([0.0]), 0, DeviceStatus.AMP_FAULT),
    (1.0, 0, _packed([0.0]), np.int64(3), np.uint16(2)),
]


def _unpacked(t, seq, raw, di, status):
    """Sample() of the doubles in raw (a ValueError naming them when raw holds none)."""
    try:
        volts = np.frombuffer(raw)
    except (TypeError, ValueError):
        raise ValueError(f"Sample: ai must be packed float64 volts, got {repr(raw)[:80]}") from None
    return Sample(t, seq, volts, di, status)


@pytest.mark.parametrize("args", _PACKED_CASES)
def test_sample_from_packed_is_sample(args):
    """The compiled backends' constructor gives what Sample() of the same doubles gives: the
    same fields bit for bit, or the same exception and message."""
    same = _same_sample(_outcome(Sample.from_packed, *args), _outcome(_unpacked, *args))
    if same is None:
        return
    a, _ = same
    assert a.ai.tobytes() == bytes(args[2])
    # and what from_floats builds from the same volts
    c = Sample.from_floats(args[0], args[1], np.frombuffer(bytes(args[2])).tolist(), *args[3:])
    assert c == a and c.ai.tobytes() == a.ai.tobytes()


def test_sample_from_packed_of_a_bad_raw_names_it():
    with pytest.raises(ValueError, match=r"ai must be packed float64 volts, got b'\\x00"):
        Sample.from_packed(1.0, 0, b"\x00" * 7, 0, 0)
    with pytest.raises(ValueError, match=r"ai must be packed float64 volts, got None"):
        Sample.from_packed(1.0, 0, None, 0, 0)
    with pytest.raises(ValueError, match=r"ai\[0\] must be finite volts, got nan"):
        Sample.from_packed(1.0, 0, bytearray(_packed([math.nan])), 0, 0)   # off the fast path


def test_a_subclass_from_packed_is_built_by_its_own_constructor():
    @dataclasses.dataclass(frozen=True)
    class Tagged(Sample):
        tag: str = "x"

    s = Tagged.from_packed(1.0, 0, _packed([0.5]), 0, 0)
    assert type(s) is Tagged and s.tag == "x" and s.ai.tolist() == [0.5]


def test_sample_from_floats_keeps_nothing_of_the_callers_list():
    volts = [0.5, 0.25]
    s = Sample.from_floats(1.0, 0, volts, 0, 0)
    volts[0] = 9.0
    assert s.ai.tolist() == [0.5, 0.25]
    with pytest.raises(ValueError):
        s.ai[0] = 1.0


def test_a_subclass_from_floats_is_built_by_its_own_constructor():
    @dataclasses.dataclass(frozen=True)
    class Tagged(Sample):
        tag: str = "x"

    s = Tagged.from_floats(1.0, 0, [0.5], 0, 0)
    assert type(s) is Tagged and s.tag == "x" and s.ai.tolist() == [0.5]


def test_sample_status_is_a_device_status_and_the_cache_is_bounded():
    for bits in (0, 1, 0x05, 0x200, 0x204, DeviceStatus.ESTOP, np.uint16(3)):
        s = Sample(t=1.0, seq=0, ai=[0.0], status=bits)
        assert type(s.status) is DeviceStatus and s.status == DeviceStatus(int(bits))
    for bits in range(0x1000, 0x1000 + 2 * _STATUS_MAX):
        assert Sample(t=1.0, seq=0, ai=[0.0], status=bits).status == bits
    assert len(_STATUS) <= _STATUS_MAX


def test_dataclass_subclass_of_sample_is_validated():
    @dataclasses.dataclass(frozen=True)
    class Tagged(Sample):
        tag: str = "x"

    s = Tagged(t=np.float32(1.5), seq=np.int64(2), ai=(1, 2), tag="y")
    assert type(s.t) is float and type(s.seq) is int and s.ai.dtype == np.float64
    assert not s.ai.flags.writeable and s.tag == "y"
    with pytest.raises(ValueError, match="seq must be >= 0"):
        Tagged(t=1.0, seq=-1, ai=[0.0])


# ---- SampleCheck -----------------------------------------------------------------------------

def _stream(rng, n):
    """(seq, t, status) with repeats, gaps, backwards steps, stalled clocks and status bits."""
    seq, t = 0, 1.0
    out = []
    for _ in range(n):
        r = rng.random()
        if r < 0.70:
            seq, t = seq + 1, t + 1e-3
        elif r < 0.75:
            pass                                  # exact repeat
        elif r < 0.80:
            seq, t = seq + int(rng.integers(2, 5)), t + 3e-3
        elif r < 0.85:
            seq = max(0, seq - 2)
        elif r < 0.90:
            seq = seq + 1                         # time does not advance
        else:
            seq, t = seq + 1, t + 1e-3
        status = int(rng.choice([0, 0, 0, 0x02, 0x40, 0x200])) if rng.random() < 0.1 else 0
        out.append((seq, t, status))
    return out


@pytest.mark.parametrize("kwargs", [{}, {"max_age_s": 2.5e-3}, {"fault_mask": 0x40}])
def test_sample_check_fast_path_matches_the_general_path(kwargs):
    rng = np.random.default_rng(5)
    fast, slow = SampleCheck("s", **kwargs), SampleCheck("s", **kwargs)
    now = 1.0
    for seq, t, status in _stream(rng, 3000):
        now = max(now, t) + float(rng.choice([0.0, 1e-3, 4e-3]))
        a = Sample(t=t, seq=seq, ai=[0.0], status=status)
        b = SlowSample(t=t, seq=seq, ai=[0.0], status=status)
        ra, rb = _outcome(fast.check, a, now), _outcome(slow.check, b, now)
        assert ra[0] == rb[0] and (ra[0] == "ok" or ra[1] == rb[1]), (seq, t, status)
        assert (fast.last is None) == (slow.last is None)
        assert fast.last is None or (fast.last.seq, fast.last.t) == (slow.last.seq, slow.last.t)


def test_sample_check_age_with_odd_now_types():
    chk = SampleCheck("s", max_age_s=0.01)
    chk.check(Sample(t=1.0, seq=0, ai=[0.0]))
    assert chk.check(Sample(t=1.001, seq=1, ai=[0.0]), np.float64(1.005)).seq == 1
    with pytest.raises(StaleSample, match="is 0.998 s old"):
        chk.check(Sample(t=1.002, seq=2, ai=[0.0]), 2)
    assert chk.last.seq == 2  # the baseline moved, as before: only the age failed
    with pytest.raises(DroppedSamples):
        chk.check(Sample(t=1.010, seq=4, ai=[0.0]), None)
    with pytest.raises(DeviceFault):
        chk.check(Sample(t=1.011, seq=5, ai=[0.0], status=DeviceStatus.ESTOP), 1.011)


# ---- DAQ.read / DAQ.write (the fake of conftest.py) ------------------------------------------

def test_write_accepts_what_it_accepted_before(fake):
    fake.open()
    fake.write(np.array([[1.5]]), 1)                  # 2-D: flattened
    fake.write(2.5, np.uint8(2))                      # a scalar and a numpy int
    fake.write([np.float32(0.5)], 0)
    fake.write(np.array([1e308]), 0)
    assert [e[1:] for e in fake.writes()[-4:]] == [((1.5,), 1), ((2.5,), 2), ((0.5,), 0),
                                                   ((1e308,), 0)]
    with pytest.raises(ValueError, match="must be an integer"):
        fake.write([0.0], True)


class FloatsDAQ(FakeDAQ):
    """A backend with DAQ._write_floats: it is handed write's clean lists themselves."""

    def __init__(self, **kw) -> None:
        super().__init__(**kw)
        self.handed: list[tuple] = []

    def _write_floats(self, ao_volts: list[float], do: int) -> None:
        assert type(ao_volts) is list
        self.handed.append((tuple(ao_volts), do))
        if self.write_error is not None:
            raise self.write_error
        self.events.append(("write", tuple(ao_volts), do))


@pytest.mark.parametrize("ao, do", [
    ([0.5, -1.25], 3), ([0.0, -0.0], 0), ([1e308, -1e308], 255),   # clean: handed over
    ([0.5, math.nan], 1), ([0.5, math.inf], 1), ([np.float32(0.5), 1.0], 1), ([1, 2.0], 1),
    ([0.5], 1), ([0.5, 1.0, 2.0], 1), ([0.5, 1.0], 256), ([0.5, 1.0], -1), ([0.5, 1.0], True),
    ([0.5, 1.0], np.uint8(2)), (np.array([0.5, 1.0]), 1), ((0.5, 1.0), 1), (["x", 1.0], 1),
])
def test_write_floats_hook_sees_only_the_clean_case_and_changes_nothing_else(ao, do):
    plain, hooked = FakeDAQ(n_ao=2), FloatsDAQ(n_ao=2)
    plain.open()
    hooked.open()
    got = [_outcome(d.write, ao, do) for d in (plain, hooked)]
    assert got[0][0] == got[1][0] and (got[0][0] == "ok" or got[0] == got[1])
    assert hooked.events[1:] == plain.events[1:]          # the same values reached the device
    clean = (type(ao) is list and type(do) is int and 0 <= do < 256 and len(ao) == 2
             and all(type(x) is float and math.isfinite(x) for x in ao))
    assert hooked.handed == ([(tuple(ao), do)] if clean else [])


def test_write_floats_hook_failure_is_a_disconnect():
    d = FloatsDAQ(n_ao=1)
    d.open()
    d.write_error = OSError("gone")
    with pytest.raises(Disconnected, match="write failed: gone"):
        d.write([0.5], 1)


def test_read_accepts_an_int_timeout_and_a_sample_subclass(fake):
    fake.open()
    fake.queue.append(SlowSample(t=fake.t + 1e-3, seq=0, ai=np.zeros(4)))
    assert type(fake.read(1)) is SlowSample


# ---- bridges ---------------------------------------------------------------------------------

def _general_pot(b: PotBridge, s: Sample):
    return float(b.angle(b.channel.volts_in(s.ai)))


def _general_gauge(b: StrainBridge, s: Sample):
    return float(b.strain(b.channel.volts_in(s.ai)))


def _probe_volts(ch: AnalogChannel, rail_fraction: float, rng) -> list[float]:
    """Volts around every edge the rail check has: ±rail_v, and the codes at both ends of the
    converter (exact half-LSB ties included), plus random values across the range."""
    r = ch.range_v
    rail = rail_fraction * r
    v = [0.0, -0.0, rail, -rail, math.nextafter(rail, 0), -math.nextafter(rail, 0), r, -r, 5 * r]
    if ch.bits is not None:
        lsb = ch.lsb_v
        for code in (ch.max_count, ch.min_count):
            for d in (-1.5, -1.0, -0.5, 0.0, 0.5, 1.0):
                x = (code + d) * lsb
                v += [x, math.nextafter(x, math.inf), math.nextafter(x, -math.inf)]
    v += list(rng.uniform(-1.05 * r, 1.05 * r, 200))
    return v


@pytest.mark.parametrize("bits", [None, 2, 3, 12, 16, 24, 32])
@pytest.mark.parametrize("rail_fraction", [0.98, 1.0, 0.5])
def test_bridge_reads_match_the_general_path(bits, rail_fraction):
    rng = np.random.default_rng(bits or 1)
    kw = dict(range_v=5.0 if bits == 3 else 10.0, bits=bits, offset_v=0.0125)
    pot = PotBridge(channel=AnalogChannel(name="pot", gain=20.0, index=1, **kw), c_p_raw=-0.085,
                    theta_null=0.3, rail_fraction=rail_fraction)
    gauge = StrainBridge(channel=AnalogChannel(name="gauge", gain=100.0, index=1, **kw), c_s=2.64,
                         rail_fraction=rail_fraction)
    slow_pot = PotBridge(channel=SlowChannel(name="pot", gain=20.0, index=1, **kw), c_p_raw=-0.085,
                         theta_null=0.3, rail_fraction=rail_fraction)
    assert pot._read_consts is not None and slow_pot._read_consts is None
    for v in _probe_volts(pot.channel, rail_fraction, rng):
        s = Sample(t=1.0, seq=0, ai=[9.99, v])
        for bridge, general in ((pot, _general_pot), (gauge, _general_gauge)):
            fast, ref = _outcome(bridge.read, s), _outcome(general, bridge, s)
            assert fast == ref, (bits, rail_fraction, v)
            assert fast[0] != "ok" or type(fast[1]) is float
        assert _outcome(slow_pot.read, s) == _outcome(_general_pot, pot, s)


def test_bridge_read_errors_are_unchanged():
    pot = PotBridge(channel=AnalogChannel(name="pot", gain=20.0, index=3), c_p_raw=0.085)
    with pytest.raises(ValueError, match="index 3 is beyond the 2 analog inputs"):
        pot.read(Sample(t=1.0, seq=0, ai=[0.0, 0.0]))
    no_index = PotBridge(channel=AnalogChannel(name="pot", gain=20.0), c_p_raw=0.085)
    with pytest.raises(ValueError, match="has no index into Sample.ai"):
        no_index.read(Sample(t=1.0, seq=0, ai=[0.0]))
    g = StrainBridge(channel=AnalogChannel(name="g1", gain=100.0, index=0), c_s=2.64)
    with pytest.raises(OpenBridge,
                       match=r"^g1: input -9.99 V at the -10.0 V rail — open bridge\?$"):
        g.read(Sample(t=1.0, seq=0, ai=[-9.99]))
    with pytest.raises(SensorRail, match="at the \\+10.0 V rail"):
        pot.with_null(0.2).read(Sample(t=1.0, seq=0, ai=[0.0, 0.0, 0.0, 9.9]))


def test_bridge_read_duck_typed_sample_takes_the_general_path():
    class Duck:
        ai = [0.0, 0.2644]
    g = StrainBridge(channel=AnalogChannel(name="g1", gain=100.0, index=1), c_s=2.644)
    assert g.read(Duck()) == pytest.approx(1e-3, rel=1e-12)     # type: ignore[arg-type]
    Duck.ai = [0.0, math.nan]
    with pytest.raises(ValueError, match="must be finite"):
        g.read(Duck())                                            # type: ignore[arg-type]


def test_bridge_subclass_overriding_the_conversion_is_used_by_read():
    class Linearised(PotBridge):
        def angle(self, volts):
            return 2.0 * super().angle(volts)

    b = Linearised(channel=AnalogChannel(name="pot", gain=20.0, index=0), c_p_raw=0.085)
    assert b._read_consts is None
    assert b.read(Sample(t=1.0, seq=0, ai=[1.7])) == pytest.approx(2.0, rel=1e-14)


def test_cached_constants_are_not_fields():
    pot = PotBridge(channel=AnalogChannel(name="pot", gain=20.0, index=0), c_p_raw=0.085)
    assert "_read_consts" not in repr(pot)
    assert pot == PotBridge(channel=AnalogChannel(name="pot", gain=20.0, index=0), c_p_raw=0.085)
    moved = pot.with_null(0.5)
    assert moved.read(Sample(t=1.0, seq=0, ai=[0.0])) == 0.5
    g = StrainBridge(channel=AnalogChannel(name="g", gain=100.0, index=0), c_s=2.64)
    z = g.zeroed([0.264, 0.264])
    assert z.read(Sample(t=1.0, seq=0, ai=[0.264])) == 0.0


# ---- amplifier -----------------------------------------------------------------------------------

def test_amp_output_is_still_a_frozen_dataclass():
    out = AmpOutput(1.0, 2.7, 2.7, False, True)
    assert out == AmpOutput(dac_v=1.0, armature_v=2.7, requested_v=2.7, clamped=False, live=True)
    assert repr(out) == ("AmpOutput(dac_v=1.0, armature_v=2.7, requested_v=2.7, clamped=False, "
                         "live=True)")
    assert hash(out) == hash(AmpOutput(1.0, 2.7, 2.7, False, True))
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.live = False  # type: ignore[misc]
    assert dataclasses.asdict(out)["armature_v"] == 2.7


def test_amplifier_follows_a_replaced_config():
    amp = MotorAmplifier(AmplifierConfig(v_max=24.0))
    amp.enable()
    assert amp.drive(30.0).armature_v == 24.0
    amp.config = AmplifierConfig(name="bigger amp", v_max=48.0, enable_bit=2, brake_bit=None)
    assert amp.drive(30.0).armature_v == 30.0
    assert amp.merge_do(0b11) == 0b111 and amp.do_bits == 0b100
    with pytest.raises(ValueError, match="^bigger amp: armature command"):
        amp.drive(math.nan)


@pytest.mark.parametrize("value", [2, np.float64(2.0), np.float32(2.0), np.int8(2)])
def test_amplifier_accepts_numbers_as_before(value):
    amp = MotorAmplifier(AmplifierConfig(v_max=24.0))
    amp.enable()
    out = amp.drive(value)
    assert out.requested_v == 2.0 and type(out.requested_v) is float
    assert amp.command(value).armature_v == pytest.approx(5.4, rel=1e-15)
    with pytest.raises(ValueError, match="must be a finite number"):
        amp.drive(True)
    with pytest.raises(ValueError, match="digital-output word must be >= 0"):
        amp.merge_do(-1)


# ---- limit switch ------------------------------------------------------------------------------

def test_limit_switch_inline_update_matches_is_active():
    class Slow(LimitSwitch):
        def is_active(self, di):
            return super().is_active(di)

    rng = np.random.default_rng(2)
    for active_high in (True, False):
        cfg = LimitSwitchConfig(name="sw", bit=5, active_high=active_high, debounce=2)
        fast, slow = LimitSwitch(cfg), Slow(cfg)
        assert fast._plain and not slow._plain
        for di in rng.integers(0, 1 << 8, 400).tolist():
            assert fast.update(di) == slow.update(di)
            assert (fast.active, fast.count, fast.tripped) == (slow.active, slow.count,
                                                               slow.tripped)
            if fast.tripped and not fast.active:
                fast.reset()
                slow.reset()
    sw = LimitSwitch(LimitSwitchConfig(name="sw", bit=1, active_high=True))
    assert sw.update(np.uint8(2)) and sw.active is True
    with pytest.raises(ValueError, match="digital-input word must be >= 0"):
        sw.update(-1)
    with pytest.raises(ValueError, match="must be an integer"):
        sw.update(True)

