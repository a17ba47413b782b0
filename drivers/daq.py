"""The DAQ contract: the one interface every backend implements (simulated rig, CAN, serial).

A backend subclasses :class:`DAQ`, implements four small hooks (``_open``, ``_close``, ``_read``,
``_write``) and tells ``DAQ.__init__`` its channel counts and watchdog (``n_ai``, ``n_ao``,
``n_do``, ``watchdog_s``). The public methods are concrete here, so the safety rules are enforced
once, for every backend:

* **Power-up safety** — ``open()`` writes 0 V on every analog output and clears every digital
  output (amplifier enable low, brake line low = braked) before it returns.
* **Exit safety** — ``close()`` (and leaving a ``with`` block, also by an exception) writes 0 V
  and clears the digital outputs *before* releasing the device. If that write fails (the link is
  gone), the device is still released and the failure re-raised: the device watchdog is then what
  makes the outputs safe.
* **Device watchdog** — the contract *requires* that the device itself drives its outputs to 0 V
  (and clears its digital outputs) when no ``write`` arrived for ``watchdog_s`` seconds, and that
  it then reports ``DeviceStatus.WATCHDOG_TRIPPED`` until re-opened. A host that hangs, or a cable
  that is pulled, must not leave the motor powered. A backend whose hardware has no watchdog
  emulates one with :class:`Watchdog` on the device side of the link (the sim, a microcontroller).
  Consequence for the loop: it writes every tick, zeros included (a write is the keep-alive).
  While the host waits on something else (a person at a prompt), ``keep_safe()`` holds the
  outputs at 0 V and keeps the link fed from a thread, for any backend.
* **Faults are typed** — ``read()`` validates each sample with a :class:`SampleCheck` (sequence
  +1, time strictly increasing, optional max age, device status) and raises the matching
  :mod:`drivers.faults` exception; an ``OSError`` from a backend hook becomes ``Disconnected``.

Units: seconds and volts. ``Sample.t`` is on the DAQ's own monotonic timebase, :meth:`DAQ.now`
(host ``time.monotonic`` by default; the sim's virtual clock in the sim). A backend with hardware
timestamps maps them onto that timebase, and unwraps a device's wrapping counter into ``seq``.
"""

from __future__ import annotations

import abc
import math
import struct
import threading
import time
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Any, TypeVar

import numpy as np

import drivers._checks as _checks
from drivers.faults import (  # re-exported: the contract's faults live with the contract
    DAQFault,
    DeviceFault,
    Disconnected,
    DroppedSamples,
    LimitSwitchTripped,
    NotOpen,
    OpenBridge,
    ReadTimeout,
    SensorRail,
    StaleSample,
)
from drivers.sample import (  # re-exported: the contract's data, in a module of its own
    DeviceStatus,
    Sample,
    describe_status,
)

_INF = math.inf
_frombuffer = np.frombuffer
_isfinite = math.isfinite
_T = TypeVar("_T")

__all__ = [
    "DAQ", "DAQFault", "DeviceFault", "DeviceStatus", "Disconnected", "DroppedSamples",
    "LimitSwitchTripped", "NotOpen", "OpenBridge", "ReadTimeout", "SafeHold", "Sample",
    "SampleCheck", "SensorRail", "StaleSample", "Watchdog", "describe_status",
]


