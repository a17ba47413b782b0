"""The schedule of the simulated rig's injected faults: which :class:`Fault` acts at a sample.

A :class:`Fault` (its kinds, fields and checks: :mod:`labrig.config.faults`, the rig file's
schema) is a value; the schedule is the sim's state of the faults injected into one run.
"""

from __future__ import annotations

import math

from labrig.config.faults import ONE_SHOT, Fault

__all__ = ["Fault", "FaultSchedule"]


class FaultSchedule:
    """The faults of one sim, with cheap per-sample queries.

    The sim asks once per sample; with no fault due, :meth:`quiet` is one float comparison, which
    keeps the fast path fast. One-shot faults are consumed (``count`` samples) as they fire.
    """

    def __init__(self) -> None:
        self.faults: list[Fault] = []
        self._left: dict[int, int] = {}     # id(fault) → samples still to affect (one-shot kinds)
        self._next_start = math.inf

    def add(self, fault: Fault) -> None:
        self.faults.append(fault)
        if fault.kind in ONE_SHOT:
            self._left[id(fault)] = fault.count
        self._next_start = min(self._next_start, fault.at)

    def clear(self) -> None:
        self.faults.clear()
        self._left.clear()
        self._next_start = math.inf

    def quiet(self, t: float) -> bool:
        """True if no fault can be active at ``t`` (none has started yet)."""
        return t < self._next_start

    def active(self, kind: str, t: float) -> list[Fault]:
        """Lasting faults of ``kind`` active at ``t``."""
        return [f for f in self.faults if f.kind == kind and f.at <= t < f.end]

    def take(self, kind: str, t: float) -> Fault | None:
        """The first due one-shot fault of ``kind`` at ``t``, consuming one of its samples."""
        for f in self.faults:
            if f.kind == kind and f.at <= t and self._left.get(id(f), 0) > 0:
                self._left[id(f)] -= 1
                return f
        return None

    def pending(self, kind: str, t: float) -> Fault | None:
        """Like :meth:`take` but without consuming (to peek at a due drop's count)."""
        for f in self.faults:
            if f.kind == kind and f.at <= t and self._left.get(id(f), 0) > 0:
                return f
        return None

    def consume_all(self, fault: Fault) -> None:
        self._left[id(fault)] = 0
