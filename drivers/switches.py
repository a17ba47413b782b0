"""Limit switches: one digital-input bit each, active level, debounce and latch.

The paper's rigs have "two limit switches ... to limit the angle of rotation in each model to
avoid system damage". A switch trips after ``debounce`` consecutive active readings (contact
bounce and a single noisy sample do not stop a run) and then stays tripped — latched — until
:meth:`LimitSwitch.reset`, which refuses while the input is still active: the rig has to be
moved off the switch first.

Wiring note: normally-closed switches read *active low* (the loop is closed, the input high,
until the switch opens it), so a broken wire also trips — the fail-safe choice. The active level
is therefore a required setting, never a silent default.
"""

from __future__ import annotations

from dataclasses import dataclass

import drivers._checks as _checks
from drivers.faults import LimitSwitchTripped
from drivers.sample import Sample


@dataclass(frozen=True, kw_only=True)
class LimitSwitchConfig:
    """name: label ("ccw limit"); bit: digital-input bit; active_high: True if the tripped
    level is high (False for normally-closed, active-low wiring); debounce: consecutive active
    readings that trip it (>= 1)."""

    name: str
    bit: int
    active_high: bool
    debounce: int = 1

    def __post_init__(self) -> None:
        _checks.name("LimitSwitchConfig", "name", self.name)
        owner = f"LimitSwitchConfig {self.name!r}"
        object.__setattr__(self, "bit", _checks.integer(owner, "bit", self.bit, lo=0, hi=63))
        if not isinstance(self.active_high, bool):
            raise ValueError(f"{owner}: active_high must be true or false, "
                             f"got {self.active_high!r}")
        object.__setattr__(self, "debounce",
                           _checks.integer(owner, "debounce", self.debounce, lo=1))

    @property
    def level_text(self) -> str:
        """'high' or 'low': the active (tripped) level."""
        return "high" if self.active_high else "low"


class LimitSwitch:
    """Debounced, latching limit switch fed one digital-input word per sample."""

    def __init__(self, config: LimitSwitchConfig) -> None:
        if not isinstance(config, LimitSwitchConfig):
            raise ValueError(f"LimitSwitch: config must be a LimitSwitchConfig, got {config!r}")
        self.config = config
        self._count = 0
        self._tripped = False
        self._active: bool | None = None  # last raw reading; None before the first
        self._plain = type(self).is_active is LimitSwitch.is_active  # update() may inline it

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def tripped(self) -> bool:
        """True once debounced-active; latched until :meth:`reset`."""
        return self._tripped

    @property
    def active(self) -> bool | None:
        """The last raw (undebounced) reading: True if the input was at its active level."""
        return self._active

    @property
    def count(self) -> int:
        """Consecutive active readings so far (stops counting once tripped)."""
        return self._count

    def is_active(self, di: int) -> bool:
        """Whether the digital-input word ``di`` has this switch at its active level (no state)."""
        if type(di) is not int or di < 0:
            di = _checks.integer(self.name, "digital-input word", di, lo=0)
        cfg = self.config
        high = bool((di >> cfg.bit) & 1)
        return high == cfg.active_high

    def update(self, di: int) -> bool:
        """Feed one digital-input word; returns :attr:`tripped`."""
        if type(di) is int and di >= 0 and self._plain:
            cfg = self.config   # is_active, inlined: this runs twice a tick
            self._active = ((di >> cfg.bit) & 1 == 1) == cfg.active_high
        else:
            self._active = self.is_active(di)
        if self._tripped:
            return True
        self._count = self._count + 1 if self._active else 0
        if self._count >= self.config.debounce:
            self._tripped = True
        return self._tripped

    def update_sample(self, sample: Sample) -> bool:
        """:meth:`update` with ``sample.di``."""
        return self.update(sample.di)

    def check(self, di: int) -> None:
        """:meth:`update`, then raise LimitSwitchTripped if tripped (also while latched)."""
        if self.update(di):
            cfg = self.config
            raise LimitSwitchTripped(
                f"limit switch {cfg.name!r} (DI bit {cfg.bit}): tripped (active "
                f"{cfg.level_text} for {cfg.debounce} sample{'s' if cfg.debounce != 1 else ''})"
                f" — latched until reset", switch=cfg.name, bit=cfg.bit)

    def reset(self, di: int | None = None) -> None:
        """Clear the latch. With ``di``, that reading is taken first. Raises LimitSwitchTripped
        (and stays tripped) while the input is still at its active level."""
        if di is not None:
            self._active = self.is_active(di)
        if self._active:
            cfg = self.config
            raise LimitSwitchTripped(
                f"limit switch {cfg.name!r} (DI bit {cfg.bit}): cannot reset, input still active "
                f"{cfg.level_text} — move the rig off the switch", switch=cfg.name, bit=cfg.bit)
        self._tripped = False
        self._count = 0

