"""The fixed-rate controller loop: lifecycle, pacing, interlocks and recording of one slew.

Lifecycle (labrig.loop.lifecycle; every exit after connect passes through *safe*):

    checks → recording → connect (read only) → preflight → arm → run → safe → disconnect

* checks (preflight.check_request): what needs no sample — the target, the gains, a
  calibration, the predicted closed loop's stability; then the recording is opened, a full
  garbage collection run and the collector switched off, all before the rig is opened (from its
  zeroing write on, a device on its own clock trips its watchdog unless the host writes).
* connect: ``Rig.open()`` — outputs 0 V, amplifier disabled, brake engaged.
* preflight (preflight.preflight): samples read while writing 0 V; sensors, limits, bias
  removal, the samples' arrival lag. Any failure refuses to arm (exit 2).
* arm: ``Rig.enable()`` (explicit; recorded as an event).
* run (armed): one tick per sample period — read → engineering units → e → control law
  (labrig.control.law) → supervisor (labrig.safety) → write → record (rows).
* safe (stops): ``Rig.safe()`` (0 V, disabled, brake) in a ``finally``; the recording's last row
  is that 0 V command with the amplifier disabled.

Pacing (clocks, grid). Real time: against the monotonic clock; by default the armed loop never
sleeps, it spins from the end of a tick's work to the next deadline (``spin_s=None``: the whole
period); with ``spin_s`` (``labrig slew --spin MS``) it sleeps until ``spin_s`` before the
deadline, then spins. A device that streams on its own clock paces the loop by its samples; the
simulated rig is stepped in lockstep (one sample per read). Virtual: no waiting at all, as fast
as the loop runs. Real-time priority (SCHED_FIFO) and CPU affinity are tried when asked for and
reported; never required (realtime).

Signals (signals). First SIGINT: controlled stop — the command ramps to 0 V within
``stop_ramp_s`` (40 ms) and the rig goes safe (exit 130). Second SIGINT: 0 V at once. SIGTERM,
SIGHUP, SIGQUIT: 0 V at once (exit 130).

Modules: ``slew`` (SlewLoop: the shared state and the lifecycle's sequence), ``options``
(SlewOptions, SlewResult), ``lifecycle`` (LoopState), ``preflight``, ``armed`` (the ticks),
``stops``, ``grid`` (deadlines on a device's sample grid), ``clocks``, ``rows`` (the recording's
columns and rows), ``summary``, ``signals`` (StopRequest), ``realtime`` (the OS settings).
"""

from labrig.loop.clocks import SPIN_S, TIMER_SLACK_NS, VirtualClock, WallClock
from labrig.loop.lifecycle import TRANSITIONS, Lifecycle, LoopState
from labrig.loop.options import SlewOptions, SlewResult
from labrig.loop.rows import COLUMNS, record_columns
from labrig.loop.signals import HARD_STOPS, SIGNAL_STOPS, StopRequest
from labrig.loop.slew import SlewLoop
from labrig.ostime import RT_PRIORITY, rt_throttle, set_rt_priority, set_timer_slack

__all__ = ["COLUMNS", "HARD_STOPS", "RT_PRIORITY", "SIGNAL_STOPS", "SPIN_S", "TIMER_SLACK_NS",
           "TRANSITIONS", "Lifecycle", "LoopState", "SlewLoop", "SlewOptions", "SlewResult",
           "StopRequest", "VirtualClock", "WallClock", "record_columns", "rt_throttle",
           "set_rt_priority", "set_timer_slack"]
