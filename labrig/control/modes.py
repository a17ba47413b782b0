"""Eigenvalues → modal tables (frequency in Hz, damping in %), as the paper's Tables 4–5."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class Mode:
    frequency_hz: float        # undamped natural frequency |λ|/2π
    damping_percent: float     # ζ = −Re λ / |λ|, in %

    def as_dict(self) -> dict:
        return asdict(self)


def modal_table(A: np.ndarray, *, tol: float = 1e-9) -> tuple[list[Mode], list[float]]:
    """Oscillatory modes (one per complex pair, sorted by frequency) and real poles (1/s) of A.

    A rigid-body integrator gives a pole at 0, listed among the real poles.
    """
    lam = np.linalg.eigvals(np.asarray(A, dtype=float))
    scale = max(1.0, float(np.max(np.abs(lam))))
    osc = [l for l in lam if l.imag > tol * scale]
    real = sorted(float(l.real) for l in lam if abs(l.imag) <= tol * scale)
    modes = [Mode(abs(l) / (2 * np.pi), -l.real / abs(l) * 100.0) for l in osc]
    modes.sort(key=lambda m: m.frequency_hz)
    return modes, real


def match_modes(modes: list[Mode], reference_hz: list[float]) -> list[Mode | None]:
    """For each reference frequency, the mode nearest in log-frequency (each mode used once).

    The closed loop can add an oscillatory pair (e.g. the rigid angle with the motor, or a
    torque-shaping pole pair) that has no counterpart in the paper's table; matching by
    frequency lines the flexible modes up with the paper's rows instead of by index.
    """
    left = list(modes)
    out: list[Mode | None] = []
    for f in reference_hz:
        if not left:
            out.append(None)
            continue
        best = min(left, key=lambda m: abs(np.log(m.frequency_hz / f)))
        left.remove(best)
        out.append(best)
    return out
