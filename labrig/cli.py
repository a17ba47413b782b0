"""The ``labrig`` command: the parser assembled from ``labrig.commands``, and every way out of a
command mapped to its exit code (``labrig.errors.ExitCode``): 0 ok · 1 internal error · 2 bad
input · 3 interlock · 130 interrupted.

Operator warnings are ``logging`` records of the ``labrig``, ``drivers`` and ``calibration``
loggers (and of python-can's and canopen's); while a command runs, one handler prints each on stderr
as ``warning: <text>``.
"""

from __future__ import annotations

import argparse
import errno
import logging
import signal
import sys
import threading
from collections.abc import Sequence

from labrig import __version__
from labrig.commands import COMMANDS
from labrig.commands.options import parents
from labrig.errors import BadInput, ExitCode, clip

# The packages whose warnings the operator sees: labrig's own, and the CAN libraries' (python-can,
# canopen), which would otherwise print through logging's bare last-resort handler.
LOGGERS = ("labrig", "drivers", "calibration", "can", "canopen")
# as the line of a missing command names them
_NAMED = "design, slew, calibrate, view, runs, plot, reproduce, emulate, sweep"


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line and exit code 2 (its default is 2 too,
    but it prints the whole usage block first)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise BadInput(f"{self.prog}: {message}")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="labrig",
                description="Control and data acquisition for a flexible-structure slewing rig.")
    p.add_argument("--version", action="version", version=f"labrig {__version__}")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)
    shared = parents()
    for command in COMMANDS:
        command.add_parser(sub, shared)
    return p


class Terminated(KeyboardInterrupt):
    """SIGTERM outside the armed loop (which handles it itself): building, designing, reporting."""


# Besides SIGINT (KeyboardInterrupt): the signals that end the process, each an interruption (exit
# 130, the rig made safe on the way out). SIGHUP: the terminal or the SSH session closed;
# SIGQUIT: Ctrl-\\ (by default a core dump, which would skip the safe stop).
_ENDING_SIGNALS = ("SIGTERM", "SIGHUP", "SIGQUIT")


def _on_sigterm(signum, frame) -> None:
    raise Terminated()


class _Warnings(logging.Handler):
    """A record as one line on the stderr of the moment, ``<level>: <text>`` (``warning: …``);
    a terminal that is gone swallows it, as it does the error line (:func:`_say`)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)

    def filter(self, record: logging.LogRecord) -> bool:
        # canopen's SDO client logs each abort it sends (a timeout, say) at error level; the CAN
        # DAQ raises the same failure as its own one line, which is what the operator reads.
        return not (record.name.startswith("canopen.sdo")
                    and record.getMessage().startswith("Transfer aborted by client"))

    def emit(self, record: logging.LogRecord) -> None:
        try:
            stream = sys.stderr
            stream.write(f"{record.levelname.lower()}: {record.getMessage()}\n")
            stream.flush()
        except (OSError, ValueError):
            pass


def _install_warnings() -> _Warnings | None:
    """The warnings handler on :data:`LOGGERS`, unless one is there already (a command run from
    within a command); None then."""
    if any(isinstance(h, _Warnings) for h in logging.getLogger(LOGGERS[0]).handlers):
        return None
    handler = _Warnings()
    for name in LOGGERS:
        logging.getLogger(name).addHandler(handler)
    return handler


def _remove_warnings(handler: _Warnings | None) -> None:
    if handler is not None:
        for name in LOGGERS:
            logging.getLogger(name).removeHandler(handler)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # SIGTERM, SIGHUP and SIGQUIT are interruptions like Ctrl-C wherever they land (exit 130, the
    # rig made safe on the way out); the loop installs its own while armed and puts these back.
    saved = {}
    if threading.current_thread() is threading.main_thread():
        for name in _ENDING_SIGNALS:
            sig = getattr(signal, name, None)
            if sig is not None:
                saved[sig] = signal.signal(sig, _on_sigterm)
    handler = _install_warnings()
    try:
        return _main(argv)
    finally:
        _remove_warnings(handler)
        for sig, previous in saved.items():
            signal.signal(sig, previous)


def _main(argv: list[str]) -> int:
    try:
        args = _parser().parse_args(argv)
        if not getattr(args, "command", None):
            raise BadInput(f"labrig: a command is required ({_NAMED}); see labrig --help")
        return args.func(args)
    except BadInput as exc:
        _say(f"error: {exc}")
        return exc.exit_code
    except KeyboardInterrupt as exc:
        _say("terminated" if isinstance(exc, Terminated) else "interrupted")
        return ExitCode.INTERRUPTED
    except BrokenPipeError:
        return ExitCode.OK
    except OSError as exc:
        if exc.errno == errno.EIO:       # the terminal is gone (SIGHUP's aftermath): no one to tell
            return ExitCode.INTERRUPTED
        _say(f"internal error: {exc.__class__.__name__}: {clip(str(exc), 300)} (please report it)")
        return ExitCode.INTERNAL
    except Exception as exc:  # an internal error: say what it was, once, without a traceback wall
        _say(f"internal error: {exc.__class__.__name__}: {clip(str(exc), 300)} (please report it)")
        return ExitCode.INTERNAL


def _say(line: str) -> None:
    """The one line of an error or a stop, on stderr; a terminal that is gone swallows it."""
    try:
        print(line, file=sys.stderr)
    except (OSError, ValueError):
        pass


if __name__ == "__main__":
    sys.exit(main())
