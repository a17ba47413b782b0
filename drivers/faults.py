"""Typed faults of the driver layer. A fault is raised, never returned as a plausible number.

Every class derives from :class:`DAQFault`, so the loop's supervisor can catch the family, zero the
outputs and stop, while a caller that can tolerate one kind (say, a few dropped samples during
recording) catches just that subclass. Each exception carries the context it was raised with
(sample, status, volts, ...) as attributes, and its message is one line: what, where, the value.

Hierarchy::

    DAQFault
    ├── StaleSample            no fresh data: repeated/backwards seq, time not advancing, too old
    │   ├── ReadTimeout        read(timeout) got nothing in time
    │   └── DroppedSamples     seq jumped: ``count`` samples lost (``sample`` is the new one)
    ├── Disconnected           link to the device lost (OS error, bus off, cable pulled)
    │   └── NotOpen            read/write on a DAQ that is not open
    ├── DeviceFault            the device reports status bits (``status``)
    ├── SensorRail             a sensor's volts sit at the rail (saturated)
    │   └── OpenBridge         ... of a strain bridge: an open arm drives the amp to a rail
    └── LimitSwitchTripped     a limit switch is (latched) tripped
"""

from __future__ import annotations

from drivers.sample import DeviceStatus, Sample  # the data a fault carries (a module below both)


class DAQFault(Exception):
    """Base of every driver fault. On any of them the outputs go to 0 V and the run stops."""


class StaleSample(DAQFault):
    """The data is not fresh: the sequence number did not advance (repeat or backwards), the
    timestamp did not increase, the sample is older than allowed, or no sample arrived."""

    def __init__(self, message: str, *, sample: Sample | None = None,
                 previous: Sample | None = None) -> None:
        super().__init__(message)
        self.sample = sample
        self.previous = previous


class ReadTimeout(StaleSample):
    """``DAQ.read(timeout)`` returned no sample within ``timeout_s`` seconds."""

    def __init__(self, message: str, *, timeout_s: float) -> None:
        super().__init__(message)
        self.timeout_s = timeout_s


class DroppedSamples(StaleSample):
    """The sequence number jumped: ``count`` samples between ``previous`` and ``sample`` are lost.

    ``sample`` is itself valid; a caller that tolerates gaps may catch this and use it.
    """

    def __init__(self, message: str, *, count: int, sample: Sample | None = None,
                 previous: Sample | None = None) -> None:
        super().__init__(message, sample=sample, previous=previous)
        self.count = count


class Disconnected(DAQFault):
    """The link to the device is gone (OS error, CAN bus-off, serial port vanished)."""


class NotOpen(Disconnected):
    """``read``/``write`` on a DAQ that is not open (never opened, or already closed)."""


class DeviceFault(DAQFault):
    """The device reports fault bits in ``status`` (amplifier fault, overrange, watchdog, ...)."""

    def __init__(self, message: str, *, status: DeviceStatus | int,
                 sample: Sample | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.sample = sample


class SensorRail(DAQFault):
    """A sensor's input sits at (or beyond) its rail: the number it would give is meaningless."""

    def __init__(self, message: str, *, sensor: str, volts: float, rail_v: float) -> None:
        super().__init__(message)
        self.sensor = sensor
        self.volts = volts
        self.rail_v = rail_v


class OpenBridge(SensorRail):
    """A strain bridge's input sits at a rail: the usual cause is an open bridge arm or lead,
    which unbalances a full bridge completely and drives its instrumentation amp to a rail."""


class LimitSwitchTripped(DAQFault):
    """A limit switch has tripped (debounced, latched until reset with the input released)."""

    def __init__(self, message: str, *, switch: str, bit: int) -> None:
        super().__init__(message)
        self.switch = switch
        self.bit = bit


class LinkProtocol(DAQFault):
    """The bytes on the link are not the protocol: a corrupt frame (bad sync, CRC, type or length),
    a device that does not answer as a labrig I/O device, or one whose channels disagree with the
    rig file. Bad input from the wire: the run stops, and it is not retried."""
