"""The time-varying part of the optimal terminal controller (Eqs. 33–41), in a stable form.

With τ = t_f − t ≥ 0 and Φ(τ) = exp(Āτ) (which decays, Ā being stable):

    Z_ss:      Ā Z_ss + Z_ss Āᵀ = B R⁻¹ Bᵀ                                   (Eq. 39)
    W⁻¹      = Hy C P⁻¹ Cᵀ Hyᵀ                                               (Eq. 37)
    Z_m(t_f) = −P⁻¹ + P⁻¹ Cᵀ Hyᵀ W Hy C P⁻¹                                  (Eq. 36)
    M(τ)     = Φ Z_ss Φᵀ + Z_m(t_f) − Z_ss
    Z_m⁻¹(t) = Φᵀ M⁻¹ Φ                                                      (Eq. 40)
    S_m(t)   = −Φᵀ M⁻¹ P⁻¹ Cᵀ Hyᵀ W                                          (Eq. 41, corrected)
    u        = −R⁻¹ Bᵀ [(P + Z_m⁻¹) x + S_m ψ]                               (Eq. 33)

Eq. 41 as printed reads −M⁻¹ Φ P⁻¹CᵀHᵀW; solving Eq. 35 with S_m = Z_m⁻¹ Y gives Ẏ = ĀY, hence
S_m = Z_m⁻¹ Φ⁻¹ Z_m(t_f) S_m(t_f) = −Φᵀ M⁻¹ F (F = P⁻¹CᵀHᵀW, Eq. 37). The tests check the corrected
form against a terminal constraint ψ ≠ 0 (docs/reproduction.md).

Here Hy acts on the design output y = C x = (e, ė); the rig file's H acts on e, so Hy = [H, 0]
(positions at t_f constrained, rates free) unless the rates are constrained too.
How it is computed, and why. Since Ā Z_ss + Z_ss Āᵀ = BR⁻¹Bᵀ, the difference Φ Z_ss Φᵀ − Z_ss is
exactly the finite-horizon Gramian G(τ) = ∫₀^τ Φ(s) BR⁻¹Bᵀ Φ(s)ᵀ ds, so M(τ) = G(τ) + Z_m(t_f).
Forming Φ Z_ss Φᵀ − Z_ss literally cancels catastrophically for small τ, where M's small
eigenvalues (~τ³, τ⁵) decide the gains; G(τ) is instead accumulated as a sum of positive terms,
G(τ + Δt) = G(Δt) + Φ(Δt) G(τ) Φ(Δt)ᵀ, with G(Δt) from Van Loan's block exponential over one
short step. Z_m(t_f) is built in factored form −N Nᵀ (N = L⁻ᵀ Q⊥ from the Cholesky factor
P = L Lᵀ and an orthonormal complement of L⁻¹Gᵀ), so its null space is exact. Nothing here
exponentiates −Āτ over the horizon and no inverse is formed explicitly: P⁻¹ enters through
triangular solves, M⁻¹ through one LU solve per time step (batched).

Z_m(t_f) is singular (rank nx − rank Hy), so M(τ) → Z_m(t_f) is singular at τ = 0 and the gains
grow without bound as t → t_f. The schedule therefore ends at τ = ``freeze`` > 0: the gains are
frozen at their value there and held until t_f; after t_f only the constant gains act
(regulation about the target). ``freeze`` is the rig file's ``controller.terminal_freeze``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from labrig.control.phases import Phase


@dataclass(frozen=True)
class TerminalTerms:
    """The constant matrices of Eqs. 36–39 for one design."""

    Abar: np.ndarray
    Z_f: np.ndarray          # Z_m(t_f)
    F: np.ndarray            # P⁻¹ Cᵀ Hyᵀ W, so that S_m = −M⁻¹ Φ F
    W: np.ndarray
    BRB: np.ndarray          # B R⁻¹ Bᵀ


def terminal_terms(A: np.ndarray, B: np.ndarray, R: np.ndarray, P: np.ndarray, C: np.ndarray,
                   Hy: np.ndarray) -> TerminalTerms:
    BRB = B @ np.linalg.solve(R, B.T)
    Abar = A - BRB @ P
    # Z_ss of Eq. 39 is never formed: M(τ) = G(τ) + Z_m(t_f) needs only the Gramian (module
    # docstring).
    Gc = Hy @ C                                    # constrained outputs as rows on x
    L = sla.cholesky(P, lower=True)
    V = sla.solve_triangular(L, Gc.T, lower=True)  # L⁻¹Gᵀ, so that W⁻¹ = Gc P⁻¹ Gcᵀ = VᵀV
    Qfull, _ = np.linalg.qr(V, mode="complete")
    r = np.linalg.matrix_rank(V)
    N = sla.solve_triangular(L, Qfull[:, r:], lower=True, trans="T")   # L⁻ᵀ Q⊥
    Z_f = -N @ N.T                                 # = −P⁻¹ + P⁻¹GᵀWGP⁻¹ (Eq. 36), exactly singular
    W = sla.solve(V.T @ V, np.eye(V.shape[1]), assume_a="pos")
    F = sla.solve_triangular(L, V @ W, lower=True, trans="T")          # P⁻¹ Gᵀ W
    return TerminalTerms(Abar=Abar, Z_f=Z_f, F=F, W=W, BRB=BRB)


def gramian_step(Abar: np.ndarray, BRB: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(Φ(h), G(h)) for a short step h by Van Loan's block exponential."""
    n = Abar.shape[0]
    blk = np.zeros((2 * n, 2 * n))
    blk[:n, :n] = -Abar
    blk[:n, n:] = BRB
    blk[n:, n:] = Abar.T
    E = sla.expm(blk * h)
    Phi = E[n:, n:].T
    G = Phi @ E[:n, n:]
    return Phi, 0.5 * (G + G.T)


