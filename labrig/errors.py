"""Exceptions that the CLI turns into exit codes, and the exit codes themselves (`ExitCode`)."""

from __future__ import annotations

import enum
import numbers
import reprlib


class ExitCode(enum.IntEnum):
    """The exit status of every ``labrig`` command; an ``int``: compares and serialises as one."""

    OK = 0
    INTERNAL = 1         # a bug: the traceback is printed
    BAD_INPUT = 2        # usage, configuration, a bad file or environment: one line, no traceback
    INTERLOCK = 3        # the run was stopped by an interlock (and ended safe)
    INTERRUPTED = 130    # a signal ended the run (and it ended safe)


class BadInput(ValueError):
    """A user-facing error in a rig file, calibration file, CLI argument or recording.

    The message is one line naming what, where and the bad value; the CLI prints it and exits 2.
    """

    exit_code = ExitCode.BAD_INPUT


# Bounds of what one error line shows of text that came from outside (a file's path, a key, a
# value): a file can hold a key of a megabyte or a tree of a billion nodes, and the line must stay
# one line.
SOURCE_CHARS, KEY_CHARS, VALUE_CHARS = 160, 100, 80


def clip(text: str, limit: int) -> str:
    """``text`` on one line and at most ``limit`` characters: control characters escaped, the rest
    cut with "…"."""
    if not text.isprintable():
        text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text[:4 * limit])
    return text if len(text) <= limit else text[:limit - 1] + "…"


_SHOW = reprlib.Repr()
_SHOW.maxlevel, _SHOW.maxlist, _SHOW.maxtuple, _SHOW.maxdict, _SHOW.maxset = 3, 8, 8, 6, 6
_SHOW.maxstring, _SHOW.maxother = VALUE_CHARS, VALUE_CHARS


def show(value: object, limit: int = VALUE_CHARS) -> str:
    """A value as an error line shows it: numbers plain (``nan``, ``1e+308``), strings quoted, big
    or deep containers elided — bounded in time and length whatever the value."""
    if (isinstance(value, numbers.Integral) and not isinstance(value, bool)
            and int(value).bit_length() > 256):
        return f"<an integer of {int(value).bit_length()} bits>"    # repr would be slow, or refused
    if isinstance(value, (bool, numbers.Number)) or value is None:
        text = str(value)
    else:
        text = _SHOW.repr(value)
    return clip(text, limit)


class ConfigError(BadInput):
    """A rig, calibration or sweep file that does not validate:
    ``<file>: <key> <problem>, got <value>``.

    The file's path, the key and the value are shown bounded (:func:`show`, :func:`clip`): one line
    whatever the file holds."""

    def __init__(self, source: str, key: str, problem: str, value: object = None, *,
                 show_value: bool = True):
        self.source, self.key, self.problem, self.value = source, key, problem, value
        where, what = clip(str(source), SOURCE_CHARS), clip(str(key), KEY_CHARS)
        msg = f"{where}: {what} {problem}" if key else f"{where}: {problem}"
        if show_value:
            msg += f", got {show(value)}"
        super().__init__(msg)


class RecordingError(BadInput):
    """A recording cannot be written or read; the message is one line naming the file.

    A ValueError (through BadInput, so the CLI prints it and exits 2). Defined here, not in
    labrig.record, so that the loop can catch it without importing the recorder (and pyarrow).
    """
