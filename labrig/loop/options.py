"""What a slew is asked to do (``SlewOptions``) and what it returns (``SlewResult``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from labrig.control.law import LawOptions

__all__ = ["SlewOptions", "SlewResult"]


@dataclass
class SlewOptions:
    target: float                          # absolute hub angle, rad (pot zero)
    slew_time: float | None = None         # t_f − t_0, s (default: the rig file's)
    duration: float | None = None          # run time, s (default slew_time + settle)
    settle: float | None = None            # s past t_f (default: controller.settle_time)
    rate_hz: float = 1000.0
    realtime: bool = True
    law: LawOptions = field(default_factory=LawOptions)
    slew_rate: float = 5000.0              # V/s limit on e_a
    # Consecutive overruns that trip loop_watchdog (None: off; the time between commands is
    # bounded regardless, by wiring.loop_watchdog).
    overrun_limit: int | None = None
    spin_s: float | None = None            # real time: spin this last stretch before a deadline
                                           # (None: the whole period)
    read_timeout: float = 0.05             # s; preflight's reads, and virtual time's (armed in
                                           # real time, a read blocks up to wiring.loop_watchdog)
    sample_margin_s: float = 2.5e-4        # real time: deadlines this long after the device's
                                           # sample instants (its frame's transfer), if it has them
    preflight_samples: int = 20
    stop_ramp_s: float = 0.04
    record_root: Path | None = Path("runs")
    record_dir: Path | None = None         # exact directory (overrides record_root)
    calibration: dict | None = None
    calibration_note: str | None = None    # why there is none (where it was looked for): a warning
    bias_removal: bool = True              # measure and remove the gauges' zero offsets at rest
    allow_unstable: bool = False           # arm a law whose predicted closed loop is unstable
    rt_priority: bool = False
    cpu: int | None = None
    stream: Any = None                     # live sink with put_nowait(row) (labrig.live)
    on_tick: Callable[[Any, int], None] | None = None   # test hook, called before each read
    on_event: Callable[[dict], None] | None = None      # told of each event as it happens
    install_signals: bool = True


@dataclass
class SlewResult:
    exit_code: int
    exit_status: str
    summary: dict
    record_dir: Path | None
    interlocks: list[dict]
    warnings: list[str]
