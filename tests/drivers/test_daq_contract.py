"""The DAQ contract on an in-memory fake: power-up/exit safety, validation, typed faults."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from drivers.daq import (
    DAQ,
    DAQFault,
    DeviceFault,
    DeviceStatus,
    Disconnected,
    DroppedSamples,
    NotOpen,
    ReadTimeout,
    Sample,
    SampleCheck,
    StaleSample,
    describe_status,
)

ZERO_WRITE = ("write", (0.0,), 0)


# ---- power-up and exit safety -----------------------------------------------------------

def test_open_zeroes_outputs_before_returning(fake):
    assert fake.outputs == ((99.0,), 0xFF)  # whatever the device held before
    fake.open()
    assert fake.is_open
    assert fake.events == [("open",), ZERO_WRITE]
    assert fake.outputs == ((0.0,), 0)  # 0 V and every digital output (amp enable) low


def test_close_zeroes_outputs_then_releases(fake):
    fake.open()
    fake.write([3.5], 0b11)
    fake.close()
    assert fake.events[-2:] == [ZERO_WRITE, ("close",)]
    assert fake.outputs == ((0.0,), 0)
    assert not fake.is_open and not fake.device_open


def test_close_is_idempotent(fake):
    fake.open()
    fake.close()
    n = len(fake.events)
    fake.close()
    assert len(fake.events) == n


def test_context_manager_zeroes_outputs_when_body_raises(fake):
    with pytest.raises(RuntimeError, match="controller blew up"):
        with fake as daq:
            assert daq is fake and fake.is_open
            daq.write([7.0], 0b01)
            assert fake.outputs == ((7.0,), 0b01)
            raise RuntimeError("controller blew up")
    assert fake.events[-2:] == [ZERO_WRITE, ("close",)]
    assert fake.outputs == ((0.0,), 0)
    assert not fake.is_open


def test_context_manager_zeroes_outputs_on_keyboard_interrupt(fake):
    with pytest.raises(KeyboardInterrupt):
        with fake:
            fake.write([-2.0], 0b10)
            raise KeyboardInterrupt
    assert fake.outputs == ((0.0,), 0)


def test_context_manager_zeroes_outputs_when_a_fault_is_raised(fake):
    with pytest.raises(DeviceFault):
        with fake:
            fake.write([1.0], 1)
            fake.push(status=DeviceStatus.AMP_FAULT)
            fake.read(0.01)
    assert fake.events[-2:] == [ZERO_WRITE, ("close",)]


def test_close_releases_device_even_if_zeroing_fails(fake):
    fake.open()
    fake.write_error = OSError("port vanished")
    with pytest.raises(Disconnected, match="close failed: port vanished"):
        fake.close()
    assert not fake.is_open
    assert fake.events[-1] == ("close",)


def test_open_that_cannot_zero_outputs_releases_the_device(fake):
    fake.write_error = OSError("bus off")
    with pytest.raises(Disconnected):
        fake.open()
    assert not fake.is_open
    assert fake.events == [("open",), ("close",)]


def test_open_twice_is_an_error(fake):
    fake.open()
    with pytest.raises(RuntimeError, match="already open"):
        fake.open()


def test_read_and_write_when_not_open_raise_not_open(fake):
    with pytest.raises(NotOpen, match="cannot read"):
        fake.read(0.1)
    with pytest.raises(NotOpen, match="cannot write"):
        fake.write([0.0], 0)
    assert issubclass(NotOpen, Disconnected)


def test_reopen_after_close_starts_a_fresh_sequence(fake):
    with fake:
        fake.push(seq=50)
        fake.read(0.1)
    with fake:
        fake.push(seq=0)  # device restarted its counter: not a "backwards" fault after re-open
        assert fake.read(0.1).seq == 0


def test_base_class_is_abstract():
    with pytest.raises(TypeError):
        DAQ()  # type: ignore[abstract]


def test_defaults_of_optional_properties(fake):
    assert fake.sample_clock_hz is None  # software-paced unless a backend says otherwise


def test_invalid_watchdog_refuses_to_open(fake_cls):
    for bad in (0.0, -1.0, math.inf, math.nan):
        daq = fake_cls(watchdog_s=bad)
        with pytest.raises(ValueError, match="watchdog_s"):
            daq.open()
        assert not daq.device_open


# ---- write validation ---------------------------------------------------------------------

@pytest.mark.parametrize("ao, do, match", [
    ([0.0, 1.0], 0, "got 2 analog outputs, expected n_ao = 1"),
    ([math.nan], 0, "analog output 0 must be finite volts, got nan"),
    ([math.inf], 0, "must be finite"),
    ([0.0], -1, "digital-output word must be >= 0"),
    ([0.0], 1 << 8, "bits beyond n_do = 8"),
    ([0.0], 1.0, "must be an integer"),
])
def test_write_rejects_bad_values(fake, ao, do, match):
    fake.open()
    with pytest.raises(ValueError, match=match):
        fake.write(ao, do)
    assert fake.outputs == ((0.0,), 0)  # nothing reached the device


def test_write_passes_volts_and_bits_through(fake):
    fake.open()
    fake.write(np.array([-4.25]), 0b1010_0101)
    assert fake.outputs == ((-4.25,), 0xA5)


# ---- typed faults from read -----------------------------------------------------------------

def test_read_returns_validated_sample(fake):
    fake.open()
    pushed = fake.push([0.1, 0.2, 0.3, 0.4], di=0b10)
    got = fake.read(0.1)
    assert got == pushed
    assert got.ai.tolist() == [0.1, 0.2, 0.3, 0.4]


def test_read_timeout_is_a_stale_sample(fake):
    fake.open()
    with pytest.raises(ReadTimeout) as e:
        fake.read(0.02)
    assert isinstance(e.value, StaleSample) and e.value.timeout_s == 0.02


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan])
def test_read_rejects_bad_timeout(fake, bad):
    fake.open()
    with pytest.raises(ValueError, match="read timeout"):
        fake.read(bad)


def test_os_error_from_backend_is_disconnected(fake):
    fake.open()
    fake.read_error = ConnectionResetError("peer reset")
    with pytest.raises(Disconnected, match="fake DAQ: read failed: peer reset"):
        fake.read(0.1)


def test_os_timeout_from_backend_is_a_read_timeout_not_a_disconnect(fake):
    fake.open()
    fake.read_error = TimeoutError("serial read timed out")
    with pytest.raises(ReadTimeout, match="no sample within 0.05 s") as e:
        fake.read(0.05)
    assert not isinstance(e.value, Disconnected) and e.value.timeout_s == 0.05


def test_backend_disconnect_propagates_as_itself(fake):
    fake.open()
    fake.read_error = Disconnected("fake DAQ: CAN bus-off")
    with pytest.raises(Disconnected, match="bus-off"):
        fake.read(0.1)


def test_device_status_bits_raise_device_fault(fake):
    fake.open()
    fake.push(status=DeviceStatus.AMP_FAULT | DeviceStatus.OVERRANGE, seq=7)
    with pytest.raises(DeviceFault, match=r"device status AMP_FAULT\|OVERRANGE at sample seq 7") as e:
        fake.read(0.1)
    assert e.value.status == DeviceStatus.AMP_FAULT | DeviceStatus.OVERRANGE
    assert e.value.sample.seq == 7


def test_unnamed_status_bit_is_still_a_fault(fake):
    fake.open()
    fake.push(status=0x200)
    with pytest.raises(DeviceFault, match="0x200"):
        fake.read(0.1)


def test_seq_gap_raises_dropped_samples_with_count(fake):
    fake.open()
    fake.push(seq=10)
    fake.push(seq=14)
    fake.push(seq=15)
    assert fake.read(0.1).seq == 10
    with pytest.raises(DroppedSamples, match=r"jumped 10 → 14: 3 samples dropped") as e:
        fake.read(0.1)
    assert e.value.count == 3 and e.value.sample.seq == 14 and e.value.previous.seq == 10
    assert isinstance(e.value, StaleSample)
    assert fake.read(0.1).seq == 15  # a caller that tolerates the gap carries on


def test_repeated_seq_is_stale(fake):
    fake.open()
    fake.push(seq=3)
    fake.push(seq=3)
    fake.read(0.1)
    with pytest.raises(StaleSample, match="seq 3 repeats the previous one"):
        fake.read(0.1)


def test_backwards_seq_is_stale(fake):
    fake.open()
    fake.push(seq=8)
    fake.push(seq=2)
    fake.read(0.1)
    with pytest.raises(StaleSample, match="went backwards 8 → 2"):
        fake.read(0.1)


def test_timestamp_not_advancing_is_stale(fake):
    fake.open()
    fake.push(t=5.0)
    fake.push(t=5.0)
    fake.read(0.1)
    with pytest.raises(StaleSample, match=r"timestamp 5.0 s does not advance past 5.0 s"):
        fake.read(0.1)


def test_old_sample_is_stale_when_max_age_set(fake_cls):
    daq = fake_cls(sample_check=SampleCheck("fake DAQ", max_age_s=0.05))
    daq.open()
    daq.push()            # t = now
    daq.read(0.1)
    daq.push()
    daq.advance(0.2)      # the sample waited 0.2 s in a buffer
    with pytest.raises(StaleSample, match=r"is 0.2 s old \(max 0.05 s\)"):
        daq.read(0.1)


def test_wrong_channel_count_from_backend_is_rejected(fake):
    fake.open()
    fake.queue.append(Sample(t=fake.t + 1, seq=0, ai=[0.0, 0.0]))
    with pytest.raises(ValueError, match="returned 2 analog inputs at seq 0, the contract says n_ai = 4"):
        fake.read(0.1)


def test_every_fault_is_a_daq_fault():
    import drivers.faults as f
    for name in ("StaleSample", "ReadTimeout", "DroppedSamples", "Disconnected", "NotOpen",
                 "DeviceFault", "SensorRail", "OpenBridge", "LimitSwitchTripped"):
        assert issubclass(getattr(f, name), DAQFault), name
    assert issubclass(f.OpenBridge, f.SensorRail)


# ---- SampleCheck on its own ------------------------------------------------------------------

def _s(seq: int, t: float, status: int = 0) -> Sample:
    return Sample(t=t, seq=seq, ai=[0.0], status=status)


def test_sample_check_accepts_a_clean_stream_and_names_its_source():
    chk = SampleCheck("CAN node 3")
    for k in range(5):
        assert chk.check(_s(k, 0.001 * (k + 1))).seq == k
    with pytest.raises(DroppedSamples, match="^CAN node 3: sample seq jumped 4 → 6: 1 sample dropped$"):
        chk.check(_s(6, 1.0))


def test_sample_check_stale_sample_does_not_become_baseline():
    chk = SampleCheck()
    chk.check(_s(1, 1.0))
    with pytest.raises(StaleSample):
        chk.check(_s(1, 1.1))
    assert chk.check(_s(2, 1.2)).seq == 2  # compared with seq 1, not the rejected repeat


def test_sample_check_fault_mask_can_ignore_a_bit():
    chk = SampleCheck(fault_mask=~DeviceStatus.OVERRANGE & 0xFF)
    chk.check(_s(0, 1.0, status=DeviceStatus.OVERRANGE))
    with pytest.raises(DeviceFault, match="WATCHDOG_TRIPPED"):
        chk.check(_s(1, 2.0, status=DeviceStatus.OVERRANGE | DeviceStatus.WATCHDOG_TRIPPED))


def test_sample_check_status_beats_gap():
    chk = SampleCheck()
    chk.check(_s(0, 1.0))
    with pytest.raises(DeviceFault):
        chk.check(_s(5, 2.0, status=DeviceStatus.ESTOP))


def test_sample_check_rejects_non_samples():
    with pytest.raises(TypeError, match="expected a Sample, got tuple"):
        SampleCheck().check((0, 0.0))  # type: ignore[arg-type]


# ---- Sample -----------------------------------------------------------------------------------

def test_sample_is_frozen_and_its_ai_read_only_and_copied():
    buf = np.array([1.0, 2.0])
    s = Sample(t=0.5, seq=1, ai=buf, di=0b101)
    buf[0] = 42.0
    assert s.ai[0] == 1.0
    with pytest.raises(ValueError):
        s.ai[0] = 3.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.seq = 2  # type: ignore[misc]
    assert s.bit(0) and not s.bit(1) and s.bit(2)
    assert s.n_ai == 2 and s.ai.dtype == np.float64
    assert isinstance(s.status, DeviceStatus) and s.status == DeviceStatus.OK


def test_sample_accepts_numpy_scalars_from_decoders():
    s = Sample(t=np.float32(1.5), seq=np.int64(9), ai=np.array([1], dtype=np.int16), di=np.uint8(3))
    assert (s.t, s.seq, s.di) == (1.5, 9, 3) and type(s.seq) is int


@pytest.mark.parametrize("kwargs, match", [
    (dict(t=math.nan, seq=0, ai=[0.0]), "t must be a finite number"),
    (dict(t=0.0, seq=-1, ai=[0.0]), "seq must be >= 0"),
    (dict(t=0.0, seq=1.5, ai=[0.0]), "seq must be an integer"),
    (dict(t=0.0, seq=0, ai=[0.0, math.nan]), r"ai\[1\] must be finite volts, got nan"),
    (dict(t=0.0, seq=0, ai=[[0.0]]), "one-dimensional"),
    (dict(t=0.0, seq=0, ai=[0.0], di=-2), "di must be >= 0"),
])
def test_sample_rejects_bad_fields(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Sample(**kwargs)


def test_samples_compare_by_value():
    a = Sample(t=1.0, seq=2, ai=[0.5, 0.25])
    assert a == Sample(t=1.0, seq=2, ai=np.array([0.5, 0.25]))
    assert a != Sample(t=1.0, seq=2, ai=[0.5, 0.26])
    assert len({a, Sample(t=1.0, seq=2, ai=[0.5, 0.25])}) == 1


def test_describe_status():
    assert describe_status(0) == "OK"
    assert describe_status(DeviceStatus.AMP_FAULT | DeviceStatus.WATCHDOG_TRIPPED) == \
        "AMP_FAULT|WATCHDOG_TRIPPED"
    assert describe_status(0x04 | 0x400) == "WATCHDOG_TRIPPED|0x400"
