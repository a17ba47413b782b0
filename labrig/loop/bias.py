"""Bias removal before arming: the strain gauges' zero offsets measured with the beam at rest.

A strain bridge's amplifier has an offset (volts at zero strain) that drifts; a calibration made
days ago, or none (the rig file's nominal zero), leaves it in every strain the loop feeds back and
in every figure of the run (the residual vibration of an uncalibrated simulated panel was a DC
offset). So, with the beam at rest and the amplifier disabled, the loop's preflight collects
``bias_removal.samples`` samples and for each gauge

* offset: the mean of its converter volts, which becomes the gauge's zero
  (``drivers.sensors.StrainBridge.zeroed``, the same ``channel.offset_v`` a calibration sets);
* noise: σ of its strain over the window;
* drift: the spread (max − min) of the means of ``bias_removal.blocks`` consecutive blocks of the
  window, in strain. It is how a moving beam shows: a mode slower than the window (the panel's
  0.3 Hz) moves the block means, where σ alone would read the swing as a little noise.

On the simulated panel (σ ≈ 1.9 µε per gauge) 500 samples (0.5 s) at rest give a drift of 0.5–1 µε
and offsets to ~0.1 µε; a beam left ringing at ~10 µε or more was refused at every phase of its
first mode tried. The residual vibration of a slew needs far fewer (20 gave it within 20 % of a
calibrated run's): the window's length is set by the at-rest check, not by the offset.

The gauge whose noise or drift exceeds the rig file's bound refuses the run (``BadInput``, one
line naming the gauge and the value). The pot is not re-zeroed: the target is an angle from the
pot's zero, which a beam at rest does not tell. Strain is read with each gauge's c_s (nominal or
calibrated). Nothing here touches the DAQ: the loop hands in the samples it read.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.sample import Sample
from drivers.sensors import StrainBridge
from labrig.errors import BadInput


@dataclass(frozen=True)
class BiasMeasurement:
    """Per gauge: the zero found (converter volts), the one it replaces, the strain that zero
    shift removes from every reading, and the window's noise σ and drift (strain)."""

    names: list[str]
    offsets_v: list[float]
    previous_offsets_v: list[float]
    removed_strain: list[float]
    noise_strain: list[float]
    drift_strain: list[float]
    samples: int

    def as_meta(self) -> dict:
        return {"enabled": True, "samples": self.samples, "gauges": list(self.names),
                "offsets_v": list(self.offsets_v),
                "previous_offsets_v": list(self.previous_offsets_v),
                "removed_strain": list(self.removed_strain),
                "noise_strain": list(self.noise_strain),
                "drift_strain": list(self.drift_strain)}


class BiasWindow:
    """The gauges' converter volts of ``n`` samples at rest, one row per sample (preallocated)."""

    def __init__(self, gauges: list[StrainBridge], n: int, blocks: int = 5) -> None:
        if blocks < 2 or n < 2 * blocks:
            raise ValueError(f"bias removal needs at least 2 blocks of 2 samples, got {n} samples "
                             f"in {blocks}")
        self.gauges = list(gauges)
        self.n, self.blocks = int(n), int(blocks)
        self._idx = [g.channel.index for g in self.gauges]
        self._rows = np.empty((self.n, len(self.gauges)))
        self._count = 0

    @property
    def full(self) -> bool:
        return self._count >= self.n

    def add(self, sample: Sample) -> None:
        """One sample's gauge volts (the oldest is kept: a window of exactly n rows)."""
        if self._count < self.n:
            ai = sample.ai
            self._rows[self._count] = [ai[i] for i in self._idx]
            self._count += 1

    def measure(self) -> BiasMeasurement:
        if not self.full:
            raise ValueError(f"bias window holds {self._count} of {self.n} samples")
        v = self._rows
        scale = np.array([g.c_s_adc for g in self.gauges])      # V per strain at the converter
        # Column by column, as zeroed() takes it: the same means, bit for bit.
        mean = np.array([np.mean(v[:, k]) for k in range(v.shape[1])])
        previous = np.array([g.offset_v for g in self.gauges])
        blocks = np.array([b.mean(axis=0) for b in np.array_split(v, self.blocks)])
        return BiasMeasurement(
            names=[g.name for g in self.gauges], offsets_v=mean.tolist(),
            previous_offsets_v=previous.tolist(),
            removed_strain=((mean - previous) / scale).tolist(),
            noise_strain=(v.std(axis=0, ddof=1) / np.abs(scale)).tolist(),
            drift_strain=((blocks.max(axis=0) - blocks.min(axis=0)) / np.abs(scale)).tolist(),
            samples=self.n)

    def zeroed(self) -> list[StrainBridge]:
        """The gauges with their zeros at the window's means (OpenBridge if a reading sat at a
        rail)."""
        return [g.zeroed(self._rows[:, k]) for k, g in enumerate(self.gauges)]


def remove_bias(rig, window: BiasWindow, bounds, *, source: str, period_s: float,
                note=None) -> BiasMeasurement:
    """Measure the window, check the beam was at rest (``bounds``: the rig file's bias_removal),
    and put the zeros into ``rig.gauges``. ``note(meta)`` is called with the measurement's metadata
    before the check, so a refused run records what refused it."""
    m = window.measure()
    if note is not None:
        note(m.as_meta())
    check_at_rest(m, bounds.max_noise, bounds.max_drift, source=source, period_s=period_s)
    rig.gauges = window.zeroed()
    return m


def check_at_rest(m: BiasMeasurement, max_noise: float, max_drift: float, *, source: str,
                  period_s: float) -> None:
    """Refuse (BadInput, one line) when a gauge's noise or drift says the beam was not at rest."""
    for k, name in enumerate(m.names):
        for what, value, bound, key in (("noise (σ)", m.noise_strain[k], max_noise, "max_noise"),
                                        ("drift", m.drift_strain[k], max_drift, "max_drift")):
            if not value <= bound:           # NaN refuses too
                raise BadInput(f"bias removal: {name} is not at rest: {what} {value * 1e6:.3g} µε "
                               f"over {m.samples * period_s:g} s > bias_removal.{key} "
                               f"{bound * 1e6:g} µε of {source}; "
                               "let the beam settle, or run with --no-bias-removal")
