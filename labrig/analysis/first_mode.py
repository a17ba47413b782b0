"""The beam's first mode among the modes ERA identified in a run's free decay, as ``labrig runs``
and ``labrig sweep`` report it.

ERA also fits weak slow terms of the hub's settling after t_f (a few per cent of the decay's
energy, tens of per cent "damping") that are no mode of the beam; taken as the lowest frequency,
one of them would stand for the first mode (a 0.095 Hz, 3 % term beside the panel's 0.377 Hz mode
that holds 85 %). So the first mode is the lowest in frequency of the modes that carry at least
``MIN_ENERGY`` of the decay's energy, and the strongest when none does. Plain Python: ``labrig
runs`` reads recordings' meta as found, and imports nothing heavy for it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

MIN_ENERGY = 0.1        # fraction of the free decay's energy (run_modes' "energy")


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def first_mode(identified: Iterable[Any]) -> dict[str, Any] | None:
    """The first mode of ``identified`` (``run_modes``' rows: frequency_hz, damping_percent,
    energy), or None when no row has a finite frequency. Rows recorded before the modes carried
    their energy count as strong (the lowest frequency is then the first mode)."""
    rows = [m for m in identified if isinstance(m, dict) and _finite(m.get("frequency_hz"))]
    if not rows:
        return None

    def energy(m: dict[str, Any]) -> float:
        e = m.get("energy")
        return float(e) if _finite(e) else math.inf

    strong = [m for m in rows if energy(m) >= MIN_ENERGY]
    if strong:
        return min(strong, key=lambda m: m["frequency_hz"])
    return max(rows, key=energy)
