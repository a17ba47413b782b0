"""The device-side watchdog helper, alone and inside the fake backend."""

from __future__ import annotations

import math

import pytest

from drivers.daq import Watchdog


def test_unarmed_watchdog_never_expires():
    wd = Watchdog(0.1)
    assert not wd.armed
    assert not wd.poll(1e6)
    assert wd.remaining(5.0) == math.inf


def test_expires_only_after_more_than_timeout_since_last_feed():
    # Binary-exact times (multiples of 2**-3), so "exactly at the timeout" is exact.
    wd = Watchdog(0.125)
    assert wd.feed(10.0)
    assert not wd.poll(10.125)          # exactly at the timeout: not yet overdue
    assert wd.remaining(10.0625) == 0.0625
    assert wd.feed(10.125)              # fed in time: the deadline moves
    assert not wd.poll(10.25)
    assert wd.poll(10.25 + 2**-20)
    assert wd.tripped and wd.remaining(10.5) == 0.0


def test_trip_is_latched_and_late_writes_are_refused():
    wd = Watchdog(0.05)
    wd.feed(0.0)
    assert wd.poll(1.0)
    assert wd.feed(1.0) is False       # the backend must keep outputs at 0 V
    assert wd.poll(1.0) and wd.tripped


def test_feed_after_silent_expiry_reports_trip():
    # The backend may never have polled: feeding late still detects the expiry.
    wd = Watchdog(0.05)
    wd.feed(0.0)
    assert wd.feed(0.5) is False
    assert wd.tripped


def test_reset_clears_and_disarms():
    wd = Watchdog(0.05)
    wd.feed(0.0)
    wd.poll(1.0)
    wd.reset()
    assert not wd.tripped and not wd.armed and wd.last_feed is None
    assert wd.feed(2.0) and not wd.poll(2.04)


def test_time_going_backwards_is_an_error():
    wd = Watchdog(0.1)
    wd.feed(5.0)
    with pytest.raises(ValueError, match="time went backwards"):
        wd.poll(4.9)


@pytest.mark.parametrize("bad", [0.0, -0.1, math.nan, math.inf, True])
def test_rejects_bad_timeout(bad):
    with pytest.raises(ValueError, match="Watchdog: timeout_s"):
        Watchdog(bad)


def test_fake_device_zeroes_outputs_when_host_stops_writing(fake):
    fake.open()                          # the zeroing write arms the watchdog
    fake.write([5.0], 0b11)
    fake.advance(0.05)
    fake.write([5.0], 0b11)              # keep-alive in time
    fake.advance(0.08)
    assert fake.outputs == ((5.0,), 0b11)
    fake.advance(0.05)                   # 0.13 s since the last write > 0.1 s
    assert fake.outputs == ((0.0,), 0)
    fake.write([5.0], 0b11)              # a late write does not re-power the motor
    assert fake.outputs == ((0.0,), 0)
    assert fake.device_status.name == "WATCHDOG_TRIPPED"