class Watchdog:
    """Device-side output watchdog: expires when no write (``feed``) arrived within ``timeout_s``.

    A backend (or device emulator) feeds it on every accepted write and polls it with the
    current time; once expired it stays tripped (latched) until :meth:`reset`, because the
    contract says a tripped device keeps its outputs at 0 V until it is re-opened — a late write
    must not silently re-power the motor. The clock is the caller's (``now`` in seconds), so the
    sim's virtual clock works as well as ``time.monotonic``.
    """

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = _checks.positive("Watchdog", "timeout_s", timeout_s)
        self._last_feed: float | None = None
        self._tripped = False

    @property
    def armed(self) -> bool:
        """True once fed (the first write arms it) and until :meth:`reset`."""
        return self._last_feed is not None

    @property
    def tripped(self) -> bool:
        """True once the watchdog has expired; latched until :meth:`reset`."""
        return self._tripped

    @property
    def last_feed(self) -> float | None:
        """Time of the last accepted write, s, or None if not armed."""
        return self._last_feed

    def _time(self, now: float) -> float:
        now = _checks.finite("Watchdog", "now", now)
        if self._last_feed is not None and now < self._last_feed:
            raise ValueError(f"Watchdog: time went backwards, now {now!r} s < last write "
                             f"{self._last_feed!r} s (the clock must be monotonic)")
        return now

    def feed(self, now: float) -> bool:
        """Record a write at ``now``. Returns False if already tripped: the backend must then
        keep the outputs at 0 V and ignore the write's values."""
        now = self._time(now)
        if self.poll(now):
            return False
        self._last_feed = now
        return True

    def poll(self, now: float) -> bool:
        """True if tripped at ``now`` (a write is overdue by more than ``timeout_s``)."""
        now = self._time(now)
        if not self._tripped and self._last_feed is not None:
            self._tripped = (now - self._last_feed) > self.timeout_s
        return self._tripped

    def remaining(self, now: float) -> float:
        """Seconds left before expiry at ``now`` (inf if not armed, 0 if tripped)."""
        if self.poll(now):
            return 0.0
        if self._last_feed is None:
            return math.inf
        return max(0.0, self.timeout_s - (now - self._last_feed))

    def reset(self) -> None:
        """Clear the trip and disarm (the next ``feed`` arms it again). Call on (re-)open."""
        self._last_feed = None
        self._tripped = False


class SampleCheck:
    """Validates consecutive samples and raises the typed fault for the first problem found.

    Checks, in order: the sequence number advances (a repeat or a step backwards is a
    ``StaleSample``), the timestamp strictly increases (``StaleSample``), the sample is no older
    than ``max_age_s`` at ``now`` (``StaleSample``), no status bit in ``fault_mask`` is set
    (``DeviceFault``), and the sequence advanced by exactly one (``DroppedSamples`` with the
    count). The baseline for the next check moves to the new sample whenever its ``seq`` and
    ``t`` both advanced — so after a ``DroppedSamples`` a caller that tolerates gaps continues
    normally, while a repeated sample never becomes the reference.
    """

    def __init__(self, source: str = "DAQ", *, max_age_s: float | None = None,
                 fault_mask: int | None = None) -> None:
        self.source = _checks.name("SampleCheck", "source", source)
        self.max_age_s = (None if max_age_s is None
                          else _checks.positive("SampleCheck", "max_age_s", max_age_s))
        # None: every status bit is a fault, including bits DeviceStatus has no name for.
        self.fault_mask = (None if fault_mask is None
                           else _checks.integer("SampleCheck", "fault_mask", int(fault_mask), lo=0))
        self.last: Sample | None = None

    def reset(self) -> None:
        """Forget the previous sample (on open, after a device restart)."""
        self.last = None

    def check(self, sample: Sample, now: float | None = None) -> Sample:
        """Return ``sample`` if it is valid after the previous one; otherwise raise.

        ``now`` (s, same timebase as ``sample.t``) is needed only for the ``max_age_s`` check.
        """
        prev = self.last
        # Fast path, the clean stream of every tick: a Sample exactly one seq after the previous,
        # later in time, young enough, status OK. Nothing below would raise for it, and the
        # baseline moves to it, exactly as the full checks below do.
        if (prev is not None and type(sample) is Sample and sample.seq == prev.seq + 1
                and sample.t > prev.t and not sample.status
                and (self.max_age_s is None or now is None
                     or (type(now) is float and now - sample.t <= self.max_age_s))):
            self.last = sample
            return sample
        if not isinstance(sample, Sample):
            raise TypeError(f"{self.source}: expected a Sample, got {type(sample).__name__}")
        src = self.source
        if prev is not None:
            if sample.seq == prev.seq:
                raise StaleSample(f"{src}: sample seq {sample.seq} repeats the previous one "
                                  f"— stale sample", sample=sample, previous=prev)
            if sample.seq < prev.seq:
                raise StaleSample(f"{src}: sample seq went backwards {prev.seq} → {sample.seq} "
                                  f"— device restarted?", sample=sample, previous=prev)
            if sample.t <= prev.t:
                raise StaleSample(f"{src}: sample seq {sample.seq} timestamp {sample.t!r} s does "
                                  f"not advance past {prev.t!r} s", sample=sample, previous=prev)
            self.last = sample
        else:
            self.last = sample

        if self.max_age_s is not None and now is not None:
            age = float(now) - sample.t
            if age > self.max_age_s:
                raise StaleSample(f"{src}: sample seq {sample.seq} is {age:.6g} s old "
                                  f"(max {self.max_age_s:.6g} s)", sample=sample, previous=prev)

        status = int(sample.status)
        bad = status if self.fault_mask is None else status & self.fault_mask
        if bad:
            raise DeviceFault(f"{src}: device status {describe_status(bad)} at sample seq "
                              f"{sample.seq}", status=DeviceStatus(bad), sample=sample)

        if prev is not None and sample.seq != prev.seq + 1:
            lost = sample.seq - prev.seq - 1
            raise DroppedSamples(f"{src}: sample seq jumped {prev.seq} → {sample.seq}: "
                                 f"{lost} sample{'s' if lost != 1 else ''} dropped",
                                 count=lost, sample=sample, previous=prev)
        return sample


