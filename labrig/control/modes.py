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
    osc = [p for p in lam if p.imag > tol * scale]
    real = sorted(float(p.real) for p in lam if abs(p.imag) <= tol * scale)
    modes = [Mode(abs(p) / (2 * np.pi), -p.real / abs(p) * 100.0) for p in osc]
    modes.sort(key=lambda m: m.frequency_hz)
    return modes, real


# Damping ratio below −ZETA_TOL (and a real pole above ZETA_TOL·max|λ|) is unstable. The tolerance
# is far above the eigensolver's rounding (undamped modes come out at |ζ| ~ 1e-16) and far below any
# physical damping.
ZETA_TOL = 1e-9


def is_unstable(mode: Mode | dict) -> bool:
    """A mode with negative damping (beyond rounding): its free response grows."""
    z = mode["damping_percent"] if isinstance(mode, dict) else mode.damping_percent
    return z < -100.0 * ZETA_TOL


def unstable_poles(A: np.ndarray) -> tuple[list[Mode], list[float]]:
    """The oscillatory modes with negative damping and the real poles in the right half-plane of A
    (each beyond rounding). Both empty: every pole has Re λ ≤ 0 (a rigid-body pole at 0 is
    marginal, not unstable)."""
    modes, real = modal_table(A)
    fastest_mode = max((2 * np.pi * m.frequency_hz for m in modes), default=0.0)
    scale = max(1.0, fastest_mode, max(map(abs, real), default=0.0))
    return [m for m in modes if is_unstable(m)], [r for r in real if r > ZETA_TOL * scale]


def damping_text(percent: float) -> str:
    """A damping in % as the design table prints it (2 decimals), with 2 significant digits when it
    is smaller than that (a slightly negative damping must not read "-0.00")."""
    return f"{percent:.2f}" if abs(percent) >= 0.01 else f"{percent:.2g}"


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