@dataclass(frozen=True)
class GainSchedule:
    """The time-varying law on a uniform grid t_k = t0 + k·dt up to t_f, and how it ends.

    The costate of the constrained problem is λ = P_ss x + χ with χ̇ = −Āᵀχ, so
    χ(t) = Φ(τ)ᵀ μ for a constant n-vector μ = χ(t_f), the terminal multiplier. Eqs. 40–41 re-solve
    μ from the current state at every instant: μ(t) = M(τ)⁻¹(Φ(τ) x(t) − F ψ), which is exactly
    u = −R⁻¹Bᵀ[(P_ss + Z_m⁻¹) x + S_m ψ] with Z_m⁻¹ = ΦᵀM⁻¹Φ and S_m = −ΦᵀM⁻¹F.

    How the schedule ends: the gains Z_m⁻¹ grow without bound as τ → 0, beyond anything a sampled
    loop can apply. So at τ = ``freeze`` the multiplier is solved once from the state and held
    (it is constant along the optimal path anyway): for t_f − freeze ≤ t < t_f,
    u = −R⁻¹Bᵀ[P_ss x + Φ(τ)ᵀ μ_frozen], a bounded feedforward on top of the stable constant
    law. For t ≥ t_f only the constant gains act (regulation about the target).

    Arrays, for the N_tv grid points with τ ≥ freeze (phase 1) and the N_ff points after (phase 2):
    ``Kx[k]`` = R⁻¹Bᵀ Z_m⁻¹(t_k) and ``Ks[k]`` = R⁻¹Bᵀ S_m(t_k) so that u = −(K_ss + Kx) x − Ks ψ;
    ``g[k]``/``gs[k]``: the same in output form (Eq. 43), u = (g_ss + g[k])·y + gs[k]·ψ;
    ``mu_x``, ``mu_psi``: μ = mu_x x + mu_psi ψ at the freeze instant;
    ``Lff[k]`` = R⁻¹Bᵀ Φ(τ_k)ᵀ, so that in phase 2 u = −K_ss x − Lff[k] μ.
    """

    t0: float
    dt: float
    t_f: float
    freeze: float
    Kx: np.ndarray           # (N_tv, nu, nx)
    Ks: np.ndarray           # (N_tv, nu, nψ)
    g: np.ndarray            # (N_tv, nu, ny)
    gs: np.ndarray           # (N_tv, nu, nψ)
    mu_x: np.ndarray         # (nx, nx)
    mu_psi: np.ndarray       # (nx, nψ)
    Lff: np.ndarray          # (N_ff, nu, nx)

    @property
    def t(self) -> np.ndarray:
        """Grid times of phase 1."""
        return self.t0 + self.dt * np.arange(len(self.Kx))

    @property
    def t_freeze(self) -> float:
        return self.t0 + self.dt * len(self.Kx)

    def phase(self, t: float) -> tuple[Phase, int]:
        """(TV, k) before the freeze, (FF, k) from it to t_f, (CONST, -1) from t_f on."""
        k = int(np.floor((t - self.t0) / self.dt + 1e-9))
        if t >= self.t_f or k >= len(self.Kx) + len(self.Lff):
            return Phase.CONST, -1
        if k < len(self.Kx):
            return Phase.TV, max(k, 0)
        return Phase.FF, k - len(self.Kx)

    def index(self, t: float) -> int | None:
        """Phase-1 grid index at time t, or None from the freeze on."""
        ph, k = self.phase(t)
        return k if ph == Phase.TV else None


