"""LimitSwitch: active level, debounce (N consecutive), latch, guarded reset."""

from __future__ import annotations

import pytest

from drivers.daq import Sample
from drivers.faults import LimitSwitchTripped
from drivers.switches import LimitSwitch, LimitSwitchConfig


def _sw(bit: int = 3, active_high: bool = True, debounce: int = 3) -> LimitSwitch:
    return LimitSwitch(LimitSwitchConfig(name="ccw limit", bit=bit, active_high=active_high,
                                         debounce=debounce))


ON, OFF = 1 << 3, 0   # bit 3 high / low


def test_debounce_needs_n_consecutive_active_readings():
    sw = _sw(debounce=3)
    # a bounce (two actives then a release) does not trip; three in a row do
    assert [sw.update(d) for d in (ON, ON, OFF, ON, ON, ON)] == [False] * 5 + [True]


def test_debounce_one_trips_at_once():
    sw = _sw(debounce=1)
    assert sw.update(ON) and sw.tripped


def test_other_bits_are_ignored():
    sw = _sw(debounce=1)
    assert not sw.update(0b1111_0111)   # every bit high except bit 3
    assert sw.update(0b0000_1000)


def test_active_low_wiring():
    sw = _sw(bit=2, active_high=False, debounce=2)
    assert not sw.update(0b100)          # closed loop: input high = fine
    assert not sw.update(0b000)
    assert sw.update(0b000)              # open (or broken wire) twice: tripped
    assert sw.is_active(0) and not sw.is_active(0b100)


def test_latch_holds_after_input_releases():
    sw = _sw(debounce=1)
    sw.update(ON)
    for _ in range(5):
        assert sw.update(OFF)
    assert sw.tripped and sw.active is False


def test_check_raises_while_latched():
    sw = _sw(debounce=2)
    sw.check(ON)
    with pytest.raises(LimitSwitchTripped) as e:
        sw.check(ON)
    assert str(e.value) == ("limit switch 'ccw limit' (DI bit 3): tripped (active high for "
                            "2 samples) — latched until reset")
    assert e.value.switch == "ccw limit" and e.value.bit == 3
    with pytest.raises(LimitSwitchTripped):
        sw.check(OFF)                    # input released, still latched


def test_reset_refused_while_input_active():
    sw = _sw(debounce=1)
    sw.update(ON)
    with pytest.raises(LimitSwitchTripped, match="cannot reset, input still active high"):
        sw.reset()
    assert sw.tripped
    with pytest.raises(LimitSwitchTripped):
        sw.reset(di=ON)
    assert sw.tripped


def test_reset_after_release_clears_and_restarts_debounce():
    sw = _sw(debounce=2)
    sw.update(ON)
    sw.update(ON)
    sw.reset(di=OFF)
    assert not sw.tripped and sw.count == 0
    assert not sw.update(ON)             # needs the full debounce count again
    assert sw.update(ON)


def test_reset_uses_last_reading_when_no_di_given():
    sw = _sw(debounce=1)
    sw.update(ON)
    sw.update(OFF)
    sw.reset()
    assert not sw.tripped


def test_update_from_sample():
    sw = _sw(bit=0, debounce=1)
    assert not sw.update_sample(Sample(t=0.0, seq=0, ai=[0.0], di=0b10))
    assert sw.update_sample(Sample(t=0.001, seq=1, ai=[0.0], di=0b11))


@pytest.mark.parametrize("kwargs, match", [
    (dict(name="x", bit=0, active_high=True, debounce=0), "debounce must be >= 1"),
    (dict(name="x", bit=-1, active_high=True), "bit must be >= 0"),
    (dict(name="x", bit=64, active_high=True), "bit must be <= 63"),
    (dict(name="x", bit=0, active_high=1), "active_high must be true or false"),
    (dict(name="", bit=0, active_high=True), "name must be a non-empty"),
])
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LimitSwitchConfig(**kwargs)


def test_active_level_is_required():
    with pytest.raises(TypeError):
        LimitSwitchConfig(name="x", bit=0)  # type: ignore[call-arg]
