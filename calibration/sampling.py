"""Averaging windows over a sample source."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drivers.daq import Sample


@dataclass(frozen=True)
class Window:
    """Mean, σ and count of converter volts per channel over one window."""

    mean: np.ndarray
    sigma: np.ndarray
    n: int

    @property
    def se(self) -> np.ndarray:
        return self.sigma / np.sqrt(self.n)


def window(read: Callable[[], Sample], channels: list[int], n: int, discard: int = 0) -> Window:
    """Read ``discard`` then ``n`` samples; mean and σ of ``channels`` (converter volts)."""
    for _ in range(discard):
        read()
    rows = np.empty((n, len(channels)))
    idx = np.asarray(channels)
    for i in range(n):
        rows[i] = np.asarray(read().ai)[idx]
    sigma = rows.std(axis=0, ddof=1) if n > 1 else np.zeros(len(channels))
    return Window(mean=rows.mean(axis=0), sigma=sigma, n=n)
