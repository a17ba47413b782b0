"""What a device reports: one :class:`Sample` per acquisition and its :class:`DeviceStatus` bits.

The contract's data, below the contract itself (:mod:`drivers.daq`) and its typed faults
(:mod:`drivers.faults`), which both carry samples: neither imports the other for them.

``Sample.from_packed``'s clean case is compiled when the optional extension ``drivers._sample``
(drivers/_sample.c) is built: checked against the Python method at import, then put in its place;
``LABRIG_DRIVERS_KERNEL=python`` keeps the Python method (:func:`kernel_status` says which).
"""

from __future__ import annotations

import enum
import importlib
import math
import os
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np

import drivers._checks as _checks

_isfinite = math.isfinite
_frombuffer = np.frombuffer
_new = object.__new__

__all__ = ["DeviceStatus", "Sample", "compiled", "describe_status", "kernel_status"]

KERNEL_ENV = "LABRIG_DRIVERS_KERNEL"   # "python": the Python paths, whatever is built


class DeviceStatus(enum.IntFlag):
    """Status bits a device reports with each sample. ``OK`` (0) means no fault.

    Backends map their device's own bits onto these; a bit with no equivalent is kept as an
    unnamed bit (>= 0x100) rather than dropped, so it still counts as a fault.
    """

    OK = 0
    AMP_FAULT = 0x01         # power amplifier reports a fault (overcurrent, overtemperature)
    OVERRANGE = 0x02         # an ADC input is beyond its conversion range
    WATCHDOG_TRIPPED = 0x04  # no write within watchdog_s: the device zeroed its outputs
    BUFFER_OVERRUN = 0x08    # the device's sample FIFO overflowed (samples lost on the device)
    COMM_ERROR = 0x10        # CRC/framing errors or a bus error counter above its threshold
    SUPPLY_FAULT = 0x20      # a supply rail (sensor excitation, amplifier) is out of tolerance
    ESTOP = 0x40             # a hardware emergency stop is active


def describe_status(status: int) -> str:
    """``'AMP_FAULT|WATCHDOG_TRIPPED'`` for the set bits (unnamed bits as hex), ``'OK'`` for 0.

    Spelled out here because ``str()`` of an IntFlag differs between Python 3.10 and 3.11.
    """
    status = int(status)
    if status == 0:
        return "OK"
    names = []
    rest = status
    for member in DeviceStatus:
        if member.value and status & member.value:
            names.append(str(member.name))  # a member of a flag enum always has its name
            rest &= ~member.value
    if rest:
        names.append(hex(rest))
    return "|".join(names)


_STATUS: dict[int, DeviceStatus] = {0: DeviceStatus.OK}
"""``DeviceStatus(bits)`` by bits: building an IntFlag member costs about a microsecond, and a
device reports the same few status words over and over (almost always 0)."""
_STATUS_MAX = 1024  # a device sending ever-new words must not grow the cache without bound

_PACKS: dict[int, struct.Struct] = {}
"""``Sample.from_floats``'s packer by channel count (a device has one or two counts)."""


def _status(bits: int) -> DeviceStatus:
    st = _STATUS.get(bits)
    if st is None:
        st = DeviceStatus(bits)
        if len(_STATUS) < _STATUS_MAX:
            _STATUS[bits] = st
    return st


