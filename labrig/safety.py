"""The safety supervisor of the control loop: named interlocks, command limits, exit status.

Every interlock has a name (``Interlock``) that appears in the run summary, the recording's
events and the exit status (``exit_code_for``: a ``labrig.errors.ExitCode``). Stopping
interlocks put 0 V on the motor and disable the amplifier in the tick they are seen (the loop
calls ``Rig.safe()`` at once) and stay latched for the rest of the run:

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
  limit_cycle      the command sat on the voltage clamp for at least limits.limit_cycle_fraction
                   of the last limits.limit_cycle_window s: a loop that would grow without the
                   clamp, held at ±motor_voltage (an unstable law run with --allow-unstable;
                   spillover). The window is longer than a slew's own time on the clamp (up to
                   ~1.1 s of it at the start of the largest shipped slews), so only a sustained
                   cycle trips it
  interrupted / terminated   SIGINT / SIGTERM, SIGHUP, SIGQUIT (exit 130)

Non-stopping limits (counted, reported): ``voltage_clamp`` (|e_a| held at limits.motor_voltage)
and ``slew_rate`` (|Δe_a| per tick held at the configured rate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from drivers import faults
from drivers.sample import DeviceStatus
from labrig.errors import ExitCode
from labrig.strenum import StrEnum

__all__ = ["STOPPING", "Interlock", "Supervisor", "Trip", "exit_code_for", "interlock_for"]


class Interlock(StrEnum):
    """The stopping interlocks, by the names the summary, the events and the exit status carry
    (the module docstring says what trips each)."""

    LIMIT_SWITCH = "limit_switch"
    SOFT_LIMIT = "soft_limit"
    SENSOR_RANGE = "sensor_range"
    SENSOR_RAIL = "sensor_rail"
    OPEN_BRIDGE = "open_bridge"
    STALE_SAMPLE = "stale_sample"
    DROPPED_SAMPLES = "dropped_samples"
    DISCONNECT = "disconnect"
    LINK_PROTOCOL = "link_protocol"
    DEVICE_FAULT = "device_fault"
    DEVICE_WATCHDOG = "device_watchdog"
    LOOP_WATCHDOG = "loop_watchdog"
    RECORDING_FAILED = "recording_failed"
    CONTROL_EXCEPTION = "control_exception"
    LIMIT_CYCLE = "limit_cycle"
    INTERRUPTED = "interrupted"
    TERMINATED = "terminated"


STOPPING: tuple[Interlock, ...] = tuple(Interlock)     # every interlock stops the run

# Local names for the per-tick checks' results (a global reads faster than an enum attribute;
# they are returned only when a check trips).
_SENSOR_RANGE, _SOFT_LIMIT = Interlock.SENSOR_RANGE, Interlock.SOFT_LIMIT
_LOOP_WATCHDOG, _LIMIT_CYCLE = Interlock.LOOP_WATCHDOG, Interlock.LIMIT_CYCLE

# Most specific class first: OpenBridge is a SensorRail, ReadTimeout and DroppedSamples are
# StaleSamples.
_FAULT_INTERLOCKS = ((faults.LimitSwitchTripped, Interlock.LIMIT_SWITCH),
                     (faults.OpenBridge, Interlock.OPEN_BRIDGE),
                     (faults.SensorRail, Interlock.SENSOR_RAIL),
                     (faults.ReadTimeout, Interlock.LOOP_WATCHDOG),
                     (faults.DroppedSamples, Interlock.DROPPED_SAMPLES),
                     (faults.StaleSample, Interlock.STALE_SAMPLE),
                     (faults.Disconnected, Interlock.DISCONNECT),
                     (faults.LinkProtocol, Interlock.LINK_PROTOCOL))

# What each interlock exits with when it ends a run (the others: ExitCode.INTERLOCK). A signal's
# stop is the operator's; garbage on the link and a disk that failed are the input's or the
# environment's, as a bad file is.
_EXIT_CODES = {Interlock.INTERRUPTED: ExitCode.INTERRUPTED,
               Interlock.TERMINATED: ExitCode.INTERRUPTED,
               Interlock.LINK_PROTOCOL: ExitCode.BAD_INPUT,
               Interlock.RECORDING_FAILED: ExitCode.BAD_INPUT}


def interlock_for(exc: BaseException) -> Interlock:
    """The interlock for a fault raised by the driver layer."""
    for cls, name in _FAULT_INTERLOCKS:
        if isinstance(exc, cls):
            return name
    if isinstance(exc, faults.DeviceFault):
        if int(exc.status) & int(DeviceStatus.WATCHDOG_TRIPPED):
            return Interlock.DEVICE_WATCHDOG
        return Interlock.DEVICE_FAULT
    if isinstance(exc, faults.DAQFault):
        return Interlock.DEVICE_FAULT
    return Interlock.CONTROL_EXCEPTION


def exit_code_for(interlock: str | None) -> ExitCode:
    """The exit code of a run that ``interlock`` stopped (None: it was not stopped)."""
    if interlock is None:
        return ExitCode.OK
    return _EXIT_CODES.get(interlock, ExitCode.INTERLOCK)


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
    sensor_angle: tuple[float, float]      # plausible pot range: the limit switches' with a margin
    v_max: float
    slew_rate: float                       # V/s on e_a; inf = off
    dt: float
    overrun_limit: int | None = None
    trip: Trip | None = None
    clamps: int = 0
    slew_limited: int = 0
    consecutive_overruns: int = 0
    last_command: float = 0.0
    counts: dict = field(default_factory=dict)        # interlock → how many times it was seen
    limit_cycle_window: float | None = None    # s of the limit_cycle window (None: no check)
    limit_cycle_fraction: float = 0.5          # of the window's ticks on the clamp that trips it
    clamped_now: bool = False                  # this tick's command was clamped (limit_command)
    clamped_in_window: int = 0                 # clamped ticks among the window's last ones
    limit_cycling: bool = False                # limit_command_window's last check tripped

    def __post_init__(self) -> None:
        # limit_cycle in O(1) a tick: a ring of the window's clamped flags and their running count.
        if self.limit_cycle_window is None:
            self._ring, self.limit_cycle_ticks = bytearray(), 0
            return
        if not (math.isfinite(self.limit_cycle_window) and self.limit_cycle_window > 0
                and 0.0 < self.limit_cycle_fraction <= 1.0):
            raise ValueError(f"limit_cycle window {self.limit_cycle_window!r} s must be > 0 and "
                             f"fraction {self.limit_cycle_fraction!r} within (0, 1]")
        n = max(1, round(self.limit_cycle_window / self.dt))
        self._ring = bytearray(n)
        self._ring_i = 0
        self.limit_cycle_ticks = max(1, math.ceil(self.limit_cycle_fraction * n - 1e-9))

    def check_angle(self, theta: float) -> Interlock | None:
        if not math.isfinite(theta) or not self.sensor_angle[0] <= theta <= self.sensor_angle[1]:
            return _SENSOR_RANGE
        if not self.soft_angle[0] <= theta <= self.soft_angle[1]:
            return _SOFT_LIMIT
        return None

    def check_overrun(self, overrun: bool) -> Interlock | None:
        """``loop_watchdog`` after ``overrun_limit`` consecutive overruns (None: never; the loop
        bounds the time between two commands itself, wiring.loop_watchdog)."""
        self.consecutive_overruns = self.consecutive_overruns + 1 if overrun else 0
        limit = self.overrun_limit
        return _LOOP_WATCHDOG if limit is not None and self.consecutive_overruns >= limit else None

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

    def check_limit_cycle(self) -> Interlock | None:
        """After :meth:`limit_command`, once a tick: ``limit_cycle`` when the command was clamped
        in at least ``limit_cycle_fraction`` of the last ``limit_cycle_window`` s of ticks (the
        ticks before arming count as unclamped). O(1): the ring's oldest flag leaves the count,
        this tick's enters it."""
        ring = self._ring
        if not ring:
            return None
        i = self._ring_i
        c = 1 if self.clamped_now else 0     # a numpy bool when the law's command was a numpy float
        self.clamped_in_window += c - ring[i]
        ring[i] = c
        self._ring_i = i + 1 if i + 1 < len(ring) else 0
        return _LIMIT_CYCLE if self.clamped_in_window >= self.limit_cycle_ticks else None

    def limit_command_window(self, e_a: float) -> float:
        """The loop's tick: :meth:`limit_command`, then :meth:`check_limit_cycle`. Returns the
        limited command; ``limit_cycling`` is then whether the window tripped."""
        e_a = self.limit_command(e_a)
        self.limit_cycling = self.check_limit_cycle() is not None
        return e_a

    def limit_cycle_detail(self) -> str:
        n = len(self._ring)
        return (f"the command sat on the ±{self.v_max:g} V clamp in {self.clamped_in_window} of "
                f"the last {n} ticks ({self.clamped_in_window / n:.0%} of {n * self.dt:g} s; "
                f"limits.limit_cycle_fraction {self.limit_cycle_fraction:g}): a limit cycle")

    def trip_once(self, name: str, t_s: float, detail: str = "") -> bool:
        """Latch the first stopping interlock; later ones are only counted. True if this one
        latched."""
        self.counts[name] = self.counts.get(name, 0) + 1
        if self.trip is None:
            self.trip = Trip(name, t_s, detail)
            return True
        return False
