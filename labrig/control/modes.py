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


def nearest_unique(reference_hz: list[float], candidate_hz: list[float], *,
                   max_ratio: float | None = None) -> list[int | None]:
    """For each reference frequency in turn, the index of the candidate nearest in log-frequency
    that no earlier reference took (None when none is left, or none within ``max_ratio``: a
    candidate f matches r only if max(f/r, r/f) < max_ratio). Greedy: the order of
    ``reference_hz`` is the order of choice."""
    left = list(range(len(candidate_hz)))
    lim = None if max_ratio is None else float(np.log(max_ratio))
    out: list[int | None] = []
    for r in reference_hz:
        dist = {j: abs(float(np.log(candidate_hz[j] / r))) for j in left}
        if lim is not None:
            dist = {j: d for j, d in dist.items() if d < lim}
        if not dist:
            out.append(None)
            continue
        best = min(dist, key=dist.__getitem__)
        left.remove(best)
        out.append(best)
    return out


def match_modes(modes: list[Mode], reference_hz: list[float]) -> list[Mode | None]:
    """For each reference frequency, the mode nearest in log-frequency (each mode used once).

    The closed loop can add an oscillatory pair (e.g. the rigid angle with the motor, or a
    torque-shaping pole pair) that has no counterpart in the paper's table; matching by
    frequency lines the flexible modes up with the paper's rows instead of by index.
    """
    picks = nearest_unique(reference_hz, [m.frequency_hz for m in modes])
    return [None if j is None else modes[j] for j in picks]