@dataclass(frozen=True, init=False)
class Sample:
    """One acquisition from the device.

    t:      timestamp, s, on the DAQ's monotonic timebase (:meth:`DAQ.now`)
    seq:    sequence number, +1 per sample on the device (a gap means samples were lost)
    ai:     analog-input volts at the converter, one per channel (read-only float64 array)
    di:     digital inputs as a bit field (bit k = input line k)
    status: device status bits (:class:`DeviceStatus`)
    """

    t: float
    seq: int
    ai: np.ndarray
    di: int = 0
    status: DeviceStatus = DeviceStatus.OK

    # Written out instead of the generated __init__ + __post_init__ because a backend builds one
    # of these every tick: each field is validated and stored once (the generated pair stored
    # each twice), plain floats and ints skip the numbers ABC checks, and the fields go straight
    # into the instance dict (what the frozen dataclass's object.__setattr__ would do, slower).
    # Checks, their order and their messages are those of the _checks helpers.
    def __init__(self, t: float, seq: int, ai: np.ndarray | Sequence[float], di: int = 0,
                 status: DeviceStatus | int = DeviceStatus.OK) -> None:
        if type(t) is not float or not _isfinite(t):
            t = _checks.finite("Sample", "t", t)
        if type(seq) is not int or seq < 0:
            seq = _checks.integer("Sample", "seq", seq, lo=0)
        if type(di) is not int or di < 0:
            di = _checks.integer("Sample", "di", di, lo=0)
        if type(status) is not int or status < 0:
            status = _checks.integer("Sample", "status", status, lo=0)
        try:
            arr = np.array(ai, dtype=np.float64)  # a copy: the caller's buffer may be reused
        except (TypeError, ValueError):
            raise ValueError(f"Sample: ai must be a sequence of volts, got {ai!r}") from None
        if arr.ndim != 1:
            raise ValueError(f"Sample: ai must be one-dimensional, got shape {arr.shape}")
        # _checks.all_finite, inlined (the sum test is exact: see there).
        if not ((arr.shape[0] <= 64 and _isfinite(sum(arr.tolist()))) or _checks.all_finite(arr)):
            k = int(np.flatnonzero(~np.isfinite(arr))[0])
            raise ValueError(f"Sample: ai[{k}] must be finite volts, got {float(arr[k])!r} "
                             f"(seq {seq})")
        arr.setflags(write=False)
        st = _STATUS.get(status)
        d = self.__dict__
        d["t"] = t
        d["seq"] = seq
        d["ai"] = arr
        d["di"] = di
        d["status"] = st if st is not None else _status(status)

    @classmethod
    def from_floats(cls, t: float, seq: int, ai: list[float] | tuple[float, ...], di: int = 0,
                    status: DeviceStatus | int = 0) -> Sample:
        """``Sample(t, seq, ai, di, status)`` for a backend that holds the volts as a fresh list
        (or tuple) of Python floats, as every backend's tick does: the same checks, the same
        Sample, equal field for field and bit for bit. The array is built from the floats' packed
        bytes, so it is read-only as built (no copy of a copy, no flag to set): about half the
        cost of ``Sample()``'s conversion. Anything off the clean case (t not a finite float, a
        seq, di or status that is not a non-negative int, volts that are not all finite numbers,
        more than 64 of them, a subclass) goes through ``Sample()`` itself, which raises as it
        always does."""
        if cls is Sample and (type(ai) is list or type(ai) is tuple) and 0 < len(ai) <= 64:
            n = len(ai)
            pack = _PACKS.get(n)
            if pack is None:
                pack = _PACKS[n] = struct.Struct(f"={n}d")
            try:
                raw = pack.pack(*ai)       # struct.error: not numbers (Sample says which)
                # Finite exactly when every volt is, or an overflow to inf (then Sample's own
                # test decides, as in __init__). pack converted them as np.array does.
                clean = _isfinite(sum(ai))
            except (struct.error, TypeError, OverflowError):
                clean = False
            if clean:                      # the same doubles, checked finite: from_packed's case
                return Sample.from_packed(t, seq, raw, di, status)
        return cls(t, seq, ai, di, status)

    @classmethod
    def from_packed(cls, t: float, seq: int, raw: bytes, di: int = 0,
                    status: DeviceStatus | int = 0) -> Sample:
        """``Sample(t, seq, np.frombuffer(raw), di, status)`` for a backend whose compiled code
        hands over the volts already as their packed float64s (native byte order, 1 to 64 of
        them) and has checked every one finite — the caller's guarantee, which this method does
        not re-check (that check is what it saves, with the pack of ``from_floats``). The same
        Sample, equal field for field and bit for bit; the array is a read-only view of ``raw``.
        Off the clean case (t not a finite float, a seq, di or status that is not a
        non-negative int, ``raw`` not bytes of 8 to 512 bytes in whole doubles, a subclass) it
        goes through ``Sample()`` on the unpacked doubles, which checks and raises as always."""
        n = len(raw) if type(raw) is bytes else 0
        if (cls is Sample and type(t) is float and type(seq) is int and type(di) is int
                and type(status) is int and 0 < n <= 512 and not n & 7 and _isfinite(t)
                and seq >= 0 and di >= 0 and status >= 0):
            self = _new(Sample)
            d = self.__dict__
            d["t"] = t
            d["seq"] = seq
            d["ai"] = _frombuffer(raw)
            d["di"] = di
            st = _STATUS.get(status)
            d["status"] = st if st is not None else _status(status)
            return self
        try:
            volts = _frombuffer(raw)
        except (TypeError, ValueError):
            raise ValueError(f"Sample: ai must be packed float64 volts, got "
                             f"{repr(raw)[:80]}") from None
        return cls(t, seq, volts, di, status)

    def __post_init__(self) -> None:
        # Only a dataclass *subclass* with a generated __init__ gets here: validate the same way.
        Sample.__init__(self, self.t, self.seq, self.ai, self.di, self.status)

    # The generated __eq__ would compare arrays element-wise and fail on truth-testing.
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Sample):
            return NotImplemented
        return (self.t == other.t and self.seq == other.seq and self.di == other.di
                and self.status == other.status and np.array_equal(self.ai, other.ai))

    def __hash__(self) -> int:
        return hash((self.t, self.seq, self.ai.tobytes(), self.di, int(self.status)))

    @property
    def n_ai(self) -> int:
        """Number of analog-input channels in this sample."""
        return int(self.ai.shape[0])

    def bit(self, k: int) -> bool:
        """Digital input line ``k`` (True = high)."""
        _checks.integer("Sample.bit", "k", k, lo=0)
        return bool((self.di >> k) & 1)


