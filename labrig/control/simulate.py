"""Closed-loop slews on the linear design model (no rig, no noise): the reference the loop and the
simulated rig are checked against, and the test bed for the terminal law.

The slew is regulation in shifted coordinates (NOTES.md): the reference pot nulls the bridge at the
target, so the state starts at θ = −θ_target with the beam at rest, and ψ = H e(t_f) = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from labrig.control.design import Design
from labrig.control.phases import Phase


@dataclass(frozen=True)
class LinearRun:
    t: np.ndarray          # (N+1,)
    x: np.ndarray          # (N+1, nx), shifted coordinates
    u: np.ndarray          # (N,), controller output (MU), held over each step
    e: np.ndarray          # (N+1, ne) measurement e = Ĉ q

    def e_at(self, t: float) -> np.ndarray:
        return self.e[int(round((t - self.t[0]) / (self.t[1] - self.t[0])))]


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation (one expm of the augmented matrix)."""
    nx, nu = B.shape
    Maug = np.zeros((nx + nu, nx + nu))
    Maug[:nx, :nx] = A
    Maug[:nx, nx:] = B
    E = sla.expm(Maug * dt)
    return E[:nx, :nx], E[:nx, nx:]


def slew_linear(d: Design, *, angle: float | None = None, t_f: float | None = None,
                duration: float | None = None, dt: float = 1e-3, time_varying: bool = True,
                state_feedback: bool = True, absolute: bool = False) -> LinearRun:
    """Slew the linear model by ``angle`` (rad): the constant law, plus Eqs. 40–41 if time_varying.

    state_feedback=True uses u = −(K + Kx(t)) x (the law of Eq. 33); False uses the retained output
    gains of the loop (u = g_retained·y + g(t)·y), which is what the rig runs.
    absolute=True poses the same slew without the shifted null: x(0) = 0 and ψ = H e_target ≠ 0,
    which exercises the terminal term S_m ψ (the cost then also weighs the distance from θ = 0).
    """
    cfg = d.cfg.controller
    angle = cfg.slew_angle if angle is None else angle
    t_f = cfg.slew_time if t_f is None else t_f
    duration = t_f if duration is None else duration
    n = int(round(duration / dt))
    Ad, Bd = zoh(d.A, d.B, dt)
    sched = d.gain_schedule(dt=dt, t_f=t_f) if time_varying else None
    nx = d.A.shape[0]
    x = np.zeros((n + 1, nx))
    H = np.asarray(d.cfg.H_matrix)
    e_target = np.zeros(H.shape[1])
    e_target[0] = d.plant.C_hat[0, 0] * angle
    psi = H @ e_target if absolute else np.zeros(H.shape[0])
    if not absolute:
        x[0, 0] = -angle
    u = np.zeros(n)
    g_const = d.g_retained
    mu = None
    for k in range(n):
        t = k * dt
        phase, j = sched.phase(t) if sched is not None else (Phase.CONST, -1)
        if phase == Phase.FF and mu is None:
            mu = sched.mu_x @ x[k] + sched.mu_psi @ psi    # freeze the terminal multiplier
        if state_feedback or phase == Phase.FF:
            u[k] = -d.K[0] @ x[k]
            if phase == Phase.TV:
                u[k] -= sched.Kx[j, 0] @ x[k] + sched.Ks[j, 0] @ psi
            elif phase == Phase.FF:
                u[k] -= sched.Lff[j, 0] @ mu
        else:
            y = d.C @ x[k]
            u[k] = (g_const + (sched.g[j, 0] if phase == Phase.TV else 0.0)) @ y
            if phase == Phase.TV:
                u[k] += sched.gs[j, 0] @ psi
        x[k + 1] = Ad @ x[k] + Bd[:, 0] * u[k]
    nq = d.plant.nq
    e = x[:, :nq] @ d.plant.C_hat.T
    return LinearRun(t=dt * np.arange(n + 1), x=x, u=u, e=e)
