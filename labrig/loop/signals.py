"""Stop requests: what the loop's signal handlers (and its callers) ask of a running slew.

First SIGINT: a controlled stop — the command ramps to 0 V within ``stop_ramp_s`` and the rig
goes safe (exit 130). A second SIGINT: 0 V at once. SIGTERM, SIGHUP (the terminal or the SSH
session closed) and SIGQUIT (Ctrl-\\): 0 V at once. The handlers only set
``SlewLoop.stop_request``; the armed loop looks at it once a tick, and so does preflight's end.
"""

from __future__ import annotations

import signal
import threading
from typing import Any

from labrig.safety import Interlock
from labrig.strenum import StrEnum

__all__ = ["HARD_STOPS", "SIGNAL_STOPS", "SignalHandlers", "StopRequest", "stop_detail",
           "stop_interlock"]


class StopRequest(StrEnum):
    """The ``request`` of a ``stop`` event: what asked the run to stop."""

    SOFT = "soft"                      # Ctrl-C once: ramp to 0 V
    HARD = "hard"                      # Ctrl-C twice: 0 V at once
    TERM = "term"                      # SIGTERM
    HUP = "hup"                        # SIGHUP
    QUIT = "quit"                      # SIGQUIT
    # What ends a controlled stop's ramp early, besides a hard stop (recorded the same way).
    FAULT = "fault"                    # the ramp met a DAQ fault: 0 V at once
    LOOP_WATCHDOG = "loop_watchdog"    # the ramp's command went unrefreshed too long


# The signals that end the process, besides SIGINT, and the stop request each makes.
SIGNAL_STOPS: dict[int, StopRequest] = {
    signal.SIGTERM: StopRequest.TERM,
    **({signal.SIGHUP: StopRequest.HUP} if hasattr(signal, "SIGHUP") else {}),
    **({signal.SIGQUIT: StopRequest.QUIT} if hasattr(signal, "SIGQUIT") else {}),
}
HARD_STOPS = (StopRequest.HARD, StopRequest.TERM, StopRequest.HUP, StopRequest.QUIT)

_DETAILS = {StopRequest.SOFT: "Ctrl-C: the command ramps to 0 V",
            StopRequest.HARD: "a second Ctrl-C: 0 V at once",
            StopRequest.TERM: "SIGTERM: 0 V at once",
            StopRequest.HUP: "SIGHUP (the terminal closed): 0 V at once",
            StopRequest.QUIT: "SIGQUIT (Ctrl-\\): 0 V at once"}


def stop_detail(request: str | None, before_arming: bool = False) -> str:
    """The stop's words, for its interlock and ``stop`` events."""
    detail = _DETAILS.get(request or "", f"{request} stop")
    return f"{detail} (before arming)" if before_arming else detail


def stop_interlock(request: str | None) -> Interlock:
    """The interlock a stop request trips: ``interrupted`` for Ctrl-C, else ``terminated``."""
    if request in (StopRequest.SOFT, StopRequest.HARD):
        return Interlock.INTERRUPTED
    return Interlock.TERMINATED


class SignalHandlers:
    """SlewLoop's signal handlers (a mixin): they set ``stop_request``, nothing else."""

    stop_request: str | None
    _sigints: int

    def _on_sigint(self, signum: int, frame: Any) -> None:
        self._sigints += 1
        self.stop_request = StopRequest.SOFT if self._sigints == 1 else StopRequest.HARD

    def _on_sigterm(self, signum: int, frame: Any) -> None:
        self.stop_request = SIGNAL_STOPS.get(signum, StopRequest.TERM)

    def _install_signals(self, install: bool) -> dict | None:
        """The handlers, installed if asked and on the main thread; returns what they replaced."""
        if not install or threading.current_thread() is not threading.main_thread():
            return None
        saved = {signal.SIGINT: signal.signal(signal.SIGINT, self._on_sigint)}
        for sig in SIGNAL_STOPS:
            saved[sig] = signal.signal(sig, self._on_sigterm)
        return saved

    @staticmethod
    def _restore_signals(saved: dict | None) -> None:
        if saved is not None:
            for sig, handler in saved.items():
                signal.signal(sig, handler)
