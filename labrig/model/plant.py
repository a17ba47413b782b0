"""The hub–beam–motor plant in first-order form (Eqs. 8–20) and its measurements (Eqs. 21–26).

Generalised coordinates q = (θ, q_1..q_n) (Eq. 11). With the motor (Eq. 18, L_a/R_a neglected):

    m̂ q̈ + d q̇ + k q = b̂ e_a                                   (Eq. 19)
    m̂ = m + diag(I_m N_g², 0…),  d = diag((k_t k_b/R_a + c_v) N_g², 0…),  b̂ = (N_g k_t/R_a, 0…)
    m = [[I_b, c_iᵀ], [c_j, ρℓ·1]],  c_i = ∫ρ x φ_i dx,  I_b = ρℓ³/3,  k = diag(0, ρℓω_i²)

First-order state x = (q, q̇): A = [[0, I], [−m̂⁻¹k, −m̂⁻¹d]], B = [0; m̂⁻¹b̂] (Eq. 20).
With ``armature_current`` the state gains i_a (Eqs. 14–16 kept whole):
L_a i̇_a = e_a − R_a i_a − k_b N_g θ̇, and the hub sees N_g k_t i_a − c_v N_g² θ̇.

The measurement e = Ĉ q (Eq. 26): e_1 = c_p θ, e_{1+k} = c_s,k h Σ φ_i,xx(x_k) q_i. With rates,
C = blockdiag(Ĉ, Ĉ) maps (q, q̇) to (e, ė).

Optional extra damping on the flexible modes (``modal_damping``: ζ_i) adds 2ζ_iω_iρℓ to d; the
paper has none, the simulated rig uses it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from labrig.config import RigConfig
from labrig.model.beam import CantileverModes


@dataclass(frozen=True)
class Plant:
    """Matrices of one plant model. Input e_a is the armature voltage (V); SI throughout."""

    n_modes: int
    coupled: bool
    armature_current: bool
    M: np.ndarray          # m̂, (n+1)²
    D: np.ndarray          # d
    K: np.ndarray          # k
    b: np.ndarray          # b̂ (torque per armature volt in the first row)
    A: np.ndarray          # first-order state matrix
    B: np.ndarray          # (nx, 1)
    C_hat: np.ndarray      # Ĉ: (1+gauges) × (n+1)
    C: np.ndarray          # blockdiag(Ĉ, Ĉ), padded with a zero column for i_a
    omega: np.ndarray      # cantilever frequencies ω_i, rad/s
    modes: CantileverModes
    rho: float
    h: float

    @property
    def nq(self) -> int:
        return self.n_modes + 1

    @property
    def nx(self) -> int:
        return self.A.shape[0]

    @property
    def state_names(self) -> list[str]:
        q = ["theta"] + [f"q{i + 1}" for i in range(self.n_modes)]
        names = q + [f"d{s}" for s in q]
        return names + (["i_a"] if self.armature_current else [])

    def deflection(self, x: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Bending deflection y(x) = Σ q_i φ_i(x) (Eq. 6), m, for modal coordinates q, (n,) or
        (k, n)."""
        return np.asarray(q) @ self.modes.phi(x).T

    def strain(self, x: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Surface strain ε = h Σ φ_i,xx(x) q_i (Eq. 23)."""
        return self.h * (np.asarray(q) @ self.modes.ddphi(x).T)


def mass_matrix(modes: CantileverModes, rho: float, coupled: bool) -> np.ndarray:
    """m of Eq. 12 (beam only). ``coupled=False`` grounds m[0, 1:] as the paper does for the steel
    beam."""
    n, L = modes.n, modes.length
    m = np.zeros((n + 1, n + 1))
    m[0, 0] = rho * L**3 / 3.0
    c = rho * modes.first_moment()
    m[1:, 0] = c
    if coupled:
        m[0, 1:] = c
    m[1:, 1:] = rho * L * np.eye(n)
    return m


def measurement_matrix(modes: CantileverModes, h: float, c_p: float, c_s, x_gauges) -> np.ndarray:
    """Ĉ of Eq. 26 for any gauge positions x_gauges (m) and per-gauge c_s."""
    x = np.asarray(x_gauges, dtype=float)
    C = np.zeros((1 + len(x), modes.n + 1))
    C[0, 0] = c_p
    C[1:, 1:] = (np.asarray(c_s, dtype=float) * h)[:, None] * modes.ddphi(x)
    return C


def build_plant(cfg: RigConfig, *, n_modes: int | None = None, coupling: str | None = None,
                armature_current: bool | None = None, modal_damping=None) -> Plant:
    """The plant of a rig file; keyword arguments override the rig's ``model`` section."""
    n = int(n_modes if n_modes is not None else cfg.model.n_modes)
    coupled = (coupling or cfg.model.coupling) == "coupled"
    with_current = (cfg.model.armature_current if armature_current is None
                    else bool(armature_current))
    beam, mot, chain = cfg.beam, cfg.motor, cfg.signal_chain
    modes = CantileverModes(beam.length, n)
    omega = modes.frequencies(beam.EI, beam.rho)

    m = mass_matrix(modes, beam.rho, coupled)
    k = np.zeros_like(m)
    k[1:, 1:] = np.diag(beam.rho * beam.length * omega**2)
    Ng2 = mot.N_g**2
    M = m.copy()
    M[0, 0] += mot.I_m * Ng2
    D = np.zeros_like(m)
    if modal_damping is not None:
        zeta = np.broadcast_to(np.asarray(modal_damping, dtype=float), (n,))
        D[1:, 1:] = np.diag(2.0 * zeta * omega * beam.rho * beam.length)
    bvec = np.zeros(n + 1)
    nq = n + 1
    Ch = measurement_matrix(modes, beam.h, chain.c_p, chain.c_s, beam.gauge_x)

    Minv_K = np.linalg.solve(M, k)
    if not with_current:
        D[0, 0] = (mot.k_t * mot.k_b / mot.R_a + mot.c_v) * Ng2
        bvec[0] = mot.N_g * mot.k_t / mot.R_a
        A = np.block([[np.zeros((nq, nq)), np.eye(nq)], [-Minv_K, -np.linalg.solve(M, D)]])
        B = np.concatenate([np.zeros(nq), np.linalg.solve(M, bvec)])[:, None]
        C = sla.block_diag(Ch, Ch)
    else:
        D[0, 0] = mot.c_v * Ng2
        torque = np.zeros(nq)
        torque[0] = mot.N_g * mot.k_t                         # hub torque per amp
        A = np.zeros((2 * nq + 1, 2 * nq + 1))
        A[:nq, nq:2 * nq] = np.eye(nq)
        A[nq:2 * nq, :nq] = -Minv_K
        A[nq:2 * nq, nq:2 * nq] = -np.linalg.solve(M, D)
        A[nq:2 * nq, -1] = np.linalg.solve(M, torque)
        A[-1, nq] = -mot.k_b * mot.N_g / mot.L_a               # back-EMF from the hub rate
        A[-1, -1] = -mot.R_a / mot.L_a
        B = np.zeros((2 * nq + 1, 1))
        B[-1, 0] = 1.0 / mot.L_a
        bvec = torque / mot.R_a                               # static torque per volt (reference)
        C = np.hstack([sla.block_diag(Ch, Ch), np.zeros((2 * Ch.shape[0], 1))])
    return Plant(n_modes=n, coupled=coupled, armature_current=with_current, M=M, D=D, K=k, b=bvec,
                 A=A, B=B, C_hat=Ch, C=C, omega=omega, modes=modes, rho=beam.rho, h=beam.h)
