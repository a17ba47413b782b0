"""The modal beam filter: gauge strains → modal coordinates → the deflected shape.

The measurement model inverted: the strain rows of Ĉ (Eq. 26, e_k = c_s,k ε_k with
ε = h Σ φ_i,xx(x_k) q_i, Eq. 23) are solved for q_1..q_n by least squares, and the shape is
y(x) = Σ q_i φ_i(x) (Eq. 6), drawn rotated by the measured hub angle θ.
"""

from __future__ import annotations

import numpy as np

from labrig.model.plant import build_plant


class BeamFilter:
    """Strains → modal coordinates → deflected shape (least squares on the strain rows of Ĉ)."""

    def __init__(self, cfg, n_points: int = 41) -> None:
        plant = build_plant(cfg)
        self.c_s = np.asarray(cfg.signal_chain.c_s, dtype=float)
        self.C_strain = plant.C_hat[1:, 1:]                      # e_k = c_s,k ε_k = C_strain q
        self.pinv = np.linalg.pinv(self.C_strain)
        self.length = float(cfg.beam.length)
        self.x = np.linspace(0.0, self.length, n_points)
        self.phi = plant.modes.phi(self.x)                       # (n_points, n)
        self.phi_tip = plant.modes.phi(self.length)              # (n,)

    def modal(self, strains: np.ndarray) -> np.ndarray:
        """q (k, n) from strains (k, n_gauges): the least-squares inverse of Eq. 26."""
        e = np.atleast_2d(strains) * self.c_s
        return e @ self.pinv.T

    def tip(self, q: np.ndarray) -> np.ndarray:
        """The tip deflection y(ℓ) (Eq. 6 at x = ℓ), m."""
        return q @ self.phi_tip

    def shape(self, theta: np.ndarray, q: np.ndarray) -> np.ndarray:
        """(k, n_points, 2): (x, y(x)) rotated by θ."""
        y = q @ self.phi.T                                       # (k, n_points)
        c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
        x = self.x[None, :]
        return np.stack([x * c - y * s, x * s + y * c], axis=-1)
