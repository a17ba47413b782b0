"""The live status of a slew on the operator's terminal.

While a slew runs on a terminal (``labrig slew`` without ``--json``, stdout a tty) the operator
sees a clear line when the motor goes live (ARMED) and when it is safe again (SAFE), each
interlock as it happens, and one status line rewritten a few times a second: phase, time, angle
and target, root strain, command, overruns.

The status line is written by its own thread, which only reads what the loop has already put in
its per-tick columns (``SlewLoop._rows``, preallocated: no reallocation while armed) — the armed
loop never waits on the terminal. The event lines are written from the loop's thread when the
event happens: arming, the stop and an interlock are each one short write, outside any tick's
timing (before the first tick, after ``Rig.safe()``).
"""

from __future__ import annotations

import math
import sys
import threading
from typing import Any, TextIO

import numpy as np

from labrig.control.phases import PhaseCode

# What the status line calls each recorded phase (the final 0 V row is never shown: SAFE is).
PHASES = {PhaseCode.CONST: "constant gains", PhaseCode.TV: "time-varying",
          PhaseCode.FF: "terminal (frozen)", PhaseCode.SHAPING: "torque shaping",
          PhaseCode.STOP_RAMP: "stop ramp"}
CLEAR = "\r\x1b[2K"


class StatusLine:
    """Prints a slew's events and a live status line to a terminal (see the module docstring).

    ``attach(loop)`` before ``loop.run()``; ``event(ev)`` is the loop's ``on_event`` hook.
    ``interval``: seconds between two status updates.
    """

    def __init__(self, out: TextIO | None = None, *, interval: float = 0.25) -> None:
        self.out = out if out is not None else sys.stdout
        self.interval = float(interval)
        self.loop: Any = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()          # one writer at a time: loop events, updater
        self._live = False                     # a status line is on the screen (to be cleared)

    def attach(self, loop: Any) -> None:
        self.loop = loop

    # ---- the loop's events --------------------------------------------------------------------

    def event(self, ev: dict) -> None:
        name = ev.get("name")
        if name == "armed":
            target = math.degrees(ev.get("target_rad", math.nan))
            self._line(f"ARMED — motor live, slewing to {target:.3f}°  "
                       "(Ctrl-C stops: ramp to 0 V)")
            self._start()
        elif name == "interlock":
            self._line(f"INTERLOCK {ev.get('interlock')} at t = {ev.get('t_s', 0.0):.3f} s: "
                       f"{ev.get('detail', '')}")
        elif name == "stop":
            self._line(f"stop: {ev.get('detail', '')}")
        elif name == "safe":
            self._halt()
            self._line(f"SAFE — 0 V, amplifier disabled (t = {ev.get('t_s', 0.0):.3f} s)")

    def close(self) -> None:
        """Stop the updater (idempotent); the loop's ``safe`` event normally has."""
        self._halt()

    # ---- the status line ----------------------------------------------------------------------

    def render(self) -> str | None:
        """The status line for the loop's newest tick (None before the first)."""
        loop = self.loop
        rows = loop._rows
        n = len(rows["t_s"])
        if n == 0:
            return None
        i = n - 1
        t = rows["t_s"].values[i]
        theta = rows["angle_rad"].values[i]
        e_a = rows["command_v"].values[i]
        root = rows["strain_0"].values[i] if "strain_0" in rows else math.nan
        law = getattr(loop, "law", None)
        phase = PHASES.get(getattr(law, "phase_code", -1), "?")
        overruns = int(np.count_nonzero(loop.timing["overrun"].values))
        target = math.degrees(loop.opts.target)
        return (f"{phase:17s} t {t:6.2f}/{loop.duration:.2f} s   "
                f"θ {math.degrees(theta):8.3f}° → {target:.3f}°   "
                f"root {root * 1e6:7.1f} µε   e_a {e_a:+6.2f} V   overruns {overruns}")

    def _start(self) -> None:
        if self._thread is None and self.loop is not None:
            self._thread = threading.Thread(target=self._run, name="labrig-status", daemon=True)
            self._thread.start()

    def _halt(self) -> None:
        self._stop.set()
        th, self._thread = self._thread, None
        if th is not None and th is not threading.current_thread():
            th.join(timeout=2.0)
        with self._lock:
            if self._live:
                self._write(CLEAR)
                self._live = False

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            try:
                text = self.render()
            except Exception:                  # a status that cannot be drawn never touches the run
                continue
            if text is None:
                continue
            with self._lock:
                if self._stop.is_set():
                    return
                self._write(CLEAR + text)
                self._live = True

    def _line(self, text: str) -> None:
        with self._lock:
            self._write((CLEAR if self._live else "") + text + "\n")
            self._live = False

    def _write(self, text: str) -> None:
        try:
            self.out.write(text)
            self.out.flush()
        except (OSError, ValueError):          # a closed terminal: the run goes on, unshown
            pass
