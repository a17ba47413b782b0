"""The phases of a slew's command: the law's own (``Phase``) and the codes a recording holds.

``Phase`` is what ``ControlLaw`` is doing in a tick, and what the gain schedule returns
(``GainSchedule.phase``: TV, FF, CONST); a member is its string (``"tv"``…) wherever it is
printed or serialised. ``PhaseCode`` is the integer of the recording's ``phase``
column (int64) and of the status line: the four law phases, plus the loop's own two — the
controlled stop's ramp and the final 0 V row. The values are the recorded ones and never change.
"""

from __future__ import annotations

import enum

from labrig.strenum import StrEnum

__all__ = ["PHASE_CODES", "Phase", "PhaseCode"]


class Phase(StrEnum):
    """What the law of Eq. 43 computes in a tick."""

    CONST = "const"          # the constant gains g_ss (a whole slew without the schedule)
    TV = "tv"                # constant + time-varying gains g(t), before the freeze
    FF = "ff"                # the frozen terminal multiplier's term −R⁻¹BᵀΦᵀμ, freeze to t_f
    SHAPING = "shaping"      # torque shaping: the command is a state, u̇ = a·u + g_y·y


class PhaseCode(enum.IntEnum):
    """The recording's ``phase`` column: one integer per tick row."""

    SAFE = -1                # the final row: 0 V, amplifier disabled (the loop's, not the law's)
    CONST = 0
    TV = 1
    FF = 2
    SHAPING = 3
    STOP_RAMP = 4            # the controlled stop's ramp to 0 V (the loop's, not the law's)


# Phase → the recorded integer, as plain ints: a row holds exactly what it held before the
# enums (an int64 column takes a plain int on its fast path).
PHASE_CODES: dict[str, int] = {p: int(PhaseCode[p.name]) for p in Phase}
