"""Advancing the truth model in time: exact transitions, event location by bisection, ETD2 drag.

Why this scheme (and not fixed-step RK4):

* **Linear part exact.** Between samples the command is held (ZOH), so the linear dynamics of the
  current piece are advanced by a precomputed discrete transition — the matrix exponential of the
  augmented system (:meth:`TruthModel.step_matrix`). With every nonlinearity off that is *one*
  matrix–vector product per sample, exact to rounding, however stiff the motor (its electrical and
  gear-drag poles are ~50–400 /s) and however many modes. An explicit RK4 would need ~0.1 ms steps
  for the same accuracy on the 6th mode and the armature pole.
* **Switching nonlinearities are piecewise linear** (backlash dead zone, Coulomb friction and the
  brake): inside a piece the same exact transition applies, so nothing is sub-stepped while the
  piece does not change. When a step ends in another piece, the step is discarded and redone as
  two halves, recursively, down to T/(substeps·2^event_bisections) (≈1 µs at 1 kHz): dyadic
  event location with precomputed transitions, a few extra matrix products per event. At that
  resolution the event is taken: an impact map when teeth meet, a lock when a sliding shaft stops.
  The transitions of every piece for every one of those step sizes are built by :meth:`warm`
  (``RigSim.open`` calls it), so no sample ever computes a matrix exponential (a fresh one costs
  ~0.2 ms, up to ~8 ms with BLAS threads contending on a busy host: a whole sample period, and
  every new regime and bisection depth would pay it mid-run). A rejected step's drag force is
  reused by its first half (same state, same history).
  (Within one piece a switching function cannot cross and re-cross in a step: free flight of the
  teeth and the tooth torque vary on the beam's time scales, ≥ 17 ms for 6 modes of either rig.)
* **Air drag** is smooth and weak (it changes the first-mode decay over seconds): it is held as a
  generalized force ramping linearly over the step, extrapolated from the last two steps
  (exponential Adams–Bashforth 2, Cox & Matthews 2002), second order with one quadrature
  evaluation per step. ``sim.substeps`` (a power of 2) splits each sample when a nonlinearity is
  on, for accuracy studies; 1 is plenty at 1 kHz.

Time is counted in integer ticks of T/2^max_level so sample instants never drift.
"""

from __future__ import annotations

import numpy as np

from labrig.sim.physics import Region, TruthModel


