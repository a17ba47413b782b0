"""The loop's lifecycle as named states, with every transition it may take in one table.

In the manner of ros2_control's managed components (unconfigured → inactive → active →
finalized), in the loop's own words:

    IDLE ──open──▶ CONNECTED ──enable──▶ ARMED ──Ctrl-C──▶ STOPPING
      │                │ (stopped before arming)  │              │
      │                └────────────▶ SAFE ◀──────┴──────────────┘
      └──────────────────────────────▶ CLOSED ◀── (from any state)

* IDLE: built; the checks that need no sample, the recording, the collector run (unconfigured).
* CONNECTED: ``Rig.open()`` — 0 V, amplifier disabled, brake; preflight reads here (inactive).
* ARMED: ``Rig.enable()`` — the ticks run (active).
* STOPPING: the controlled stop's ramp to 0 V (the first Ctrl-C).
* SAFE: ``Rig.safe()`` — 0 V, disabled, brake; the recording's last row says so.
* CLOSED: the rig released, the recording closed (finalized). Reached from any state, as
  ros2_control's shutdown is: a refusal, a fault or an error ends the run wherever it is.

The states are bookkeeping: what keeps the rig safe is the ``finally`` of the armed phase and the
rig's own context manager; an illegal transition is a bug in the loop, and raises.
"""

from __future__ import annotations

from labrig.strenum import StrEnum

__all__ = ["TRANSITIONS", "Lifecycle", "LoopState"]


class LoopState(StrEnum):
    IDLE = "idle"
    CONNECTED = "connected"
    ARMED = "armed"
    STOPPING = "stopping"
    SAFE = "safe"
    CLOSED = "closed"


TRANSITIONS: dict[LoopState, frozenset[LoopState]] = {
    LoopState.IDLE: frozenset({LoopState.CONNECTED, LoopState.CLOSED}),
    LoopState.CONNECTED: frozenset({LoopState.ARMED, LoopState.SAFE, LoopState.CLOSED}),
    LoopState.ARMED: frozenset({LoopState.STOPPING, LoopState.SAFE, LoopState.CLOSED}),
    LoopState.STOPPING: frozenset({LoopState.SAFE, LoopState.CLOSED}),
    LoopState.SAFE: frozenset({LoopState.CLOSED}),
    LoopState.CLOSED: frozenset(),
}


class Lifecycle:
    """The current state and the ones it went through (``history``)."""

    __slots__ = ("history", "state")

    def __init__(self) -> None:
        self.state = LoopState.IDLE
        self.history = [LoopState.IDLE]

    def to(self, state: LoopState) -> None:
        """Go to ``state``; RuntimeError if the table does not allow it from the current one."""
        if state not in TRANSITIONS[self.state]:
            raise RuntimeError(f"the loop cannot go from {self.state} to {state}")
        self.state = state
        self.history.append(state)
