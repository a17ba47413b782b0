"""The controller design of one rig: P_ss, Ā, the output gains g_ss of Eq. 43, retained-gain closed
loops (Tables 4–5), torque shaping, and the time-varying schedule (Eqs. 27–43).

Units of the design (docs/reproduction.md). The measurement is the paper's e (Eq. 26: c_p in
machine units per rad, c_s in V per strain at the bridge) and ė. The control u is the analog
computer's output in machine units (MU); the armature sees e_a = κ u with κ = 10 V/MU × 2.7
(``SignalChain.command_scale``), so the design plant's input matrix is κB. The gains g_ss are then
in the units of Table 3 (MU of output per unit of e). The weights are Table 2's with an inferred
scale s on Q (``controller.weight_scale``): Q_design = s²·Q, R_design = R.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from labrig.config import RigConfig
from labrig.control.lqr import care, care_residual, output_gain, state_gain
from labrig.control.modes import Mode, modal_table
from labrig.control.terminal import GainSchedule, TerminalTerms, schedule, terminal_terms
from labrig.control.wellposed import WEIGHTS_HINT, DegenerateDesign, check_finite, numerics
from labrig.model.plant import Plant, build_plant
from labrig.numeric import bisect

FEEDBACK_CHOICES = ("angle", "angle+root", "all")


def feedback_mask(feedback: str, n_gauges: int) -> np.ndarray:
    """Which entries of e keep their gain (Tables 4–5): the angle, angle + root strain, or all."""
    if feedback == "angle":
        keep = 1
    elif feedback == "angle+root":
        keep = 2
    elif feedback == "all":
        keep = 1 + n_gauges
    else:
        raise ValueError(f"feedback must be one of {', '.join(FEEDBACK_CHOICES)}, got {feedback!r}")
    mask = np.zeros(1 + n_gauges)
    mask[:keep] = 1.0
    return mask


def output_mask(feedback: str, n_gauges: int, velocity_gains: bool) -> np.ndarray:
    """Which entries of y = (e, ė) keep their gain: the feedback choice on e, and the same on ė
    only when the rate gains are kept."""
    pos = feedback_mask(feedback, n_gauges)
    return np.concatenate([pos, pos if velocity_gains else np.zeros_like(pos)])


@dataclass(frozen=True)
class TorqueShapingDesign:
    """Torque shaping (Fig. 7): the augmented design z = (x, u) with input v = u̇ (Eqs. 27–28
    augmented), cost ∫ yᵀQy + q_u·u² + r_v·u̇² dt.

    r_v is Table 2's R: the paper penalises "the derivative of the torque", so R moves to u̇, and the
    command itself gets the one free weight q_u, the one that places the torque pole: the closed
    loop of the command is u̇ = a·u + g_y·(e, ė) with a = −K_u the torque-shaping constant (Table 3:
    −6.5 1/s) and g_y = −K_x C⁻¹. The rigid angle enters no equation of the plant (A's θ column is
    zero), so the (θ, θ) entry of the CARE gives K_θ = √(Q_θθ/r_v) whatever q_u is: the angle gain
    of g_y is the unshaped design's, −s√(Q₁₁/R) — Fig. 7's "the control gains are the same as those
    used in case 2" — and the DC stiffness is g_y/|a|. (With R on u and the u̇ weight placing the
    pole instead, the angle gain came out √(R/r_v) = 3.3 times case 2's on the panel: the DC
    stiffness halved where the paper's falls 6.5-fold, and the residual vibration did not fall;
    docs/slew.md.)
    """

    r_v: float               # weight on v = u̇ (Table 2's R)
    q_u: float               # weight on u, chosen to place the torque pole
    constant: float          # a = −K_u
    K: np.ndarray            # (1, nx + 1) state gain of the augmented problem
    g_y: np.ndarray          # (ny,) output gains driving u̇
    A: np.ndarray
    B: np.ndarray
    P: np.ndarray

    @property
    def dc_gain(self) -> np.ndarray:
        """The command's static gain on y, g_y/|a| (u = −g_y·y/a at rest): the loop's stiffness."""
        return self.g_y / -self.constant


@dataclass(frozen=True)
class Design:
    """Everything ``labrig design`` reports for one rig and feedback choice."""

    cfg: RigConfig
    plant: Plant
    feedback: str
    velocity_gains: bool
    A: np.ndarray            # plant, input u in MU
    B: np.ndarray
    C: np.ndarray            # blockdiag(Ĉ, Ĉ)
    Q: np.ndarray            # design weight on y = (e, ė): s²·diag(Table 2)
    R: np.ndarray
    P: np.ndarray            # P_ss (Eq. 31)
    K: np.ndarray            # state gain R⁻¹BᵀP_ss
    g_ss: np.ndarray         # output gains on (e, ė), Eq. 43
    mask: np.ndarray         # which entries of (e, ė) are fed back in the loop
    residual: float          # relative CARE residual
    torque: TorqueShapingDesign | None = None
    _terms: list = field(default_factory=list, repr=False, compare=False)

    @property
    def Abar(self) -> np.ndarray:
        """Ā = A − BR⁻¹BᵀP_ss (Eq. 32): the loop closed with the full state gain."""
        return self.A - self.B @ self.K

    @property
    def n_e(self) -> int:
        return self.plant.C_hat.shape[0]

    @property
    def g_retained(self) -> np.ndarray:
        """g_ss with only the fed-back entries kept (the loop's constant law)."""
        return self.g_ss * self.mask

    def closed_loop(self, mask: np.ndarray | None = None) -> np.ndarray:
        """State matrix with only the retained output gains (Tables 4–5 'Analysis')."""
        mask = self.mask if mask is None else mask
        if self.torque is None:
            return closed_loop_matrix(self.A, self.B, self.C, self.g_ss * mask)
        torque = (self.torque.constant, self.torque.g_y * mask)
        return closed_loop_matrix(self.A, self.B, self.C, torque=torque)

    def open_loop_modes(self) -> tuple[list[Mode], list[float]]:
        return modal_table(self.A)

    def closed_loop_modes(self, mask: np.ndarray | None = None) -> tuple[list[Mode], list[float]]:
        return modal_table(self.closed_loop(mask))

    def mask_for(self, feedback: str) -> np.ndarray:
        return output_mask(feedback, self.n_e - 1, self.velocity_gains)

    def terminal(self) -> TerminalTerms:
        if not self._terms:
            H = np.asarray(self.cfg.H_matrix)
            Hy = np.hstack([H, np.zeros((len(H), self.n_e))])
            src = self.cfg.source
            what = "gives no terminal constraint: Eqs. 36-37 fail"
            with numerics(src, "controller.H", what):
                terms = terminal_terms(self.A, self.B, self.R, self.P, self.C, Hy)
            check_finite(src, "controller.H", what, terms.Z_f, terms.F, terms.W)
            self._terms.append(terms)
        return self._terms[0]

    def gain_schedule(self, *, dt: float, t0: float = 0.0, t_f: float | None = None,
                      freeze: float | None = None) -> GainSchedule:
        """Z_m⁻¹ and S_m on a grid of step dt (Eqs. 40–41), ending ``freeze`` before t_f."""
        t_f = t0 + self.cfg.controller.slew_time if t_f is None else t_f
        freeze = self.cfg.controller.terminal_freeze if freeze is None else freeze
        terms = self.terminal()
        # The schedule exponentiates −Ā over one step (Van Loan's block): a pole far faster than
        # 1/dt overflows it. Said with the pole, the step and the keys that set them.
        fastest = float(np.max(np.abs(np.linalg.eigvals(terms.Abar))))
        hint = (f"the closed loop's fastest pole, {fastest:.3g} 1/s, is too fast for steps of "
                f"{dt:g} s (set by the motor constants and controller.Q/R)")
        what = "gives no time-varying schedule: Eqs. 40-41 fail"
        with numerics(self.cfg.source, "controller", what, hint):
            sched = schedule(terms, self.B, self.R, self.C, t0=t0, t_f=t_f, dt=dt, freeze=freeze)
        check_finite(self.cfg.source, "controller", what, sched.Kx, sched.Ks, sched.g, sched.mu_x,
                     sched.mu_psi, sched.Lff, hint=hint)
        return sched


def closed_loop_matrix(A, B, C, g=None,
                       torque: tuple[float, np.ndarray] | None = None) -> np.ndarray:
    """The plant closed with output gains g on y = Cx (u = g·y), or with torque shaping, the command
    a state: u̇ = a·u + g_y·y for torque = (a, g_y) (Eq. 28 augmented; state (x, u))."""
    if torque is None:
        return A + B @ np.asarray(g, dtype=float)[None, :] @ C
    a, gy = torque
    nx = A.shape[0]
    Acl = np.zeros((nx + 1, nx + 1))
    Acl[:nx, :nx] = A
    Acl[:nx, nx:] = B
    Acl[nx, :nx] = np.asarray(gy, dtype=float) @ C
    Acl[nx, nx] = a
    return Acl


def _torque_shaping(A, B, Qx, R, C, constant: float,
                    source: str = "<design>") -> TorqueShapingDesign:
    nx = A.shape[0]
    Az = np.zeros((nx + 1, nx + 1))
    Az[:nx, :nx] = A
    Az[:nx, nx:] = B
    Bz = np.zeros((nx + 1, 1))
    Bz[nx, 0] = 1.0
    rv = np.asarray(R, dtype=float).reshape(1, 1)

    def solve(log_qu: float):
        Qz = np.zeros((nx + 1, nx + 1))
        Qz[:nx, :nx] = Qx
        Qz[nx, nx] = np.exp(log_qu)
        P = care(Az, Bz, Qz, rv)
        return P, state_gain(Bz, rv, P)

    # −K_u falls monotonically as the weight on the command grows (a stiffer command state): solve
    # −K_u(q_u) = constant. Very large or small weights leave the Hamiltonian ill-posed, so bracket
    # on a grid of usable weights first.
    def f(lq: float) -> float:
        return -solve(lq)[1][0, nx] - constant

    grid = []
    for lq in np.arange(-24.0, 24.01, 2.0):
        try:
            grid.append((lq, f(lq)))
        except np.linalg.LinAlgError:
            continue
    pairs = [(a, b) for (a, fa), (b, fb) in zip(grid, grid[1:]) if fa * fb <= 0]
    if not pairs:
        raise DegenerateDesign(source, "controller.torque_shaping.constant",
                               "cannot be placed by a weight on the command on this plant "
                               "(no weight in e^±24 gives that pole)", constant)
    lo, hi = pairs[0]
    log_qu = bisect(f, lo, hi, xtol=1e-10)
    P, K = solve(log_qu)
    g_y = output_gain(K[:, :nx], C)[0]
    return TorqueShapingDesign(r_v=float(rv[0, 0]), q_u=float(np.exp(log_qu)),
                               constant=float(-K[0, nx]), K=K, g_y=g_y, A=Az, B=Bz, P=P)


def design(cfg: RigConfig, *, feedback: str | None = None, torque_shaping: bool = False,
           velocity_gains: bool | None = None, plant: Plant | None = None) -> Design:
    """Design the constant part of Eq. 43 for a rig (and torque shaping if asked)."""
    src = cfg.source
    what = "gives no model: the matrices of Eqs. 8-26 fail"
    hint = "the beam and motor constants are out of proportion"
    with numerics(src, "beam", what, hint):
        plant = plant or build_plant(cfg)
    check_finite(src, "beam", what, plant.A, plant.B, plant.C, hint=hint)
    ctl = cfg.controller
    feedback = feedback or ctl.feedback
    velocity = ctl.velocity_gains if velocity_gains is None else bool(velocity_gains)
    A = plant.A
    B = plant.B * cfg.signal_chain.command_scale
    C = plant.C
    if C.shape[0] == C.shape[1] and np.linalg.cond(plant.C_hat) > 1e12:
        # Eq. 42's g = −K Ĉ⁻¹ needs the gauges to tell the modes apart.
        raise DegenerateDesign(src, "beam.gauges",
                               f"cannot tell the {plant.n_modes} modes apart: Ĉ (Eq. 26) is "
                               f"singular (condition {np.linalg.cond(plant.C_hat):.3g}): "
                               "move a gauge", cfg.beam.gauges)
    Q = np.diag(np.asarray(ctl.Q, dtype=float)) * ctl.weight_scale**2
    R = np.array([[ctl.R]])
    what = "gives no design: the Riccati equation (Eq. 31) fails"
    with numerics(src, "controller", what):
        Qx = C.T @ Q @ C
        P = care(A, B, Qx, R)
        K = state_gain(B, R, P)
        g = output_gain(K, C)[0]
        resid = care_residual(A, B, Qx, R, P)
        closed = np.linalg.eigvals(A - B @ K)
    check_finite(src, "controller", what, P, K, g)
    if not (resid < 1e-3 and np.max(closed.real) < 0):
        # An inaccurate P (residual) or one that does not stabilise is no design: the weights and
        # the plant span more than double precision resolves.
        raise DegenerateDesign(src, "controller",
                               "gives no design: the Riccati equation (Eq. 31) has no accurate "
                               f"stabilising solution (relative residual {resid:.2g}): "
                               f"{WEIGHTS_HINT}", show_value=False)
    ts = None
    if torque_shaping:
        what = "gives no torque-shaping design: its Riccati equation fails"
        with numerics(src, "controller.torque_shaping.constant", what):
            ts = _torque_shaping(A, B, Qx, R, C, ctl.torque_shaping.constant, src)
        check_finite(src, "controller.torque_shaping.constant", what, ts.K, ts.g_y, ts.P)
    d = Design(cfg=cfg, plant=plant, feedback=feedback, velocity_gains=velocity,
               A=A, B=B, C=C, Q=Q, R=R, P=P, K=K, g_ss=g,
               mask=output_mask(feedback, plant.C_hat.shape[0] - 1, velocity),
               residual=resid, torque=ts)
    return d
