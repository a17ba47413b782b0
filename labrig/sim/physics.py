"""The truth model of the simulated rig: the coupled hub–beam–motor mechanics (Eqs. 6–20) with the
effects the paper leaves out, as a family of *piecewise-linear* systems plus one smooth force.

Coordinates. Without backlash q = (θ, q_1..q_n), exactly the paper's (Eq. 11), always *coupled*
(m[0, 1:] = c_i: the decoupling is a design simplification, not physics), with n = ``truth_modes``
(6 by default, more than the 3-mode design model, so spillover is real). With backlash the output
shaft splits in two: q = (θ_m, θ, q_1..q_n), the motor side carrying I_m N_g² (output-shaft units)
and the hub side only the beam (m of Eq. 12); they interact only through tooth contact.

State x = (q, q̇[, i_a]); the simulator works on z = (x, u, 1, f, ġ) where u = e_a (armature volts,
held), 1 carries the constant terms, f is a generalized force held over the step (tip load + air
drag at the step start) and ġ its slope, so that one matrix–vector product ``S @ z`` advances a
step.

Piecewise-linear pieces (:class:`Region`), each exact by matrix exponential:

* the armature: driven by the amplifier (Eq. 18: torque (N_g k_t/R_a) e_a, back-EMF damping
  (k_t k_b/R_a) N_g²; or with ``armature_current`` Eq. 14 kept whole) or open (amplifier disabled,
  faulted, watchdog-tripped, or the motor disconnected: no current, no back-EMF);
* Coulomb friction and the brake on the motor side, exact stick–slip: sliding, a constant torque
  ∓T against the motion; sticking, the motor side is locked (zero velocity and acceleration) and
  the friction torque is the constraint reaction R that holds it, computed exactly; it breaks away
  when |R| would exceed T. A sliding shaft whose speed reaches zero sticks, or reverses at once if
  the load exceeds T (so there is no creep, and no stiffness, as a regularised law would have);
* backlash as an *exact dead-zone switch* (chosen over a stiff spring–damper, whose contact
  frequency with the beam's tiny high-frequency driving-point inertia would force microsecond
  steps): free, the motor side and the hub move independently (|θ_m − θ| < gap/2); engaged, they
  are locked at θ_m − θ = ±gap/2 by a Lagrange multiplier λ (the tooth torque on the hub), and
  the piece is left when λ would pull. Engagement is an impact conserving generalized momentum
  along the contact, with a coefficient of restitution (0: plastic, the default);
* the calibration fixture's clamp holds the hub (its rows of the dynamics are zero).

The one smooth nonlinearity, quadratic air drag −½ρ_air C_d w |v| v with v(x) = xθ̇ + ẏ, is
projected on the hub and the modes by Gauss–Legendre quadrature and enters as the held force f
with an exponential Adams–Bashforth-2 ramp (Cox & Matthews' ETD2): second order, one drag
evaluation per step, and the linear part stays exact. See :mod:`labrig.sim.stepper`.

Transitions are cached per (piece, step level) and shared, process-wide, between pieces and models
whose augmented matrices are byte-identical (so sharing changes no bit). :meth:`TruthModel.warm`
builds every reachable piece (:meth:`TruthModel.regions`) at every level the stepper can take in
it, up front: the DAQ's open() does it, so a sample never waits for a matrix exponential.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import scipy.linalg as sla

from labrig.config.sim import Resolved
from labrig.model.beam import CantileverModes
from labrig.model.plant import mass_matrix
from labrig.sim import kernels

if TYPE_CHECKING:  # annotations only: labrig.config may import labrig.config.sim
    from labrig.config import RigConfig


# Step transitions shared by every model in the process, keyed by the exact input of the matrix
# exponential (the bytes of the augmented matrix, and the step), so sharing cannot change a bit:
# regions with the same dynamics (contact ±1; the brake while stuck), a rig opened again or a second
# sim of the same rig compute none. First in, first out beyond SHARED_STEPS_MAX entries (each one
# nz×nz matrix, ~10 kB for 6 truth modes); a model keeps its own references to what it uses.
_SHARED_STEPS: dict[tuple[bytes, float], np.ndarray] = {}
SHARED_STEPS_MAX = 4096

# Matrix–vector products in the per-sample code use the ndarray.dot method: the very routine np.dot
# calls (the same bits), without np.dot's __array_function__ dispatch (~0.5 µs a call).


def _sign(x: float) -> float:
    """np.sign of one float (−1.0, 0.0 or 1.0)."""
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


class Region(NamedTuple):
    """One piecewise-linear piece of the mechanics (hashable: the key of the transition cache)."""

    driven: bool        # the amplifier drives the armature (else the armature is open)
    brake: bool         # brake engaged
    clamp: bool         # hub held by the fixture
    contact: int        # backlash: 0 free, +1 motor ahead of the hub by gap/2, −1 behind
    slip: int | None    # friction: None no friction torque, 0 stuck, ±1 sliding (sign of θ̇_m)


@dataclass(frozen=True)
class RegionSystem:
    """ż = A x + Bu u + bc + Bf f of one region, and its constraint torques as rows over z."""

    A: np.ndarray           # (nx, nx)
    Bu: np.ndarray          # (nx,)   per armature volt
    bc: np.ndarray          # (nx,)   constant terms (friction while sliding)
    Bf: np.ndarray          # (nx, nq) per unit generalized force
    lam: np.ndarray | None  # (nz,) λ = lam @ z while engaged (torque on the hub, N·m)
    hold: np.ndarray | None  # (nz,) R = hold @ z while stuck (friction torque on the motor side)


@dataclass(frozen=True)
class Truth:
    """What the rig is really doing (test and calibration fixture; not part of the DAQ contract).

    t: sim time, s · theta: hub angle, rad · theta_motor: motor-side angle (= theta without
    backlash) · dtheta, dtheta_motor: their rates, rad/s · q, dq: modal coordinates of the truth
    modes, m and m/s ·
    tip_deflection: y(ℓ), m · strain: surface strain at the gauges · armature_v: e_a applied, V ·
    armature_current: i_a, A (None if not a state) · energy: kinetic + strain energy, J ·
    contact: backlash state (0 free, ±1 engaged) · clamped: hub held by the fixture
    """

    t: float
    theta: float
    theta_motor: float
    dtheta: float
    dtheta_motor: float
    q: np.ndarray
    dq: np.ndarray
    tip_deflection: float
    strain: np.ndarray
    armature_v: float
    armature_current: float | None
    energy: float
    contact: int
    clamped: bool


class TruthModel:
    """Matrices, pieces and exact step transitions of one simulated rig."""

    def __init__(self, cfg: RigConfig, res: Resolved) -> None:
        sim = res.sim
        beam, mot = cfg.beam, cfg.motor
        n = sim.truth_modes
        self.cfg, self.res, self.sim = cfg, res, sim
        self.modes = CantileverModes(beam.length, n)
        self.omega = self.modes.frequencies(beam.EI, beam.rho)
        self.n = n
        self.split = sim.backlash.enabled
        Jm = mot.I_m * mot.N_g**2
        m = mass_matrix(self.modes, beam.rho, coupled=True)
        if self.split:
            nq = n + 2
            self.im, self.ih = 0, 1
            M = np.zeros((nq, nq))
            M[0, 0] = Jm
            M[1:, 1:] = m
        else:
            nq = n + 1
            self.im = self.ih = 0
            M = m.copy()
            M[0, 0] += Jm
        self.nq = nq
        self.iq = slice(nq - n, nq)
        self.has_current = sim.motor.armature_current
        self.nx = 2 * nq + (1 if self.has_current else 0)
        self.icur = 2 * nq if self.has_current else None
        # z = (x, u, 1, f, ġ)
        self.iu = self.nx
        self.ic = self.nx + 1
        self.sf = slice(self.nx + 2, self.nx + 2 + nq)
        self.sg = slice(self.nx + 2 + nq, self.nx + 2 + 2 * nq)
        self.nz = self.nx + 2 + 2 * nq
        self.M = M
        K = np.zeros((nq, nq))
        modal_mass = beam.rho * beam.length
        K[self.iq, self.iq] = np.diag(modal_mass * self.omega**2)
        self.K = K
        D0 = np.zeros((nq, nq))
        zeta = np.asarray(res.modal_damping)
        D0[self.iq, self.iq] = np.diag(2.0 * zeta * self.omega * modal_mass)
        if sim.motor.gear_drag:
            D0[self.im, self.im] += mot.c_v * mot.N_g**2
        self.D0 = D0
        self.back_emf = mot.k_t * mot.k_b / mot.R_a * mot.N_g**2    # N·m·s/rad at the output
        self.volt_torque = mot.N_g * mot.k_t / mot.R_a               # N·m per armature volt
        self.amp_torque = mot.N_g * mot.k_t                          # N·m per armature amp
        self.half_gap = 0.5 * sim.backlash.gap
        self.restitution = sim.backlash.restitution
        fr = sim.friction
        self.coulomb = fr.torque if fr.enabled else 0.0
        self.brake_torque = sim.motor.brake_torque
        self.period = 1.0 / sim.sample_rate
        self.base_level = int(sim.substeps).bit_length() - 1
        self.max_level = self.base_level + sim.event_bisections
        # Measurement geometry (Eqs. 6, 22–23) on the truth modes.
        self.gauge_x = np.asarray(beam.gauge_x, dtype=float)
        self.strain_rows = beam.h * self.modes.ddphi(self.gauge_x)          # (gauges, n)
        self.tip_phi = self.modes.phi(beam.length)                           # (n,)
        self.length = beam.length
        self._drag_setup()
        self._systems: dict[Region, RegionSystem] = {}
        self._steps: dict[tuple[Region, int], np.ndarray] = {}
        self._aug_key: dict[Region, bytes] = {}     # region → bytes of its augmented matrix
        self._impact_setup: dict[bool, tuple[np.ndarray, np.ndarray, float, np.ndarray]] = {}
        self._warm_clamp: set[bool] = set()

    # ---- forces ----------------------------------------------------------------------------

    def _drag_setup(self) -> None:
        d = self.sim.drag
        self.drag = d.enabled
        if not d.enabled:
            self.drag_V = self.drag_P = None
            self._kc = None
            self._cd_kernel = None
            return
        xg, wg = np.polynomial.legendre.leggauss(d.points)
        x = 0.5 * self.length * (xg + 1.0)
        w = 0.5 * self.length * wg
        phi = self.modes.phi(x)                                   # (points, n)
        V = np.zeros((d.points, self.nz))                          # z → local velocity v(x_j)
        V[:, self.nq + self.ih] = x
        V[:, self.nq + self.iq.start:self.nq + self.iq.stop] = phi
        X = np.zeros((d.points, self.nz))                          # z → local displacement u(x_j)
        X[:, self.ih] = x
        X[:, self.iq] = phi
        k = 0.5 * d.rho_air * d.width                              # C_d is applied per point
        P = np.zeros((self.nq, d.points))                          # node → generalized forces
        P[self.ih] = -k * w * x
        P[self.iq] = (-k * w)[None, :] * phi.T
        self.drag_V, self.drag_P = V, P
        self.drag_cd = np.full(d.points, d.Cd)
        self._drag_UV = np.vstack([X, V])                          # one product gives u and v
        self._kc = (None if d.kc_coefficient is None else
                    (d.kc_coefficient, d.width, d.Cd, d.Cd_max, d.kc_min * d.width / (2.0 * np.pi)))
        # Stroke bookkeeping per point (Python floats: see drag_track), from the first sample on.
        self._kc_turn: list[float] | None = None   # displacement at the last reversal
        self._kc_sign = [0.0] * d.points           # direction of the current stroke
        self._kc_amp = [math.inf] * d.points       # amplitude of the last half cycle
        # The compiled bookkeeping (labrig.sim.kernels; None: the loop below), on buffers of its
        # own: the same operations, in the same order.
        self._track = None
        self._cd_kernel = kernels.cd_kernel() if self._kc is not None else None
        step = kernels.step_module()
        if self._kc is not None and step is not None:
            n = d.points
            self._track_amp = np.zeros(n)
            self._track = step.Track(n, self.nz, float(self._kc[4]), self._drag_UV, np.zeros(n),
                                     np.zeros(n), np.zeros(n), self._track_amp)

    def drag_force(self, z: np.ndarray) -> np.ndarray:
        """Generalized air-drag forces (nq,) at state z: ∫ (x | φ_i) · (−½ρC_d w |v| v) dx by
        quadrature."""
        v = self.drag_V.dot(z)
        t = self.drag_cd * v
        t *= np.abs(v)           # in place: the same products as cd * v * |v|, one temporary less
        return self.drag_P.dot(t)

    def drag_track(self, z: np.ndarray) -> None:
        """Update each point's oscillatory-flow C_d from its stroke (once per sample).

        The amplitude is the larger of the last completed half cycle's (half the travel between
        velocity reversals) and the current one's so far, so a long stroke after short ones (a slew
        after a rattle) falls back to the steady C_d as it grows. A reversal counts only after a
        stroke long enough to shed a vortex (KC ≥ kc_min): the ringing of the high modes after a
        tooth impact leaves the flow as it was. Called at sample instants only, so a step and its
        bisections see one C_d (the force stays a function of the state within a sample, as the
        stepper's ETD2 ramp assumes). Runs on the loop's thread: the bookkeeping is a plain loop
        over the points' Python floats (a dozen points: far cheaper than a dozen small array
        operations), and C_d is recomputed, as arrays, only when some amplitude changed."""
        if self._kc is None:
            return
        track = self._track
        if track is not None:
            if track.track(z):
                self._update_cd(self._track_amp)
            return
        uv = self._drag_UV.dot(z).tolist()
        n = len(uv) // 2
        u, v = uv[:n], uv[n:]
        if self._kc_turn is None:                  # the first sample: still air, no stroke yet
            self._kc_turn = u
            self._kc_sign = [_sign(x) for x in v]
            self._kc_amp = [math.inf] * n
            return
        half_min = self._kc[4]
        turn, sign, last = self._kc_turn, self._kc_sign, self._kc_amp
        amp = last.copy()                   # the larger of the last and the current half cycle
        changed = False
        for j in range(n):
            vj = v[j]
            sj = sign[j]
            if sj == 0.0:                   # a point that had not moved yet takes its direction
                sj = sign[j] = _sign(vj)
            h = 0.5 * abs(u[j] - turn[j])
            if vj * sj < 0.0 and h >= half_min:    # a reversal: the half cycle just completed
                amp[j] = last[j] = h
                turn[j] = u[j]
                sign[j] = -sj
                changed = True
            elif h > last[j]:                      # the current stroke outgrew the last one
                amp[j] = h
                changed = True
        if changed:
            self._update_cd(amp)

    def _update_cd(self, amp: list[float] | np.ndarray) -> None:
        """C_d of every point from its stroke amplitude (the Keulegan–Carpenter law, clipped to the
        steady and the maximum C_d). minimum(maximum()) is np.clip's result, without its wrapper.
        Written into drag_cd's own buffer, which the compiled step holds (labrig.sim.kernels)."""
        a, w, cd_lo, cd_hi, _ = self._kc
        cd = self._cd_kernel           # compiled: the same operations (labrig.sim.kernels)
        if cd is not None and cd(amp, self.drag_cd, a, 2.0 * np.pi / w, cd_lo, cd_hi):
            return
        kc = np.maximum(np.array(amp) * (2.0 * np.pi / w), 1e-12)
        np.minimum(np.maximum(a * kc ** (-1.0 / 3.0), cd_lo), cd_hi, out=self.drag_cd)

    def load_vector(self, force: float) -> np.ndarray:
        """Generalized forces of a tip force F (N, in the direction of positive θ and y):
        F·(ℓ, φ_i(ℓ))."""
        f = np.zeros(self.nq)
        f[self.ih] = force * self.length
        f[self.iq] = force * self.tip_phi
        return f

    def friction_torque(self, brake: bool) -> float:
        return self.coulomb + (self.brake_torque if brake else 0.0)

    # ---- the pieces --------------------------------------------------------------------------

    def free_coords(self, clamp: bool, stuck: bool = False) -> np.ndarray:
        """Coordinates that move: all but the hub held by the fixture and a stuck motor side."""
        free = np.ones(self.nq, dtype=bool)
        if clamp:
            free[self.ih] = False
        if stuck:
            free[self.im] = False
        return np.flatnonzero(free)

    def contact_dir(self) -> np.ndarray:
        """Generalized direction of the tooth torque: +1 on the hub, −1 on the motor side."""
        c = np.zeros(self.nq)
        c[self.im], c[self.ih] = -1.0, 1.0
        return c

    def motor_free(self, clamp: bool) -> bool:
        """Whether the motor side can move (not when the clamp holds a shaft without backlash)."""
        return not (clamp and self.im == self.ih)

    def switching(self, r: Region) -> bool:
        """Whether a step in ``r`` can end in another piece (backlash or a friction torque)."""
        return self.split or r.slip is not None

    def base(self, r: Region) -> int:
        """Coarsest step level taken in ``r`` (T/2^base): substeps apply while a nonlinearity is
        on."""
        return self.base_level if (self.drag or self.switching(r)) else 0

    def regions(self, clamp: bool | None = None) -> list[Region]:
        """Every piece the stepper can be in (with the hub clamped as given; None: either way).

        The same enumeration as the stepper's rules: the amplifier can drive only a connected
        motor; a friction piece (stuck or sliding either way) whenever there is a friction torque
        and the motor side is free, else none; backlash contact only with backlash."""
        clamps = (False, True) if clamp is None else (bool(clamp),)
        driven = (False, True) if self.sim.motor.connected else (False,)
        contacts = (0, 1, -1) if self.split else (0,)
        out = []
        for c in clamps:
            for d in driven:
                for b in (True, False):
                    slips = ((0, 1, -1) if self.friction_torque(b) > 0.0 and self.motor_free(c)
                             else (None,))
                    for k in contacts:
                        for sl in slips:
                            out.append(Region(driven=d, brake=b, clamp=c, contact=k, slip=sl))
        return out

    def warm(self, clamp: bool | None = None) -> None:
        """Build, once, every piece's system and its transitions for every step the stepper can
        take in it (levels base..max_level: the period, the substeps and every event bisection), so
        that no matrix exponential is computed while the mechanics run. ``clamp`` as in
        :meth:`regions`."""
        clamps = (False, True) if clamp is None else (bool(clamp),)
        todo = [c for c in clamps if c not in self._warm_clamp]
        if not todo:
            return
        for c in todo:
            for r in self.regions(c):
                self.system(r)
                for level in range(self.base(r), self.max_level + 1):
                    self.step_matrix(r, level)
            self._impact_geometry(c)
            self._warm_clamp.add(c)

    def system(self, r: Region) -> RegionSystem:
        got = self._systems.get(r)
        if got is None:
            got = self._systems[r] = self._build_system(r)
        return got

    def _build_system(self, r: Region) -> RegionSystem:
        nq, nx, im = self.nq, self.nx, self.im
        mot = self.cfg.motor
        D = self.D0.copy()
        bu = np.zeros(nq)
        fc = np.zeros(nq)
        if r.driven and not self.has_current:
            D[im, im] += self.back_emf
            bu[im] = self.volt_torque
        stuck = r.slip == 0
        if r.slip:
            fc[im] -= r.slip * self.friction_torque(r.brake)
        # Generalized force F = Fx x + bu u + fc + f (Eq. 19 moved to the right-hand side).
        Fx = np.zeros((nq, nx))
        Fx[:, :nq] = -self.K
        Fx[:, nq:2 * nq] = -D
        if self.has_current:
            Fx[im, self.icur] = self.amp_torque
        f = self.free_coords(r.clamp, stuck)
        Minv = np.linalg.inv(self.M[np.ix_(f, f)])
        G = Minv
        ell = None
        c = self.contact_dir()
        if r.contact != 0 and np.any(c[f]):
            # Locked teeth: M q̈ = F + c λ with cᵀq̈ = 0 ⇒ λ = −cᵀM⁻¹F / cᵀM⁻¹c, q̈ = (M⁻¹ − w wᵀ/s) F.
            cf = c[f]
            w = Minv @ cf
            s = float(cf @ w)
            G = Minv - np.outer(w, w) / s
            ell = -w / s
        A = np.zeros((nx, nx))
        A[f, nq + f] = 1.0
        A[nq + f, :] = G @ Fx[f, :]
        Bu = np.zeros(nx)
        Bu[nq + f] = G @ bu[f]
        bc = np.zeros(nx)
        bc[nq + f] = G @ fc[f]
        Bf = np.zeros((nx, nq))
        Bf[np.ix_(nq + f, f)] = G
        if self.has_current and r.driven:
            ic = self.icur
            A[ic, ic] = -mot.R_a / mot.L_a
            A[ic, nq + im] = -mot.k_b * mot.N_g / mot.L_a
            Bu[ic] = 1.0 / mot.L_a
        # F as rows over z = (x, u, 1, f, ġ), for the multipliers below.
        Fz = np.zeros((nq, self.nz))
        Fz[:, :nx] = Fx
        Fz[:, self.iu] = bu
        Fz[:, self.ic] = fc
        Fz[:, self.sf] = np.eye(nq)
        lam = None
        if r.contact != 0:
            lam = np.zeros(self.nz) if ell is None else ell @ Fz[f, :]
        hold = None
        if stuck:
            # Row im of M q̈ = F + cλ + e_im R with q̈_im = 0: R = M[im,f] q̈_f − F_im − c_im λ.
            lam_z = np.zeros(self.nz) if ell is None or r.contact == 0 else ell @ Fz[f, :]
            hold = self.M[im, f] @ (G @ Fz[f, :]) - Fz[im] - c[im] * lam_z
        return RegionSystem(A=A, Bu=Bu, bc=bc, Bf=Bf, lam=lam, hold=hold)

    def step_matrix(self, r: Region, level: int) -> np.ndarray:
        """S with z(t+h) = S z(t) for h = T/2^level: exact for the region's linear dynamics with u
        and the constant terms held and the force f + s·ġ ramping (one expm of the augmented
        system)."""
        key = (r, level)
        S = self._steps.get(key)
        if S is None:
            ak = self._aug_key.get(r)
            if ak is None:
                ak = self._aug_key[r] = self._augmented(r).tobytes()
            h = self.period / 2**level
            shared = (ak, h)
            S = _SHARED_STEPS.get(shared)
            if S is None:
                S = self._build_step(r, h)
                S.flags.writeable = False          # shared: between regions, models, the fast path
                while len(_SHARED_STEPS) >= SHARED_STEPS_MAX:
                    _SHARED_STEPS.pop(next(iter(_SHARED_STEPS)), None)
                _SHARED_STEPS[shared] = S
            self._steps[key] = S
        return S

    def _augmented(self, r: Region) -> np.ndarray:
        """Z of the augmented system (x, u, 1, f, w, ġ): ẋ = Ax + Bu u + bc + Bf (f + w), ẇ = ġ,
        w(0) = 0 (the force ramp)."""
        sy = self.system(r)
        nx, nq = self.nx, self.nq
        na = nx + 2 + 3 * nq
        Z = np.zeros((na, na))
        Z[:nx, :nx] = sy.A
        Z[:nx, nx] = sy.Bu
        Z[:nx, nx + 1] = sy.bc
        fa = slice(nx + 2, nx + 2 + nq)
        wa = slice(nx + 2 + nq, nx + 2 + 2 * nq)
        ga = slice(nx + 2 + 2 * nq, na)
        Z[:nx, fa] = sy.Bf
        Z[:nx, wa] = sy.Bf
        Z[wa, ga] = np.eye(nq)
        return Z

    def _build_step(self, r: Region, h: float) -> np.ndarray:
        """The transition of ``r`` over h, computed afresh (one expm; :meth:`step_matrix` caches
        it)."""
        nx, nq = self.nx, self.nq
        fa = slice(nx + 2, nx + 2 + nq)
        ga = slice(nx + 2 + 2 * nq, nx + 2 + 3 * nq)
        E = sla.expm(self._augmented(r) * h)
        S = np.eye(self.nz)
        S[:nx, :nx + 2] = E[:nx, :nx + 2]
        S[:nx, self.sf] = E[:nx, fa]
        S[:nx, self.sg] = E[:nx, ga]
        return S

    # ---- events ------------------------------------------------------------------------------

    def impact(self, z: np.ndarray, contact: int, clamp: bool) -> float:
        """Teeth meet (free → ``contact``): velocity jump conserving generalized momentum along the
        contact, relative velocity reversed times the restitution; the gap is closed exactly.
        Returns the separation speed left after the impact (0 for a plastic impact)."""
        nq = self.nq
        f, w, s, c = self._impact_geometry(clamp)
        v = z[nq:2 * nq]
        rel = float(c @ v)                          # θ̇ − θ̇_m: negative when closing at contact = +1
        impulse = -(1.0 + self.restitution) * rel / s
        v[f] += w * impulse
        z[self.im] = z[self.ih] + contact * self.half_gap
        return abs(self.restitution * rel)

    def _impact_geometry(self, clamp: bool) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """(free coordinates f, w = M_ff⁻¹ c_f, s = c_fᵀ w, contact direction c) of an impact."""
        got = self._impact_setup.get(clamp)
        if got is None:
            f = self.free_coords(clamp)
            c = self.contact_dir()
            cf = c[f]
            Minv = np.linalg.inv(self.M[np.ix_(f, f)])
            w = Minv @ cf
            got = self._impact_setup[clamp] = (f, w, float(cf @ w), c)
        return got

    def energy(self, z: np.ndarray) -> float:
        """Kinetic + strain energy ½ q̇ᵀM q̇ + ½ qᵀK q, J (the magnetic energy of i_a not
        included)."""
        nq = self.nq
        q, v = z[:nq], z[nq:2 * nq]
        return 0.5 * float(v @ self.M @ v) + 0.5 * float(q @ self.K @ q)

    def static_modes(self, f_gen: np.ndarray) -> np.ndarray:
        """Modal coordinates of the clamped-root static equilibrium under generalized forces
        f_gen."""
        k = np.diag(self.K)[self.iq]
        return f_gen[self.iq] / k
