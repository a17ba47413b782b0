"""The contract's data and its checks on their own: ``Sample``, ``SampleCheck``, the faults.

What a backend does with them (power-up and exit safety, validation, typed faults from ``read``)
is the DAQ-contract suite, run on every backend: tests/test_daq_contract.py."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from drivers.daq import DAQ, SampleCheck
from drivers.faults import DAQFault, DeviceFault, DroppedSamples, StaleSample
from drivers.sample import DeviceStatus, Sample, describe_status


def test_base_class_is_abstract():
    with pytest.raises(TypeError):
        DAQ()  # type: ignore[abstract]


class _Hooks(DAQ):
    def _open(self): pass
    def _close(self): pass
    def _read(self, timeout): raise NotImplementedError
    def _write(self, ao_volts, do): pass


def test_a_backend_gives_its_channels_and_watchdog_to_the_base_class():
    with pytest.raises(TypeError, match="_Hooks: give n_ai to DAQ.__init__ or override it"):
        _Hooks()
    daq = _Hooks(n_ai=3, n_ao=2, watchdog_s=0.5)
    assert (daq.n_ai, daq.n_ao, daq.n_do, daq.watchdog_s) == (3, 2, 32, 0.5)
    assert _Hooks(n_ai=1, n_ao=1, n_do=8, watchdog_s=0.1).n_do == 8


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
    with pytest.raises(DroppedSamples,
                       match="^CAN node 3: sample seq jumped 4 → 6: 1 sample dropped$"):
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
