"""``DAQ.keep_safe``: while the host waits on a person, any backend of the contract is held at 0 V,
its device watchdog fed and its arriving samples dropped; afterwards the reads are fresh.

The backend here is written against the contract alone, as a CAN backend would be: a device that
samples on the wall clock (1 kHz) whether the host reads or not, with a device-side
``drivers.daq.Watchdog`` that zeroes the outputs and flags every later sample when a write comes
late. The watchdog is the judge: the hold must keep it from tripping over waits many times longer.
"""

from __future__ import annotations

import threading
import time

import pytest

from drivers.daq import DAQ, DeviceFault, DeviceStatus, Disconnected, ReadTimeout, Sample, Watchdog

RATE = 1000.0
WATCHDOG_S = 0.05


class ClockedDAQ(DAQ):
    """A device sampling on its own clock (sample k at open + k/RATE), buffered until read."""

    def __init__(self) -> None:
        super().__init__(name="clocked DAQ")
        self.watchdog = Watchdog(WATCHDOG_S)
        self.writes: list[tuple[tuple[float, ...], int]] = []
        self.fail_writes = False
        self._t0 = 0.0
        self._next = 0                       # the next sample the host has not taken
        self._lock = threading.Lock()        # the device's own: the host calls from two threads

    n_ai = property(lambda self: 2)
    n_ao = property(lambda self: 1)
    watchdog_s = property(lambda self: WATCHDOG_S)
    sample_clock_hz = property(lambda self: RATE)

    def _open(self) -> None:
        self._t0, self._next = time.monotonic(), 0
        self.watchdog.reset()

    def _close(self) -> None:
        pass

    def _write(self, ao_volts, do: int) -> None:
        if self.fail_writes:
            raise OSError("bus off")
        with self._lock:
            if self.watchdog.feed(time.monotonic()):      # False once tripped: outputs stay 0 V
                self.writes.append((tuple(ao_volts.tolist()), int(do)))

    def _arrived(self) -> int:
        return int((time.monotonic() - self._t0) * RATE) + 1   # samples 0 .. now taken so far

    def _read(self, timeout: float) -> Sample:
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                if self._next < self._arrived():
                    k, self._next = self._next, self._next + 1
                    t = self._t0 + k / RATE
                    tripped = self.watchdog.poll(max(t, self.watchdog.last_feed or t))
                    status = DeviceStatus.WATCHDOG_TRIPPED if tripped else DeviceStatus.OK
                    return Sample(t, k, [0.1, 0.2], 0, status)
            if time.monotonic() >= deadline:
                raise ReadTimeout(f"{self.name}: no sample within {timeout:g} s", timeout_s=timeout)
            time.sleep(1e-4)

    def discard_buffered(self) -> int:
        with self._lock:
            n = max(0, self._arrived() - self._next)
            self._next += n
        if n:
            self.sample_check.reset()
        return n


@pytest.fixture
def daq():
    d = ClockedDAQ()
    d.open()
    yield d
    d.fail_writes = False
    d.close()


def _reads(d: DAQ, n: int) -> list[Sample]:
    out = []
    for _ in range(n):
        d.write([0.0], 0)
        out.append(d.read(0.5))
    return out


def test_a_wait_without_the_hold_trips_the_device_watchdog(daq):
    # The control: the fault the hold is there to prevent, on this very backend.
    _reads(daq, 5)
    time.sleep(4 * WATCHDOG_S)
    daq.write([0.0], 0)
    with pytest.raises(DeviceFault) as ei:
        for _ in range(1000):
            daq.read(0.5)
    assert int(ei.value.status) & int(DeviceStatus.WATCHDOG_TRIPPED)


def test_a_wait_ten_watchdogs_long_inside_the_hold_keeps_the_device_safe_and_fed(daq):
    _reads(daq, 5)
    daq.write([2.5], 0b11)                           # outputs live before the wait (e.g. a test's)
    n_before = len(daq.writes)
    with daq.keep_safe() as hold:
        time.sleep(10 * WATCHDOG_S)
        t_end = time.monotonic()
    assert not daq.watchdog.tripped
    during = daq.writes[n_before:]
    assert len(during) >= 2 and all(w == ((0.0,), 0) for w in during)   # 0 V, every output low
    assert hold.dropped > 0                          # the device's samples of the wait were drained
    # no DroppedSamples for the pause, no stale sample
    after = _reads(daq, 20)
    assert after[0].t > t_end - 0.02 and not any(s.status for s in after)
    assert [s.seq for s in after] == list(range(after[0].seq, after[0].seq + 20))


def test_the_hold_is_joined_on_an_exception_and_ctrl_c(daq):
    for exc in (RuntimeError("operator's tool broke"), KeyboardInterrupt()):
        threads = threading.active_count()
        with pytest.raises(type(exc)):
            with daq.keep_safe():
                raise exc
        assert threading.active_count() == threads   # the keep-alive thread has ended
    assert not daq.watchdog.tripped and not any(s.status for s in _reads(daq, 3))


def test_a_link_lost_during_the_hold_is_raised_when_it_ends(daq):
    with pytest.raises(Disconnected, match="bus off"):
        with daq.keep_safe(period_s=0.005):
            daq.fail_writes = True
            time.sleep(0.05)


def test_the_hold_needs_an_open_daq():
    d = ClockedDAQ()
    with pytest.raises(Disconnected, match="not open"):
        with d.keep_safe():
            pass
