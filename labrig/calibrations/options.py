"""What a calibration is asked for: the procedures, their points and samples, where it goes."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path


@dataclass
class CalOptions:
    sensors: str = "all"
    points: int | None = None          # angles per sweep
    samples: int | None = None
    method: str = "load"               # "load" | "deflection"
    directory: Path | None = None
    out: Path | None = None
    progress: Callable[[str], None] | None = None
