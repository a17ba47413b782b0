"""Clamped-free cantilever eigenfunctions, normalised so that ∫₀^ℓ ρ φ_i φ_j dx = ρℓ δ_ij (Eq. 12).

φ_i(x) = cosh β_i x − cos β_i x − σ_i (sinh β_i x − sin β_i x),
σ_i = (cosh β_iℓ + cos β_iℓ)/(sinh β_iℓ + sin β_iℓ), cos β_iℓ cosh β_iℓ = −1.

With this form ∫₀^ℓ φ_i² dx = ℓ exactly, so the normalisation to ρℓ holds without a factor.
For large β x the difference cosh − σ sinh cancels catastrophically, so it is evaluated as
((1−σ) e^{z} + (1+σ) e^{−z})/2 with 1 − σ computed without cancellation; that keeps the
functions accurate to ~1e-13 for 30 and more modes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

from labrig.numeric import bisect


@cache
def _roots(n: int) -> tuple[float, ...]:
    # cos b + 1/cosh b = 0 is cos b cosh b = −1 without overflow; root i lies within 0.5 of
    # (2i−1)π/2.
    def f(b: float) -> float:
        return np.cos(b) + 1.0 / np.cosh(b)

    out = []
    for i in range(1, n + 1):
        c = (2 * i - 1) * np.pi / 2
        out.append(bisect(f, c - 0.5 if i > 1 else 1.0, c + 0.5, xtol=1e-16))
    return tuple(out)


def cantilever_roots(n: int) -> np.ndarray:
    """β_iℓ for i = 1..n (1.87510, 4.69409, 7.85476, 10.99554, ...)."""
    if n < 1:
        raise ValueError(f"number of modes must be >= 1, got {n}")
    return np.array(_roots(int(n)))


def _sigma_terms(bl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(1 − σ, 1 + σ) per mode, without cancellation in 1 − σ."""
    den = np.sinh(bl) + np.sin(bl)
    one_minus = (np.sin(bl) - np.cos(bl) - np.exp(-bl)) / den
    return one_minus, 2.0 - one_minus


@dataclass(frozen=True)
class CantileverModes:
    """The first n cantilever modes of a beam of length ``length`` (m)."""

    length: float
    n: int

    @property
    def beta_l(self) -> np.ndarray:
        return cantilever_roots(self.n)

    @property
    def beta(self) -> np.ndarray:
        return self.beta_l / self.length

    def frequencies(self, EI: float, rho: float) -> np.ndarray:
        """ω_i = (β_iℓ)² √(EI/(ρℓ⁴)), rad/s."""
        return self.beta_l**2 * np.sqrt(EI / (rho * self.length**4))

    def _eval(self, x: np.ndarray, deriv: int) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        b = self.beta
        z = np.multiply.outer(x, b)                    # (..., n)
        om, op = _sigma_terms(self.beta_l)
        sigma = 1.0 - om
        # Hyperbolic part h_k = d^k/dz^k [cosh z − σ sinh z];
        # trigonometric part t_k = d^k/dz^k [−cos z + σ sin z].
        e_pos = np.exp(np.minimum(z, 700.0)) * om       # (1−σ) e^{z}, bounded: (1−σ) ~ 2e^{−βℓ}
        e_neg = np.exp(-z) * op
        if deriv % 2 == 0:
            hyp = 0.5 * (e_pos + e_neg)                 # cosh z − σ sinh z
        else:
            hyp = 0.5 * (e_pos - e_neg)                 # sinh z − σ cosh z
        c, s = np.cos(z), np.sin(z)
        trig = {0: -c + sigma * s, 1: s + sigma * c, 2: c - sigma * s, 3: -s - sigma * c}[deriv % 4]
        return (hyp + trig) * b**deriv

    def phi(self, x) -> np.ndarray:
        """φ_i(x), shape (..., n); dimensionless, tip value ±2."""
        return self._eval(x, 0)

    def dphi(self, x) -> np.ndarray:
        """φ_i,x(x), 1/m."""
        return self._eval(x, 1)

    def ddphi(self, x) -> np.ndarray:
        """φ_i,xx(x), 1/m² (curvature per unit modal coordinate, Eq. 23)."""
        return self._eval(x, 2)

    def first_moment(self) -> np.ndarray:
        """∫₀^ℓ x φ_i dx = 2/β_i² (closed form: integrate EI φ'''' = ρω² φ twice by parts with the
        clamped-free boundary conditions, which leaves ℓ·φ'''(0)... reduced to 2/β²), m²."""
        return 2.0 / self.beta**2

    def mean(self) -> np.ndarray:
        """∫₀^ℓ φ_i dx = 2σ_i/β_i (closed form), m."""
        om, _ = _sigma_terms(self.beta_l)
        return 2.0 * (1.0 - om) / self.beta
