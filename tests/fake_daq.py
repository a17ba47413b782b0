"""A tiny in-memory DAQ backend to exercise the contract (kept out of drivers/ on purpose).

The fake has a virtual clock (``t``), a queue of scripted samples, a device-side ``Watchdog``,
an event log (``events``) recording the order of open/write/close, and hooks that make the next
read/write/open fail, so each fault path of ``drivers.daq.DAQ`` can be driven deterministically.
One of the backends of the DAQ-contract suite (tests/test_daq_contract.py), and the ``fake``
fixture of tests/drivers. Imports only drivers.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from drivers.daq import DAQ, DeviceStatus, ReadTimeout, Sample, SampleCheck, Watchdog


class FakeDAQ(DAQ):
    def __init__(self, *, n_ai: int = 4, n_ao: int = 1, n_do: int = 8, watchdog_s: float = 0.1,
                 sample_check: SampleCheck | None = None) -> None:
        super().__init__(name="fake DAQ", sample_check=sample_check, n_ai=n_ai, n_ao=n_ao,
                         n_do=n_do, watchdog_s=watchdog_s)
        self.t = 100.0                       # virtual monotonic clock, s
        self.queue: deque[Sample] = deque()
        self.events: list[tuple] = []        # ("open",), ("write", ao tuple, do), ("close",)
        self.outputs: tuple[tuple[float, ...], int] = ((99.0,) * n_ao, 0xFF)  # garbage until opened
        self.device_open = False
        self.watchdog: Watchdog | None = None  # the device builds it when opened
        self.read_error: BaseException | None = None
        self.write_error: BaseException | None = None
        self._next_seq = 0

    def now(self) -> float:
        return self.t

    # backend hooks
    def _open(self) -> None:
        self.events.append(("open",))
        self.device_open = True
        self.watchdog = Watchdog(self._watchdog_s)
        self._next_seq = 0                   # as a device restarts its counter when opened

    def _close(self) -> None:
        self.events.append(("close",))
        self.device_open = False

    def _read(self, timeout: float) -> Sample:
        if self.read_error is not None:
            err, self.read_error = self.read_error, None
            raise err
        if not self.queue:
            self.t += timeout
            raise ReadTimeout(f"{self.name}: no sample within {timeout} s", timeout_s=timeout)
        return self.queue.popleft()

    def _write(self, ao_volts: np.ndarray, do: int) -> None:
        if self.write_error is not None:
            raise self.write_error
        assert not ao_volts.flags.writeable  # the contract hands backends a read-only vector
        self.events.append(("write", tuple(float(v) for v in ao_volts), do))
        assert self.watchdog is not None
        if self.watchdog.feed(self.t):
            self.outputs = (tuple(float(v) for v in ao_volts), do)

    # test helpers
    def advance(self, dt: float) -> None:
        """Move the virtual clock; the device zeroes its outputs if its watchdog expires."""
        self.t += dt
        if self.watchdog is not None and self.watchdog.poll(self.t):
            self.outputs = ((0.0,) * self._n_ao, 0)

    def push(self, ai=None, *, di: int = 0, status: int = DeviceStatus.OK,
             seq: int | None = None, t: float | None = None, dt: float = 0.001) -> Sample:
        """Queue one sample; seq and t advance automatically unless given."""
        if t is None:
            self.t += dt
            t = self.t
        if seq is None:
            seq = self._next_seq
        self._next_seq = seq + 1
        ai = np.zeros(self._n_ai) if ai is None else ai
        s = Sample(t=t, seq=seq, ai=ai, di=di, status=status)
        self.queue.append(s)
        return s

    @property
    def device_status(self) -> DeviceStatus:
        tripped = self.watchdog is not None and self.watchdog.tripped
        return DeviceStatus.WATCHDOG_TRIPPED if tripped else DeviceStatus.OK

    def writes(self) -> list[tuple]:
        return [e for e in self.events if e[0] == "write"]
