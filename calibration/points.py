"""Known calibration points and who sets them (the operator on hardware, a fixture in the sim)."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Protocol, TextIO


class Aborted(Exception):
    """The operator aborted the calibration (nothing is written)."""


@dataclass(frozen=True)
class Point:
    """One known point.

    kind: ``rest`` (hub at 0, beam unloaded and at rest) · ``angle`` (hub at ``value`` rad,
    approached from ``direction`` +1 below / −1 above) · ``load`` (hub held, static tip force
    ``value`` N) · ``deflection`` (hub held, tip pushed ``value`` m)
    """

    kind: str
    value: float = 0.0
    direction: int = 0

    def describe(self) -> str:
        if self.kind == "rest":
            return "hub at 0°, beam unloaded and at rest"
        if self.kind == "angle":
            arrow = {1: " approaching from below (increasing)",
                     -1: " approaching from above (decreasing)"}
            return f"hub at {math.degrees(self.value):.3f}°{arrow.get(self.direction, '')}"
        if self.kind == "load":
            return f"hub clamped, tip load {self.value:+.3f} N"
        if self.kind == "deflection":
            return f"hub clamped, tip deflected {self.value * 1000:+.1f} mm"
        return f"{self.kind} {self.value:g}"


class PointSetter(Protocol):
    """Puts the rig at a known point. ``set`` may raise :class:`Aborted`; ``review`` sees the
    averaged volts of the point and returns False to redo it (or raises :class:`Aborted`)."""

    def set(self, point: Point) -> None: ...

    def review(self, point: Point, volts: list[float]) -> bool: ...

    def finish(self) -> None: ...


class OperatorSetter:
    """The hardware setter: the operator sets each point when prompted.

    At each prompt: Enter samples, ``r`` redoes the point (after sampling: discards it), ``q``
    aborts without writing anything.

    ``hold``: called for each prompt, a context manager the prompt waits inside — whatever keeps
    the device safe and its link alive for as long as the person takes (the caller's: this package
    knows no device; ``labrig.commands.calibrate`` passes the rig's ``keep_safe``). None: nothing
    to keep.
    """

    def __init__(self, ask: Callable[[str], str] = input, out: TextIO | None = None,
                 hold: Callable[[], AbstractContextManager] | None = None) -> None:
        self._ask = ask
        self._out = out
        self._hold = hold if hold is not None else contextlib.nullcontext

    def _prompt(self, text: str) -> str:
        try:
            with self._hold():
                answer = self._ask(text)
        except EOFError:
            raise Aborted("input closed") from None
        answer = answer.strip().lower()
        if answer == "q":
            raise Aborted("aborted by the operator")
        return answer

    def set(self, point: Point) -> None:
        while self._prompt(f"set {point.describe()}; Enter samples, q aborts: ") not in ("",):
            pass

    def review(self, point: Point, volts: list[float]) -> bool:
        shown = ", ".join(f"{v:+.4f}" for v in volts)
        return self._prompt(f"  read [{shown}] V; Enter accepts, r redoes, q aborts: ") != "r"

    def finish(self) -> None:
        if self._out is not None:
            print("done: release the clamp and remove any load", file=self._out)