class DAQ(abc.ABC):
    """The contract every backend implements. See the module docstring for the safety rules.

    Backends implement ``_open``, ``_close``, ``_read``, ``_write``, and call
    ``super().__init__(...)`` with what the device has: ``n_ai``, ``n_ao``, ``watchdog_s`` (and
    ``n_do`` if not 32), which the properties of the same names then return; a backend whose
    counts are not fixed when it is built overrides the properties instead. Optionally it
    overrides ``sample_clock_hz`` and ``now``. Users call ``open``/``close`` (or ``with``),
    ``read`` and ``write``.
    """

    def __init__(self, *, name: str = "DAQ", sample_check: SampleCheck | None = None,
                 n_ai: int | None = None, n_ao: int | None = None, n_do: int = 32,
                 watchdog_s: float | None = None) -> None:
        self.name = _checks.name(type(self).__name__, "name", name)
        # Refused as building a class with an abstract method is: a count neither given nor
        # provided by an overriding property would otherwise surface as a 0-channel device.
        cls = type(self)
        for what, given, prop in (("n_ai", n_ai, DAQ.n_ai), ("n_ao", n_ao, DAQ.n_ao),
                                  ("watchdog_s", watchdog_s, DAQ.watchdog_s)):
            if given is None and getattr(cls, what) is prop:
                raise TypeError(f"{cls.__name__}: give {what} to DAQ.__init__ or override it")
        self._n_ai = 0 if n_ai is None else n_ai
        self._n_ao = 0 if n_ao is None else n_ao
        self._n_do = n_do
        self._ao_pack: struct.Struct | None = None           # write's clean path (_ao_of_floats)
        self._ao_last: tuple[bytes, np.ndarray] | None = None
        # Whether the counts are the plain reads of the above (no overriding property): read and
        # write then take them without the property's call, every tick.
        self._plain_counts = all(getattr(cls, what) is getattr(DAQ, what)
                                 for what in ("n_ai", "n_ao", "n_do"))
        self._watchdog_s = math.nan if watchdog_s is None else watchdog_s
        self.sample_check = sample_check if sample_check is not None else SampleCheck(self.name)
        self._is_open = False
        # Taken by what uses the device from a second thread (the keep-alive of keep_safe) and by
        # what may run beside it (a backend's out-of-band requests); never on the tick path.
        self._io_lock = threading.RLock()

    # ---- what a backend provides -------------------------------------------------------

    # Plain reads of what __init__ was given: read/write consult them on every tick.
    @property
    def n_ai(self) -> int:
        """Number of analog-input channels (length of ``Sample.ai``)."""
        return self._n_ai

    @property
    def n_ao(self) -> int:
        """Number of analog-output channels (length of the ``ao_volts`` passed to ``write``)."""
        return self._n_ao

    @property
    def watchdog_s(self) -> float:
        """Device-side watchdog timeout, s: with no write for this long the device must zero
        its outputs and report ``WATCHDOG_TRIPPED`` (required by the contract; finite, > 0)."""
        return self._watchdog_s

    @property
    def n_do(self) -> int:
        """Width of the digital-output word in bits; ``write`` rejects bits beyond it."""
        return self._n_do

    @property
    def sample_clock_hz(self) -> float | None:
        """Hardware sample clock rate, Hz, or None if sampling is software-paced (by ``read``)."""
        return None

    def now(self) -> float:
        """The timebase of ``Sample.t``, s (monotonic). The sim overrides it with virtual time."""
        return time.monotonic()

    def discard_buffered(self) -> int:
        """Drop the samples that have already arrived and not been read (a device that streams on
        its own clock fills its link while the host does something else); returns how many. The
        next read is then the next sample the device takes, and its sequence check starts afresh.
        Default: nothing to drop (a software-paced or lock-step backend)."""
        return 0

    def skip_to_newest(self) -> int:
        """Drop every sample that has arrived except the newest, which the next read returns (its
        sequence check starts afresh); returns how many were dropped. For a host that fell behind
        a device streaming on its own clock. Default: nothing to drop."""
        return 0

    @property
    def streams(self) -> bool:
        """Whether the device samples on its own clock and its samples arrive by themselves, so
        that a host paces itself by their arrival (a read waits for the next one) rather than by a
        grid of its own. Default False: a software-paced or lock-step backend, whose read takes a
        sample when asked."""
        return False

    # A read that must wait for a sample polls without sleeping when this is set (the loop sets it
    # while armed in real time: a thread that sleeps gives its CPU back, and getting it back is
    # late by the wake-up latency, on a VM by the host's scheduling). Backends that wait may use it.
    busy_wait: bool = False

    def next_sample_time(self) -> float | None:
        """When the device's next sample is due, on :meth:`now`'s timebase; None if the backend
        does not know (software-paced sampling, nothing read yet). A fixed-rate loop uses it to put
        its deadlines just after the device's sample instants, so a read does not wait."""
        return None

    @abc.abstractmethod
    def _open(self) -> None:
        """Acquire the device. Must leave its outputs at 0 V and digital outputs low."""

    @abc.abstractmethod
    def _close(self) -> None:
        """Release the device (outputs have already been zeroed, if the link allowed)."""

    @abc.abstractmethod
    def _read(self, timeout: float) -> Sample:
        """Next sample, or raise ``ReadTimeout`` after ``timeout`` s, ``Disconnected`` if the link
        is gone. Map library-specific errors (``can.CanError``, ``serial.SerialException``) to
        these; an ``OSError`` is mapped here (``TimeoutError`` → ``ReadTimeout``)."""

    @abc.abstractmethod
    def _write(self, ao_volts: np.ndarray, do: int) -> None:
        """Apply analog-output volts (float64 array of length ``n_ao``) and the digital-output
        word; feeds the device watchdog."""

    # ---- the contract, enforced here for every backend ---------------------------------

    @property
    def is_open(self) -> bool:
        """True between a successful ``open()`` and ``close()``."""
        return self._is_open

    def open(self) -> None:
        """Acquire the device and put it in the safe state: 0 V out, digital outputs low."""
        if self._is_open:
            raise RuntimeError(f"{self.name}: already open")
        _checks.positive(self.name, "watchdog_s", self.watchdog_s)
        _checks.integer(self.name, "n_ai", self.n_ai, lo=0)
        _checks.integer(self.name, "n_ao", self.n_ao, lo=0)
        _checks.integer(self.name, "n_do", self.n_do, lo=0, hi=64)
        self._guard("open", self._open)
        try:
            self._guard("open", self._write_zero)
        except BaseException:
            # A device we cannot put in the safe state is not handed to the caller.
            try:
                self._close()
            except Exception:  # noqa: BLE001 - the zeroing failure is the one to report
                pass
            raise
        self.sample_check.reset()
        self._is_open = True

    def close(self) -> None:
        """Zero the outputs (0 V, digital outputs low), then release the device. Idempotent."""
        if not self._is_open:
            return
        self._is_open = False
        try:
            self._guard("close", self._write_zero)
        finally:
            self._guard("close", self._close)

    def __enter__(self) -> DAQ:
        if not self._is_open:
            self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        # Never suppresses the exception; a failure to zero propagates chained to it.
        self.close()

    def read(self, timeout: float) -> Sample:
        """The next sample, validated by ``sample_check``; waits at most ``timeout`` s.

        Raises ``ReadTimeout`` (no sample), ``StaleSample``, ``DroppedSamples``, ``DeviceFault``,
        ``Disconnected``/``NotOpen``.
        """
        if not self._is_open:
            self._require_open("read")
        if type(timeout) is not float or not 0.0 < timeout < _INF:
            timeout = _checks.positive(self.name, "read timeout", timeout)
        try:
            try:
                sample = self._read(timeout)
            except OSError as e:  # as _guard does, without the extra call on every tick
                raise Disconnected(f"{self.name}: read failed: {e}") from e
        except Disconnected as e:
            # TimeoutError is an OSError, but a read that timed out is a stale sample, not a
            # lost link: keep the two apart for the supervisor.
            if isinstance(e.__cause__, TimeoutError):
                raise ReadTimeout(f"{self.name}: no sample within {timeout:g} s ({e.__cause__})",
                                  timeout_s=timeout) from e.__cause__
            raise
        check = self.sample_check
        if type(sample) is Sample:
            # The clean stream of every tick, SampleCheck.check's fast path inlined (a plain
            # SampleCheck only): a Sample with the contract's n_ai, one seq after the previous,
            # later in time, status OK, and — only when a maximum age is set, the one check
            # that needs the clock — young enough. Nothing in the full checks would raise for
            # it, and the baseline moves to it, exactly as there.
            prev = check.last
            if (type(check) is SampleCheck and prev is not None
                    and len(sample.ai) == (self._n_ai if self._plain_counts else self.n_ai)
                    and sample.seq == prev.seq + 1 and sample.t > prev.t and not sample.status):
                max_age = check.max_age_s
                if max_age is None:
                    check.last = sample
                    return sample
                now = self.now()
                if type(now) is float and now - sample.t <= max_age:
                    check.last = sample
                    return sample
                return check.check(sample, now)
        elif not isinstance(sample, Sample):
            raise TypeError(f"{self.name}: backend returned {type(sample).__name__}, not a Sample")
        # len(ai) is Sample.n_ai for a Sample itself (ai is 1-D), without the property's call
        if (len(sample.ai) if type(sample) is Sample else sample.n_ai) != self.n_ai:
            raise ValueError(f"{self.name}: backend returned {sample.n_ai} analog inputs at seq "
                             f"{sample.seq}, the contract says n_ai = {self.n_ai}")
        return check.check(sample, self.now())

    def write(self, ao_volts: Sequence[float], do: int) -> None:
        """Set the analog outputs (volts, one per channel) and the digital-output word.

        Every loop tick writes (zeros included): a write is the device watchdog's keep-alive.
        """
        if not self._is_open:
            self._require_open("write")
        if (type(ao_volts) is list and type(do) is int and self._plain_counts and 0 <= do
                and not do >> self._n_do and self._clean_floats(ao_volts)):
            # The clean case (anything else: the general path below checks it and says what is
            # wrong). A backend with _write_floats takes the checked floats themselves.
            floats = self._write_floats
            try:
                if floats is not None:
                    floats(ao_volts, do)
                else:
                    self._write(self._ao_of_floats(ao_volts), do)
            except OSError as e:  # as _guard does
                raise Disconnected(f"{self.name}: write failed: {e}") from e
            return
        ao = np.array(ao_volts, dtype=np.float64)  # the one copy: the backend gets it read-only
        if ao.ndim != 1:
            ao = ao.reshape(-1)
        plain = self._plain_counts
        n = len(ao)                     # ao is 1-D: its length, without building shape's tuple
        if n != (self._n_ao if plain else self.n_ao):
            raise ValueError(f"{self.name}: write got {n} analog outputs, "
                             f"expected n_ao = {self.n_ao}")
        if not ((n <= 64 and _isfinite(sum(ao.tolist()))) or _checks.all_finite(ao)):
            k = int(np.flatnonzero(~np.isfinite(ao))[0])
            raise ValueError(f"{self.name}: analog output {k} must be finite volts, "
                             f"got {float(ao[k])!r}")
        if type(do) is not int or do < 0:
            do = _checks.integer(self.name, "digital-output word", do, lo=0)
        if do >> (self._n_do if plain else self.n_do):
            raise ValueError(f"{self.name}: digital-output word {do:#x} has bits beyond "
                             f"n_do = {self.n_do}")
        ao.setflags(write=False)
        try:
            self._write(ao, do)
        except OSError as e:  # as _guard does
            raise Disconnected(f"{self.name}: write failed: {e}") from e

    _write_floats: Callable[[list[float], int], None] | None = None
    """Optional backend hook: ``_write`` for write's clean case (a list of ``n_ao`` finite Python
    floats and a digital-output word within ``n_do`` bits), handed that list itself — the
    caller's, to read at once and not keep — instead of its read-only float64 copy. For a backend
    that only reads the values (a CAN node's one command): no array built each tick. Not
    defined: every write goes to ``_write``."""

    def _clean_floats(self, ao_volts: list[Any]) -> bool:
        """``write``'s clean case: ``n_ao`` Python floats, all finite (_checks.all_finite)."""
        if len(ao_volts) != self._n_ao:
            return False
        for x in ao_volts:
            if type(x) is not float or not _isfinite(x):
                return False
        return True

    def _ao_of_floats(self, ao_volts: list[float]) -> np.ndarray:
        """``write``'s clean case (:meth:`_clean_floats`) as the backend's read-only float64
        vector — the same doubles as ``write``'s ``np.array`` copy, built from their packed bytes
        (a read-only array, without setflags), and the previous write's vector itself when the
        bytes are the same (an immutable array may be handed out twice)."""
        pack = self._ao_pack
        if pack is None or pack.size != 8 * self._n_ao:
            pack = self._ao_pack = struct.Struct(f"={self._n_ao}d")
        raw = pack.pack(*ao_volts)
        last = self._ao_last
        if last is not None and last[0] == raw:
            return last[1]
        ao = _frombuffer(raw)           # float64, its default (a keyword costs its parsing)
        self._ao_last = (raw, ao)
        return ao

    def idle(self) -> None:
        """Time the host does not need before its next read: a backend may do device-side work
        in it.

        The loop calls this after its write, before it waits for the next sample. A hardware
        backend's device samples on its own clock whatever the host does, so the default does
        nothing; the simulated rig computes its next sample here (the physics a real device would
        be living through meanwhile), which keeps that work off the host's path from a sample
        instant to its command. Never raises a fault: whatever went wrong surfaces at the next read.
        """
        if self._is_open:
            self._idle()

    def _idle(self) -> None:  # noqa: B027 - an optional hook: most devices need no idle work
        """Backend hook for :meth:`idle` (default: nothing)."""

    def keep_safe(self, period_s: float | None = None) -> SafeHold:
        """A context manager for the times the host waits on something else (a person at a prompt):
        inside it the device is kept at 0 V with its digital outputs low and the link fed, for as
        long as it lasts, by a thread that writes the zero outputs every ``period_s`` (default a
        fifth of ``watchdog_s``) and drops the samples that arrive (``discard_buffered``). On exit
        the thread is joined, what arrived meanwhile is dropped and the sequence check starts
        afresh: the next read is a fresh sample, not a stale one nor a false gap. A fault the thread
        met (the link gone) is raised on exit; a sample with status bits is kept for the next read.
        The caller must not read or write while inside (out-of-band requests that take
        ``_io_lock``, such as an emulator's fixture, may)."""
        return SafeHold(self, self.watchdog_s / 5.0 if period_s is None else period_s)

    def zero_outputs(self) -> None:
        """Write 0 V on every analog output and clear the digital outputs (stays open)."""
        self._require_open("zero outputs")
        self._guard("write", self._write_zero)

    # ---- helpers -----------------------------------------------------------------------

    def _write_zero(self) -> None:
        zeros = np.zeros(self.n_ao, dtype=np.float64)
        zeros.setflags(write=False)
        self._write(zeros, 0)

    def _require_open(self, what: str) -> None:
        if not self._is_open:
            raise NotOpen(f"{self.name}: cannot {what}: the DAQ is not open")

    def _guard(self, what: str, fn: Callable[..., _T], *args: Any) -> _T:
        # OS-level failures (port vanished, socket closed) are a lost link, typed as such.
        try:
            return fn(*args)
        except OSError as e:
            raise Disconnected(f"{self.name}: {what} failed: {e}") from e


class SafeHold:
    """:meth:`DAQ.keep_safe`'s context manager (see there)."""

    def __init__(self, daq: DAQ, period_s: float) -> None:
        self.daq = daq
        self.period_s = _checks.positive("SafeHold", "period_s", period_s)
        self.writes = 0                      # zero writes made by the thread
        self.dropped = 0                     # samples it dropped
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> SafeHold:
        daq = self.daq
        daq._require_open("keep the outputs safe")
        with daq._io_lock:
            daq._guard("write", daq._write_zero)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"{daq.name} keep-alive",
                                        daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        daq = self.daq
        while not self._stop.wait(self.period_s):
            try:
                with daq._io_lock:
                    daq._guard("write", daq._write_zero)
                    self.writes += 1
                    self.dropped += daq.discard_buffered()
            except BaseException as e:  # noqa: BLE001 - kept for the waiting thread, raised on exit
                self.error = e
                return

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        daq = self.daq
        try:
            if self.error is None and daq.is_open:
                with daq._io_lock:
                    daq._guard("write", daq._write_zero)
                    self.dropped += daq.discard_buffered()
        except DAQFault as e:
            self.error = e
        daq.sample_check.reset()
        if self.error is not None and exc_type is None:
            raise self.error
