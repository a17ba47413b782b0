"""Shared by the compiled twins' tests: the extension, or the test skipped (no C compiler here) or
failed (a compiler, yet no build); and a call's outcome, result or exception, to compare."""

from __future__ import annotations

import importlib
import shutil
from collections.abc import Callable
from types import ModuleType
from typing import Any

import pytest


def compiled(module: str) -> ModuleType:
    """The built extension ``module``: skipped without a C compiler, failed with one."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        if not any(shutil.which(c) for c in ("cc", "gcc", "clang")):
            pytest.skip(f"{module} is not built and there is no C compiler: {exc}")
        pytest.fail(f"a C compiler is here but {module} is not built: {exc}")


def outcome(fn: Callable[..., Any], *args: Any, **kw: Any) -> tuple[Any, Any]:
    """("ok", the result) or (the exception's type, its message)."""
    try:
        return ("ok", fn(*args, **kw))
    except Exception as e:  # noqa: BLE001 - the comparison is the point
        return (type(e), str(e))
