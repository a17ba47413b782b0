"""Exceptions that the CLI turns into exit codes (DESIGN.md: 0 ok, 1 internal, 2 bad input, 3 interlock, 130)."""

from __future__ import annotations


class BadInput(ValueError):
    """A user-facing error in a rig file, calibration file, CLI argument or recording.

    The message is one line naming what, where and the bad value; the CLI prints it and exits 2.
    """

    exit_code = 2


class ConfigError(BadInput):
    """A rig file that does not validate: ``<file>: <key> <problem>, got <value>``."""

    def __init__(self, source: str, key: str, problem: str, value: object = None, *, show_value: bool = True):
        self.source, self.key, self.problem, self.value = source, key, problem, value
        msg = f"{source}: {key} {problem}" if key else f"{source}: {problem}"
        if show_value:
            msg += f", got {value!r}" if isinstance(value, str) else f", got {value}"
        super().__init__(msg)
