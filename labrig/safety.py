"""The safety supervisor of the control loop: named interlocks, command limits, exit status.

Every interlock has a name that appears in the run summary, the recording's events and the exit
status. Stopping interlocks put 0 V on the motor and disable the amplifier in the tick they are
seen (the loop calls ``Rig.safe()`` at once) and stay latched for the rest of the run:

  limit_switch     a limit switch tripped (debounced, latched until reset)
  soft_limit       the measured angle left limits.soft_angle
  sensor_range     a measured angle beyond the limit-switch angles, a non-finite value
  sensor_rail      an input at the rail (SensorRail), open_bridge for a strain bridge (OpenBridge)
  stale_sample     a sample that did not advance (StaleSample), dropped_samples for a sequence gap
  disconnect       the DAQ went away (Disconnected)
  link_protocol    garbage on the link: a corrupt frame, a device that is not what the rig file
                   says (LinkProtocol); bad input from the wire, so its exit code is 2
  device_fault     the device reported a fault bit (DeviceFault); device_watchdog when that bit is
                   WATCHDOG_TRIPPED (the backend zeroed its outputs because commands stopped)
  loop_watchdog    the command went unrefreshed longer than wiring.loop_watchdog (a stall anywhere:
                   a wait, a read that blocked (ReadTimeout), the law, the OS), or --overrun-limit N
                   consecutive overruns when that is set
  recording_failed the run's recording stopped taking rows (a full or failing disk): the run stops
                   at 0 V rather than go on unrecorded; the environment's fault, so exit 2
  control_exception  the control law raised
  limit_cycle      the command sat on the voltage clamp for at least limits.limit_cycle_fraction of
                   the last limits.limit_cycle_window s: a loop that would grow without the clamp,
                   held at ±motor_voltage (an unstable law run with --allow-unstable; spillover). The
                   window is longer than a slew's own time on the clamp (up to ~1.1 s of it at the
                   start of the largest shipped slews), so only a sustained cycle trips it
  interrupted / terminated   SIGINT / SIGTERM (exit 130)

Non-stopping limits (counted, reported): ``voltage_clamp`` (|e_a| held at limits.motor_voltage)
and ``slew_rate`` (|Δe_a| per tick held at the configured rate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from drivers.daq import DeviceStatus
from drivers.faults import (DAQFault, DeviceFault, Disconnected, DroppedSamples, LimitSwitchTripped, LinkProtocol,
                            OpenBridge, ReadTimeout, SensorRail, StaleSample)

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_INTERLOCK, EXIT_INTERRUPTED = 0, 1, 2, 3, 130

STOPPING = ("limit_switch", "soft_limit", "sensor_range", "sensor_rail", "open_bridge", "stale_sample",
            "dropped_samples", "disconnect", "link_protocol", "device_fault", "device_watchdog", "loop_watchdog",
            "recording_failed", "control_exception", "limit_cycle", "interrupted", "terminated")


# Most specific class first: OpenBridge is a SensorRail, ReadTimeout and DroppedSamples are StaleSamples.
_FAULT_INTERLOCKS = ((LimitSwitchTripped, "limit_switch"), (OpenBridge, "open_bridge"), (SensorRail, "sensor_rail"),
                     (ReadTimeout, "loop_watchdog"), (DroppedSamples, "dropped_samples"),
                     (StaleSample, "stale_sample"), (Disconnected, "disconnect"), (LinkProtocol, "link_protocol"))


def interlock_for(exc: BaseException) -> str:
    """The interlock name for a fault raised by the driver layer."""
    for cls, name in _FAULT_INTERLOCKS:
        if isinstance(exc, cls):
            return name
    if isinstance(exc, DeviceFault):
        return "device_watchdog" if int(exc.status) & int(DeviceStatus.WATCHDOG_TRIPPED) else "device_fault"
    if isinstance(exc, DAQFault):
        return "device_fault"
    return "control_exception"


def exit_code_for(interlock: str | None) -> int:
    if interlock is None:
        return EXIT_OK
    if interlock in ("interrupted", "terminated"):
        return EXIT_INTERRUPTED
    if interlock in ("link_protocol", "recording_failed"):
        return EXIT_BAD_INPUT
    return EXIT_INTERLOCK


@dataclass
class Trip:
    """The first stopping interlock of a run."""

    name: str
    t_s: float
    detail: str


@dataclass
class Supervisor:
    """Per-tick checks on the measurement and on the command, with counters for the summary."""

    soft_angle: tuple[float, float]
    sensor_angle: tuple[float, float]      # plausible pot range: the limit-switch angles with a margin
    v_max: float
    slew_rate: float                       # V/s on e_a; inf = off
    dt: float
    overrun_limit: int | None = None
    trip: Trip | None = None
    clamps: int = 0
    slew_limited: int = 0
    consecutive_overruns: int = 0
    last_command: float = 0.0
    counts: dict = field(default_factory=dict)
    limit_cycle_window: float | None = None    # s of the limit_cycle window (None: no limit_cycle check)
    limit_cycle_fraction: float = 0.5          # of the window's ticks on the clamp that trips it
    clamped_now: bool = False                  # this tick's command was clamped (limit_command)
    clamped_in_window: int = 0                 # clamped ticks among the window's last ones

    def __post_init__(self) -> None:
        # limit_cycle in O(1) a tick: a ring of the window's clamped flags and their running count.
        if self.limit_cycle_window is None:
            self._ring, self.limit_cycle_ticks = bytearray(), 0
            return
        if not (math.isfinite(self.limit_cycle_window) and self.limit_cycle_window > 0
                and 0.0 < self.limit_cycle_fraction <= 1.0):
            raise ValueError(f"limit_cycle window {self.limit_cycle_window!r} s must be > 0 and fraction "
                             f"{self.limit_cycle_fraction!r} within (0, 1]")
        n = max(1, round(self.limit_cycle_window / self.dt))
        self._ring = bytearray(n)
        self._ring_i = 0
        self.limit_cycle_ticks = max(1, math.ceil(self.limit_cycle_fraction * n - 1e-9))

    def check_angle(self, theta: float) -> str | None:
        if not math.isfinite(theta) or not self.sensor_angle[0] <= theta <= self.sensor_angle[1]:
            return "sensor_range"
        if not self.soft_angle[0] <= theta <= self.soft_angle[1]:
            return "soft_limit"
        return None

    def check_overrun(self, overrun: bool) -> str | None:
        """``loop_watchdog`` after ``overrun_limit`` consecutive overruns (None: never; the loop
        bounds the time between two commands itself, wiring.loop_watchdog)."""
        self.consecutive_overruns = self.consecutive_overruns + 1 if overrun else 0
        limit = self.overrun_limit
        return "loop_watchdog" if limit is not None and self.consecutive_overruns >= limit else None

    def limit_command(self, e_a: float) -> float:
        """Slew-rate limit then clamp the armature command (both counted, neither stops the run)."""
        if not math.isfinite(e_a):
            raise ValueError(f"control law produced a non-finite command ({e_a})")
        step = self.slew_rate * self.dt
        if abs(e_a - self.last_command) > step:
            e_a = self.last_command + math.copysign(step, e_a - self.last_command)
            self.slew_limited += 1
        clamped = abs(e_a) > self.v_max
        if clamped:
            e_a = math.copysign(self.v_max, e_a)
            self.clamps += 1
        self.clamped_now = clamped
        self.last_command = e_a
        return e_a

    def check_limit_cycle(self) -> str | None:
        """After :meth:`limit_command`, once a tick: ``limit_cycle`` when the command was clamped in
        at least ``limit_cycle_fraction`` of the last ``limit_cycle_window`` s of ticks (the ticks
        before arming count as unclamped). O(1): the ring's oldest flag leaves the count, this
        tick's enters it."""
        ring = self._ring
        if not ring:
            return None
        i = self._ring_i
        c = 1 if self.clamped_now else 0           # a numpy bool when the law's command was a numpy float
        self.clamped_in_window += c - ring[i]
        ring[i] = c
        self._ring_i = i + 1 if i + 1 < len(ring) else 0
        return "limit_cycle" if self.clamped_in_window >= self.limit_cycle_ticks else None

    def limit_cycle_detail(self) -> str:
        n = len(self._ring)
        return (f"the command sat on the ±{self.v_max:g} V clamp in {self.clamped_in_window} of the last {n} ticks "
                f"({self.clamped_in_window / n:.0%} of {n * self.dt:g} s; limits.limit_cycle_fraction "
                f"{self.limit_cycle_fraction:g}): a limit cycle")

    def trip_once(self, name: str, t_s: float, detail: str = "") -> bool:
        """Latch the first stopping interlock; later ones are only counted. True if this one latched."""
        self.counts[name] = self.counts.get(name, 0) + 1
        if self.trip is None:
            self.trip = Trip(name, t_s, detail)
            return True
        return False