class Stepper:
    """The state of the simulated mechanics and its advance in time."""

    def __init__(self, model: TruthModel, initial_angle: float = 0.0) -> None:
        self.m = model
        self.z = np.zeros(model.nz)
        self.z[model.ic] = 1.0
        self.z[model.ih] = initial_angle
        self.z[model.im] = initial_angle
        self.L = model.max_level
        self.ticks_per_sample = 1 << self.L
        self.tick = 0
        self.dt_tick = model.period / self.ticks_per_sample
        self.f_load = np.zeros(model.nq)
        self.region = Region(driven=False, brake=True, clamp=False, contact=0, slip=None)
        self.region = self._with_slip(self.region)
        self._fast_region: Region | None = None     # the linear piece whose period step is cached
        self._fast_S: np.ndarray | None = None
        self._f_prev: np.ndarray | None = None      # drag history (AB2)
        self._h_prev = 0.0
        self._warm = False                          # keep every transition built (see warm())
        self._load_in_slots()

    def warm(self) -> None:
        """Build every transition the mechanics can need (all pieces, every step and bisection level)
        now, so no sample ever pays for a matrix exponential; from then on a clamp change builds
        the other clamp state's pieces at once (in the fixture call, not in a sample)."""
        self._warm = True
        self.m.warm(self.region.clamp)

    # ---- externals ------------------------------------------------------------------------

    @property
    def time(self) -> float:
        return self.tick * self.dt_tick

    @property
    def u(self) -> float:
        return float(self.z[self.m.iu])

    def set_inputs(self, *, u: float | None = None, driven: bool | None = None, brake: bool | None = None,
                   clamp: bool | None = None) -> None:
        """Change the held armature volts and the external pieces (amplifier, brake, clamp)."""
        m = self.m
        r = self.region
        if u is not None:
            self.z[m.iu] = u
        if ((driven is None or driven == r.driven) and (brake is None or brake == r.brake)
                and (clamp is None or clamp == r.clamp)):
            return
        new = r._replace(driven=r.driven if driven is None else bool(driven),
                         brake=r.brake if brake is None else bool(brake),
                         clamp=r.clamp if clamp is None else bool(clamp))
        if new.driven != r.driven and not new.driven and m.icur is not None:
            # An opened armature circuit: the current dies in the flyback path within microseconds.
            self.z[m.icur] = 0.0
        if new.clamp != r.clamp and self._warm:
            m.warm(new.clamp)
        if new.clamp and not r.clamp:
            self.z[m.nq + m.ih] = 0.0
            self._reset_history()
        if new != r:
            self.region = self._with_slip(new)

    def set_load(self, f_gen: np.ndarray) -> None:
        self.f_load = np.asarray(f_gen, dtype=float).copy()
        self._reset_history()
        self._load_in_slots()

    def state_changed(self) -> None:
        """Call after editing z directly (fixtures): re-derive the pieces, drop the drag history."""
        r = self.region._replace(contact=self._contact_from_position(), slip=None)
        self.region = self._with_slip(r)
        self._reset_history()
        self._load_in_slots()

    def _reset_history(self) -> None:
        self._f_prev = None

    def _load_in_slots(self) -> None:
        self.z[self.m.sf] = self.f_load
        self.z[self.m.sg] = 0.0

    def _contact_from_position(self) -> int:
        m = self.m
        if not m.split:
            return 0
        d = self.z[m.im] - self.z[m.ih]
        if d >= m.half_gap:
            self.z[m.im] = self.z[m.ih] + m.half_gap
            return 1
        if d <= -m.half_gap:
            self.z[m.im] = self.z[m.ih] - m.half_gap
            return -1
        return 0

    def _motor_free(self, r: Region) -> bool:
        return self.m.motor_free(r.clamp)

    def _with_slip(self, r: Region) -> Region:
        """The friction piece consistent with the current velocity (None if there is no torque)."""
        m = self.m
        if m.friction_torque(r.brake) <= 0.0 or not self._motor_free(r):
            return r._replace(slip=None) if r.slip is not None else r
        if r.slip is not None:
            return r
        w = self.z[m.nq + m.im]
        if w != 0.0:
            return r._replace(slip=1 if w > 0 else -1)
        return self._stick_or_slip(r._replace(slip=0))

    def _stick_or_slip(self, r: Region) -> Region:
        """``r`` (stuck) if the holding torque it needs is within the friction torque; else sliding
        the way the load pushes."""
        hold = float(self.m.system(r).hold @ self.z)
        if abs(hold) > self.m.friction_torque(r.brake):
            return r._replace(slip=-1 if hold > 0 else 1)
        return r

    # ---- advancing --------------------------------------------------------------------------

    def _switching(self, r: Region) -> bool:
        return self.m.switching(r)

    def _base(self, r: Region) -> int:
        return self.m.base(r)

    def advance(self, ticks: int) -> None:
        """Advance the mechanics by ``ticks`` (ticks_per_sample per sample period)."""
        P = self.ticks_per_sample
        if ticks == P and not self.tick & (P - 1):
            # The common case, one aligned sample period. In a linear piece (no switching, no drag)
            # that is one product with the cached period transition.
            r = self.region
            if r is self._fast_region:
                self.z = self._fast_S @ self.z
                self.tick += P
                return
            if not (self.m.drag or self._switching(r)):
                self._fast_region, self._fast_S = r, self.m.step_matrix(r, 0)
                self.z = self._fast_S @ self.z
                self.tick += P
                return
            self._settle()
            self._adv(0)
            return
        end = self.tick + ticks
        L = self.L
        while self.tick < end:
            self._settle()
            # Largest aligned dyadic step that fits: one whole period in the common case.
            p = L
            tick = self.tick
            while p > 0 and ((tick & ((1 << p) - 1)) or tick + (1 << p) > end):
                p -= 1
            self._adv(L - p)

    def _settle(self) -> None:
        """Leave pieces the inputs just made inconsistent (after a write): engaged teeth that would
        pull, a stuck shaft whose load now exceeds the friction torque."""
        r = self.region
        if r.contact != 0:
            lam = self.m.system(r).lam
            if r.contact * float(lam @ self.z) < 0.0:
                r = r._replace(contact=0)
        if r.slip == 0:
            r = self._stick_or_slip(r)
        self.region = r

    def _forces(self, z: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        f = self.m.drag_force(z)
        f += self.f_load
        if self._f_prev is None:
            return f, np.zeros_like(f)
        return f, (f - self._f_prev) / self._h_prev

    def _adv(self, j: int, fg: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """One step of T/2^j from the current state, redone as two halves if it ends in another piece.
        ``fg``: the drag force and slope at this state, when a rejected step already computed them."""
        m = self.m
        r = self.region
        switching = m.split or r.slip is not None
        if j < (m.base_level if (m.drag or switching) else 0):
            self._adv(j + 1)
            self._adv(j + 1)
            return
        z = self.z
        h = m.period / (1 << j)
        if m.drag:
            f, g = self._forces(z, h) if fg is None else fg
            z[m.sf] = f
            z[m.sg] = g
        zn = m.step_matrix(r, j) @ z
        if switching:
            rn = self._classify(zn, r)
            if rn != r:
                if j < self.L:
                    # Same state, same drag history: the first half has the same force and slope.
                    self._adv(j + 1, (f, g) if m.drag else None)
                    self._adv(j + 1)
                    return
                rn = self._enter(zn, r, rn)
                self.region = rn
        self.z = zn
        self.tick += 1 << (self.L - j)
        if m.drag:
            self._f_prev = zn[m.sf].copy()
            self._h_prev = h

    def _classify(self, z: np.ndarray, r: Region) -> Region:
        m = self.m
        contact = r.contact
        if m.split:
            if contact == 0:
                d = z[m.im] - z[m.ih]
                if d > m.half_gap:
                    contact = 1
                elif d < -m.half_gap:
                    contact = -1
            elif contact * float(m.system(r).lam @ z) < 0.0:
                contact = 0
        slip = r.slip
        if slip == 0:
            hold = float(m.system(r).hold @ z)
            if abs(hold) > m.friction_torque(r.brake):
                slip = -1 if hold > 0 else 1          # breaks away the way the load pushes
        elif slip is not None and slip * z[m.nq + m.im] < 0.0:
            slip = 0                                  # the sliding shaft came to rest
        if contact == r.contact and slip == r.slip:
            return r
        return r._replace(contact=contact, slip=slip)

    def _enter(self, z: np.ndarray, r: Region, rn: Region) -> Region:
        m = self.m
        if rn.contact != 0 and r.contact == 0:
            # Friction is a finite force: it takes no part in the impulse, so a stuck motor side
            # is knocked loose and friction decides afresh from its new speed.
            left = m.impact(z, rn.contact, rn.clamp)
            self._reset_history()
            if left > 1e-9:      # a bouncing impact: the teeth separate again (|δ| = gap/2 is free)
                rn = rn._replace(contact=0)
            if rn.slip is not None:
                w = z[m.nq + m.im]
                if w != 0.0:
                    rn = rn._replace(slip=1 if w > 0 else -1)
        if rn.slip == 0 and r.slip != 0:
            # Came to rest (to within the event resolution): lock the shaft, then stick or reverse.
            z[m.nq + m.im] = 0.0
            if rn.contact != 0:
                z[m.nq + m.ih] = 0.0
            self.z = z
            self._reset_history()
            rn = self._stick_or_slip(rn)
        return rn
