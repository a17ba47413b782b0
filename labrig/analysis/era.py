"""Modal identification of a recorded free response: the eigensystem realization algorithm.

The paper identifies the closed-loop modes of each experiment with ERA (Juang & Pappa 1985, its
Refs. 20–21) and compares them with the predicted eigenvalues (Tables 4–5). This module does the
same for a labrig run: the response after the slew (no reference change, so a free decay of the
closed loop) is treated as the impulse response y_k = C Aᵏ x₀ of a discrete system.

* Decimation. The modes of interest lie below 15 Hz while the loop samples at 1 kHz; a Hankel
  matrix at 1 kHz would need thousands of rows to span one 0.3 Hz period. The data are averaged
  over blocks (a boxcar low-pass) down to ``rate_hz`` (50 Hz by default, the paper's own filter).
* Scaling. Angle (rad) and strains (strain) differ by orders of magnitude: each channel is
  scaled to unit RMS so the singular values weigh them alike.
* Realization. H₀ = [y_{i+j}], H₁ = [y_{i+j+1}] (block rows i < r, columns j < s);
  H₀ = U Σ Vᵀ truncated to order n; A = Σ^{-½} Uₙᵀ H₁ Vₙ Σ^{-½}; λ = ln z / Δt.
* Selection. A mode is kept if it is oscillatory, below 0.8 × Nyquist, with damping in (−5, 60) %,
  and its modal amplitude coherence (how well its identified time history matches the one the
  realization predicts, Juang & Pappa's MAC) is above ``min_mac``. Modes are ranked by the energy
  they carry in the data.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class IdentifiedMode:
    frequency_hz: float        # |λ|/2π (undamped natural frequency, as the paper's tables)
    damping_percent: float     # −Re λ/|λ| · 100
    energy: float              # share of the data's energy this mode carries (0…1)
    mac: float                 # modal amplitude coherence (0…1)

    def as_dict(self) -> dict:
        return asdict(self)


def decimate(y: np.ndarray, dt: float, rate_hz: float) -> tuple[np.ndarray, float]:
    """Block-average y (samples × channels) from 1/dt down to about rate_hz."""
    k = max(1, int(round(1.0 / (dt * rate_hz))))
    n = (y.shape[0] // k) * k
    return y[:n].reshape(n // k, k, y.shape[1]).mean(axis=1), dt * k


def era(y: np.ndarray, dt: float, *, order: int = 12, rate_hz: float = 50.0,
        rows: int | None = None, min_mac: float = 0.8) -> list[IdentifiedMode]:
    """Identified oscillatory modes of a free response ``y`` (samples × channels, sample step dt).

    ``order`` is the realization order (2 per mode plus room for noise modes). Returns the modes
    sorted by frequency; an empty list when the data are too short or carry no oscillation.
    """
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    y = y - y.mean(axis=0)      # the angle settles on an offset inside the backlash: not a mode
    yd, h = decimate(y, dt, rate_hz)
    rms = np.sqrt(np.mean(yd**2, axis=0))
    keep = rms > 0
    if not np.any(keep):
        return []
    yd = yd[:, keep] / rms[keep]
    N, m = yd.shape
    r = rows if rows is not None else max(order, (N - 1) // 2)
    s = N - 1 - r
    if r < 1 or s < order:
        return []
    # H0[i*m:(i+1)*m, j] = y[i+j], H1 the same shifted by one sample.
    idx = np.arange(r)[:, None] + np.arange(s)[None, :]
    H0 = yd[idx].transpose(0, 2, 1).reshape(r * m, s)
    H1 = yd[idx + 1].transpose(0, 2, 1).reshape(r * m, s)
    U, S, Vt = np.linalg.svd(H0, full_matrices=False)
    n = min(order, int(np.sum(S > S[0] * 1e-12)))
    if n < 2:
        return []
    Un, Vn, sq = U[:, :n], Vt[:n].T, np.sqrt(S[:n])
    A = (Un.T @ H1 @ Vn) / sq[:, None] / sq[None, :]
    Cm = (Un[:m] * sq)                           # output matrix (first block row of Uₙ Σ^½)
    x0 = (sq[:, None] * Vn.T)[:, 0]              # state at k = 0 (first column of Σ^½ Vₙᵀ)
    z, W = np.linalg.eig(A)
    Winv = np.linalg.inv(W)
    q0 = Winv @ x0                               # modal initial amplitudes
    phi = Cm @ W                                 # modal output shapes
    # Modal time histories predicted by the realization vs those the data support (MAC,
    # Juang–Pappa): project the data's controllability rows onto each mode and compare with
    # z^k q0.
    Q = Winv @ (sq[:, None] * Vn.T)              # (n, s): identified modal histories
    k = np.arange(s)
    out = []
    total = float(np.sum(yd**2))
    nyq = 0.5 / h
    for i in range(n):
        if z[i].imag <= 0 or abs(z[i]) == 0:
            continue                             # one of each conjugate pair; skip real poles
        lam = np.log(z[i]) / h
        f = abs(lam) / (2 * np.pi)
        zeta = -lam.real / abs(lam) * 100.0
        if f > 0.8 * nyq or not -5.0 < zeta < 60.0:
            continue
        ideal = q0[i] * z[i] ** k
        qi = Q[i]
        norms = np.linalg.norm(qi) * np.linalg.norm(ideal)
        mac = float(abs(np.vdot(qi, ideal)) / (norms + 1e-300))
        if mac < min_mac:
            continue
        # Energy of the mode's (pair's) contribution to the outputs over the record.
        contrib = 2.0 * np.real(np.outer(phi[:, i] * q0[i], z[i] ** np.arange(N)))
        energy = float(np.sum(contrib**2) / total) if total > 0 else 0.0
        out.append(IdentifiedMode(float(f), float(zeta), energy, mac))
    out.sort(key=lambda md: md.frequency_hz)
    return out


def dominant(modes: list[IdentifiedMode], k: int = 3,
             min_energy: float = 1e-3) -> list[IdentifiedMode]:
    """The ``k`` modes carrying the most energy (at least ``min_energy``), sorted by frequency."""
    top = sorted((md for md in modes if md.energy >= min_energy), key=lambda md: -md.energy)[:k]
    return sorted(top, key=lambda md: md.frequency_hz)