# ---- the compiled twin (drivers/_sample.c) ---------------------------------------------------

python_from_packed = Sample.__dict__["from_packed"].__func__
"""The Python ``from_packed`` (a function of cls, t, seq, raw, di, status): the reference the
compiled one is checked against, and what it hands everything off its clean case to."""


def _kernel_check(kernel: ModuleType) -> str | None:
    """The compiled from_packed against the Python one on deterministic clean cases (1, 2, 5 and
    64 volts; a cached and a new status word; di and status defaulted) and two cases off it (a
    NaN t, a bytearray): None if the same Sample field for field and bit for bit (the same objects
    stored, a read-only float64 view of raw, the same dict order), or the same exception; else
    what differed."""
    compiled = kernel.from_packed
    new_bits = 0x1_0000_0000 + len(_STATUS)          # not a status word a device sends
    cases: list[tuple] = []
    for n, status in ((1, 0), (2, 3), (5, new_bits), (64, 0)):
        raw = struct.pack(f"={n}d", *(math.sin(1.7 * k + n) * 3.0 for k in range(n)))
        cases.append((Sample, 0.001 * n, 7 * n, raw, n & 3, status))
    cases.append((Sample, 0.5, 1, cases[0][3]))
    for args in cases:
        want = python_from_packed(*args)
        _STATUS.pop(new_bits, None)                  # both meet the new word first
        s = compiled(*args)
        d, w = s.__dict__, want.__dict__
        if (type(s) is not Sample or list(d) != list(w)
                or any(d[k] is not w[k] for k in ("t", "seq", "di", "status"))
                or d["ai"].tobytes() != w["ai"].tobytes() or d["ai"].base is not args[3]
                or d["ai"].dtype != np.float64 or d["ai"].flags.writeable):
            return f"the compiled from_packed of {len(args[3]) // 8} volts differs from Python's"
    _STATUS.pop(new_bits, None)
    for args in ((Sample, math.nan, 0, cases[0][3], 0, 0),
                 (Sample, 1.0, 0, bytearray(cases[1][3]), 0, 0)):
        outcomes = []
        for fn in (python_from_packed, compiled):
            try:
                outcomes.append(("ok", fn(*args)))
            except ValueError as exc:
                outcomes.append(("raised", str(exc)))
        if outcomes[0] != outcomes[1]:
            return "the compiled from_packed off its clean case differs from Python's"
    return None


def _load_kernel() -> tuple[ModuleType | None, str]:
    if os.environ.get(KERNEL_ENV, "").strip().lower() == "python":
        return None, f"python (the reference path: {KERNEL_ENV}=python)"
    try:
        kernel = importlib.import_module("drivers._sample")
    except ImportError as exc:
        return None, f"python (drivers._sample is not built: {exc})"
    kernel.setup(Sample, python_from_packed, _STATUS, _status, np.frombuffer)
    bad = _kernel_check(kernel)
    if bad is not None:
        return None, f"python ({bad})"
    return kernel, f"compiled ({Path(str(kernel.__file__)).name})"


# Chosen once, at import: RigSim binds Sample.from_packed when it is imported.
_KERNEL, _KERNEL_STATUS = _load_kernel()
if _KERNEL is not None:
    # The compiled function in the Python method's place (a classmethod like it: Sample's or a
    # subclass's from_packed, the same signature); from_floats ends in it.
    setattr(Sample, "from_packed", classmethod(_KERNEL.from_packed))  # noqa: B010 - a method


def kernel_status() -> str:
    """Which path builds ``Sample.from_packed``'s clean case (and ``labrig.rig``'s read_tick
    conversion) in this process, and why: ``compiled (...)`` (drivers/_sample.c, checked against
    the Python path at import: the same Sample) or ``python (...)``."""
    return _KERNEL_STATUS


def compiled() -> ModuleType | None:
    """The compiled twins (``drivers._sample``) if this process uses them, else None."""
    return _KERNEL
