"""The time-varying part of the optimal terminal controller (Eqs. 33–41), in a stable form.

With τ = t_f − t ≥ 0 and Φ(τ) = exp(Āτ) (which decays, Ā being stable):

    Z_ss:      Ā Z_ss + Z_ss Āᵀ = B R⁻¹ Bᵀ                                   (Eq. 39)
    W⁻¹      = Hy C P⁻¹ Cᵀ Hyᵀ                                               (Eq. 37)
    Z_m(t_f) = −P⁻¹ + P⁻¹ Cᵀ Hyᵀ W Hy C P⁻¹                                  (Eq. 36)
    M(τ)     = Φ Z_ss Φᵀ + Z_m(t_f) − Z_ss
    Z_m⁻¹(t) = Φᵀ M⁻¹ Φ                                                      (Eq. 40)
    S_m(t)   = −M⁻¹ Φ P⁻¹ Cᵀ Hyᵀ W                                           (Eq. 41)
    u        = −R⁻¹ Bᵀ [(P + Z_m⁻¹) x + S_m ψ]                               (Eq. 33)

Here Hy acts on the design output y = C x = (e, ė); the rig file's H acts on e, so Hy = [H, 0]
(positions at t_f constrained, rates free) unless the rates are constrained too.
Nothing here exponentiates −Āτ and no inverse is formed explicitly: P⁻¹ comes from a Cholesky
factorisation, M⁻¹ from an LU solve per time step, Φ(τ_k) from repeated multiplication by
Φ(Δt), which is stable because ‖Φ(Δt)‖ ≤ 1 in the norm that matters.

Z_m(t_f) is singular (rank nx − rank Hy), so M(τ) → Z_m(t_f) is singular at τ = 0 and the gains
grow without bound as t → t_f. The schedule therefore ends at τ = ``freeze`` > 0: the gains are
frozen at their value there and held until t_f; after t_f only the constant gains act
(regulation about the target). ``freeze`` is the rig file's ``controller.terminal_freeze``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla


@dataclass(frozen=True)
class TerminalTerms:
    """The constant matrices of Eqs. 36–39 for one design."""

    Abar: np.ndarray
    Z_ss: np.ndarray
    Z_f: np.ndarray          # Z_m(t_f)
    F: np.ndarray            # P⁻¹ Cᵀ Hyᵀ W, so that S_m = −M⁻¹ Φ F
    W: np.ndarray


def terminal_terms(A: np.ndarray, B: np.ndarray, R: np.ndarray, P: np.ndarray, C: np.ndarray,
                   Hy: np.ndarray) -> TerminalTerms:
    BRB = B @ np.linalg.solve(R, B.T)
    Abar = A - BRB @ P
    Z_ss = sla.solve_continuous_lyapunov(Abar, BRB)
    Z_ss = 0.5 * (Z_ss + Z_ss.T)
    cho = sla.cho_factor(P)
    G = Hy @ C                                     # constrained outputs as rows on x
    PinvGt = sla.cho_solve(cho, G.T)               # P⁻¹ Gᵀ
    Winv = G @ PinvGt
    W = sla.solve(0.5 * (Winv + Winv.T), np.eye(len(Winv)), assume_a="pos")
    F = PinvGt @ W
    Pinv = sla.cho_solve(cho, np.eye(len(P)))
    Z_f = -Pinv + PinvGt @ W @ PinvGt.T
    Z_f = 0.5 * (Z_f + Z_f.T)
    return TerminalTerms(Abar=Abar, Z_ss=Z_ss, Z_f=Z_f, F=F, W=W)


@dataclass(frozen=True)
class GainSchedule:
    """Time-varying gains on a uniform grid t_k = t0 + k·dt, k = 0..N−1 (t_N−1 = t_f − freeze).

    ``Kx[k]`` is R⁻¹Bᵀ Z_m⁻¹(t_k) (state gain, u = −(K_ss + Kx) x − Ks ψ), ``Ks[k]`` is
    R⁻¹Bᵀ S_m(t_k). ``g[k]`` and ``gs[k]`` are the same in output form (Eq. 43):
    u = (g_ss + g[k])·y + gs[k]·ψ with y = (e, ė).
    """

    t0: float
    dt: float
    t_f: float
    freeze: float
    Kx: np.ndarray           # (N, nu, nx)
    Ks: np.ndarray           # (N, nu, nψ)
    g: np.ndarray            # (N, nu, ny)
    gs: np.ndarray           # (N, nu, nψ)

    @property
    def t(self) -> np.ndarray:
        return self.t0 + self.dt * np.arange(len(self.Kx))

    def index(self, t: float) -> int | None:
        """The grid index in force at time t, or None once t ≥ t_f (constant gains only)."""
        if t >= self.t_f:
            return None
        k = int(np.floor((t - self.t0) / self.dt + 1e-9))
        return min(max(k, 0), len(self.Kx) - 1)


def schedule(terms: TerminalTerms, B: np.ndarray, R: np.ndarray, C: np.ndarray, *, t0: float, t_f: float,
             dt: float, freeze: float) -> GainSchedule:
    """Z_m⁻¹(t) and S_m(t) (Eqs. 40–41) as gains on the grid from t0 to t_f − freeze."""
    if not t_f - freeze > t0:
        raise ValueError(f"terminal time {t_f} s minus freeze {freeze} s must be after t0 = {t0} s")
    n_steps = int(np.floor((t_f - freeze - t0) / dt + 1e-9)) + 1
    taus = t_f - (t0 + dt * np.arange(n_steps))          # decreasing τ; we march from the end
    nx, nu = B.shape
    RinvBt = np.linalg.solve(R, B.T)                      # (nu, nx)
    # March τ upward from the freeze point: Φ(τ_freeze + jΔt) = Φ(τ_freeze) Φ(Δt)^j, both exponentials
    # of +Āτ; the products are sequential, everything after them is batched over the grid.
    order = np.argsort(taus)
    Phis = np.empty((n_steps, nx, nx))
    Phi = sla.expm(terms.Abar * taus[order[0]])
    Phi_step = sla.expm(terms.Abar * dt)                  # grid spacing is exactly dt
    for j in range(n_steps):
        if j:
            Phi = Phi @ Phi_step
        Phis[j] = Phi
    Phis = Phis[np.argsort(order)]                        # back to time order (τ decreasing)
    M = Phis @ terms.Z_ss @ Phis.transpose(0, 2, 1) + (terms.Z_f - terms.Z_ss)
    M = 0.5 * (M + M.transpose(0, 2, 1))
    X = np.linalg.solve(M, np.concatenate([Phis, Phis @ terms.F], axis=2))   # M⁻¹Φ and M⁻¹ΦF
    MinvPhi, MinvPhiF = X[:, :, :nx], X[:, :, nx:]
    Kx = RinvBt @ (Phis.transpose(0, 2, 1) @ MinvPhi)     # R⁻¹Bᵀ Z_m⁻¹
    Ks = -(RinvBt @ MinvPhiF)                             # R⁻¹Bᵀ S_m
    if C.shape[0] == C.shape[1]:
        g = -np.linalg.solve(C.T, Kx.reshape(-1, nx).T).T.reshape(n_steps, nu, -1)
    else:
        g = -(Kx.reshape(-1, nx) @ np.linalg.pinv(C)).reshape(n_steps, nu, -1)
    return GainSchedule(t0=t0, dt=dt, t_f=t_f, freeze=freeze, Kx=Kx, Ks=Ks, g=g, gs=-Ks)
