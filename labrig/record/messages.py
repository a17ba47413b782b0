"""The parts of a recording's one-line error messages: a path bounded in length, an exception's
first line."""

from __future__ import annotations

import os


def shown_path(path: str | os.PathLike[str], limit: int = 160) -> str:
    """A path for a one-line message: past ``limit`` characters it is cut in the middle."""
    text = os.fspath(path)
    if len(text) <= limit:
        return text
    return f"{text[:limit // 2 - 2]}...{text[-(limit // 2 - 1):]}"


def first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
