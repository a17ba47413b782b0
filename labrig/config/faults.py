"""The schema of the simulated rig's injected faults: what can go wrong on a real rig, on purpose
and on time.

A :class:`Fault` is a value: the same frozen dataclass is an entry of the rig file's
``sim.faults: [...]`` list (validated by :mod:`labrig.config.schema`) and the argument of
``RigSim.inject(Fault(...))``. Times are *sim time* (s): the clock of ``RigSim.time`` and of
``truth().t``, which starts at 0 when the sim is built (in virtual-time mode it is also
``Sample.t``). A fault takes effect at the first sample instant at or after ``at``.

Kinds and the fields they use::

    stuck        channel [volts]     the analog input holds ``volts`` (default: its last reading)
    open_bridge  channel [volts]     a strain channel's amplifier sits at its rail (+amp_rail)
    noise_burst  sigma [channel]     extra white noise σ V on one channel (default: all)
    limit_trip   switch              a limit switch reads tripped, whatever the angle
    amp_fault    -                   status AMP_FAULT; the amplifier stops driving (armature open)
    drop         count               ``count`` samples are lost: the sequence number jumps
    stale        count               the next ``count`` reads repeat the previous sample
    late         count delay         the next ``count`` samples carry a timestamp ``delay`` s old
    disconnect   -                   read and write fail (OSError → drivers' ``Disconnected``)

``duration`` (s) bounds the lasting kinds (stuck, open_bridge, noise_burst, limit_trip, amp_fault,
disconnect); ``None`` means until ``RigSim.clear_faults()``. The one-shot kinds (drop, stale,
late) are counted in samples instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from labrig.config.schema import spec
from labrig.errors import ConfigError

KINDS = ("stuck", "open_bridge", "noise_burst", "limit_trip", "amp_fault", "drop", "stale", "late",
         "disconnect")
LASTING = frozenset({"stuck", "open_bridge", "noise_burst", "limit_trip", "amp_fault",
                     "disconnect"})
ONE_SHOT = frozenset({"drop", "stale", "late"})

# Which optional fields each kind reads; any other optional field given is a mistake in the file.
_USES = {
    "stuck": {"channel", "volts"},
    "open_bridge": {"channel", "volts"},
    "noise_burst": {"channel", "sigma"},
    "limit_trip": {"switch"},
    "amp_fault": set(),
    "drop": {"count"},
    "stale": {"count"},
    "late": {"count", "delay"},
    "disconnect": set(),
}
_REQUIRED = {"stuck": {"channel"}, "open_bridge": {"channel"}, "noise_burst": {"sigma"},
             "limit_trip": {"switch"}, "late": {"delay"}}


@dataclass(frozen=True, kw_only=True)
class Fault:
    """One injected fault (see the module docstring for the kinds)."""

    kind: str = spec(choices=KINDS, doc="what goes wrong")
    at: float = spec(0.0, check="nonneg", doc="start, s of sim time")
    duration: float | None = spec(None, check="positive", doc="s; None = until clear_faults()")
    channel: int | None = spec(None, check="nonneg", doc="analog-input index (Sample.ai)")
    switch: str | None = spec(None, choices=("low", "high"), doc="limit switch for limit_trip")
    volts: float | None = spec(None, doc="stuck level / open-bridge rail, V at the ADC")
    sigma: float | None = spec(None, check="positive", doc="noise_burst σ, V at the ADC")
    count: int = spec(1, check="positive", doc="drop/stale/late: samples affected")
    delay: float | None = spec(None, check="positive", doc="late: timestamp lag, s")

    def validate(self, src: str, prefix: str) -> None:
        where = prefix or "fault"
        uses = _USES[self.kind]
        for name in ("duration", "channel", "switch", "volts", "sigma", "delay"):
            if getattr(self, name) is not None and name not in uses and not (
                    name == "duration" and self.kind in LASTING):
                raise ConfigError(src, f"{where}.{name}", f"is not used by a {self.kind!r} fault",
                                  getattr(self, name))
        if self.count != 1 and "count" not in uses:
            raise ConfigError(src, f"{where}.count", f"is not used by a {self.kind!r} fault",
                              self.count)
        for name in _REQUIRED.get(self.kind, ()):
            if getattr(self, name) is None:
                raise ConfigError(src, f"{where}.{name}", f"is required for a {self.kind!r} fault",
                                  show_value=False)
        for name in ("at", "duration", "volts", "sigma", "delay"):
            v = getattr(self, name)
            # Programmatic Faults skip the schema's type checks: keep NaN/inf out here too.
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))
                                  or not math.isfinite(v)):
                raise ConfigError(src, f"{where}.{name}", "must be a finite number", v)

    @property
    def end(self) -> float:
        """End of a lasting fault, s of sim time (inf for no duration)."""
        return math.inf if self.duration is None else self.at + self.duration