def schedule(terms: TerminalTerms, B: np.ndarray, R: np.ndarray, C: np.ndarray, *, t0: float,
             t_f: float, dt: float, freeze: float) -> GainSchedule:
    """Z_m⁻¹(t), S_m(t) (Eqs. 40–41) on the grid before t_f − freeze, then the held multiplier."""
    if not t_f - freeze > t0:
        raise ValueError(f"terminal time {t_f} s minus freeze {freeze} s must be after t0 = {t0} s")
    n_all = int(np.ceil((t_f - t0) / dt - 1e-9))          # grid points t_k < t_f
    taus = t_f - (t0 + dt * np.arange(n_all))              # decreasing, all > 0
    n_tv = int(np.sum(taus >= freeze - 1e-12))
    nx, nu = B.shape
    RinvBt = np.linalg.solve(R, B.T)                       # (nu, nx)
    # τ = rem + j·dt: start from the smallest τ and march up in exact steps of dt, accumulating
    # Φ(τ) and the Gramian G(τ) (exponentials of +Ā over one step only).
    Phi_dt, G_dt = gramian_step(terms.Abar, terms.BRB, dt)
    Phi, G = gramian_step(terms.Abar, terms.BRB, taus[-1])
    Phis = np.empty((n_all, nx, nx))
    Gs = np.empty((n_all, nx, nx))
    for j in range(n_all):
        if j:
            G = G_dt + Phi_dt @ G @ Phi_dt.T
            Phi = Phi @ Phi_dt
        Phis[n_all - 1 - j], Gs[n_all - 1 - j] = Phi, G
    # Phase 1 and the freeze instant (index n_tv − 1 is the last τ ≥ freeze).
    P1, G1 = Phis[:n_tv], Gs[:n_tv]
    M = G1 + terms.Z_f
    M = 0.5 * (M + M.transpose(0, 2, 1))
    F = np.broadcast_to(terms.F, (n_tv,) + terms.F.shape)
    X = np.linalg.solve(M, np.concatenate([P1, F], axis=2))        # [M⁻¹Φ | M⁻¹F] in one solve
    MinvPhi, MinvF = X[:, :, :nx], X[:, :, nx:]
    PhiT = P1.transpose(0, 2, 1)
    Kx = RinvBt @ (PhiT @ MinvPhi)                         # R⁻¹Bᵀ Z_m⁻¹
    Ks = -(RinvBt @ (PhiT @ MinvF))                        # R⁻¹Bᵀ S_m, S_m = −ΦᵀM⁻¹F
    mu_x, mu_psi = MinvPhi[-1], -MinvF[-1]
    Lff = RinvBt @ Phis[n_tv:].transpose(0, 2, 1)          # R⁻¹Bᵀ Φ(τ)ᵀ after the freeze
    if C.shape[0] == C.shape[1]:
        g = -np.linalg.solve(C.T, Kx.reshape(-1, nx).T).T.reshape(n_tv, nu, -1)
    else:
        g = -(Kx.reshape(-1, nx) @ np.linalg.pinv(C)).reshape(n_tv, nu, -1)
    return GainSchedule(t0=t0, dt=dt, t_f=t_f, freeze=freeze, Kx=Kx, Ks=Ks, g=g, gs=-Ks, mu_x=mu_x,
                        mu_psi=mu_psi, Lff=Lff)
