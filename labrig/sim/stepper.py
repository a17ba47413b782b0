"""Advancing the truth model in time: exact transitions, event location to one tick, ETD2 drag.

Why this scheme (and not fixed-step RK4):

* **Linear part exact.** Between samples the command is held (ZOH), so the linear dynamics of the
  current piece are advanced by a precomputed discrete transition — the matrix exponential of the
  augmented system (:meth:`TruthModel.step_matrix`). With every nonlinearity off that is *one*
  matrix–vector product per sample, exact to rounding, however stiff the motor (its electrical and
  gear-drag poles are ~50–400 /s) and however many modes. An explicit RK4 would need ~0.1 ms steps
  for the same accuracy on the 6th mode and the armature pole.
* **Switching nonlinearities are piecewise linear** (backlash dead zone, Coulomb friction and the
  brake): inside a piece the same exact transition applies, so nothing is sub-stepped while the
  piece does not change. When a step ends in another piece, the event is located on that step's
  trajectory to one tick, T/(substeps·2^event_bisections) (≈1 µs at 1 kHz): the first tick whose
  state is classified out of the piece, exactly as a bisection down to one tick finds it, but
  found in one or two rounds of a cubic Hermite fit of the switching function (its value and its
  exact rate at the bracket's ends) and a check of the two ticks either side, each state a
  product of a few precomputed dyadic transitions (about 12 matrix–vector products per event
  instead of ~20 recursive half steps, each with its drag force and classification). At that tick
  the event is taken: an impact map when teeth meet, a lock when a sliding shaft stops; the rest
  of the step goes on from there in the new piece.
  The transitions of every piece for every one of those step sizes are built by :meth:`warm`
  (``RigSim.open`` calls it), so no sample ever computes a matrix exponential (a fresh one costs
  ~0.2 ms, up to ~8 ms with BLAS threads contending on a busy host: a whole sample period, and
  every new regime and bisection depth would pay it mid-run).
  (Within one piece a switching function cannot cross and re-cross in a step: free flight of the
  teeth and the tooth torque vary on the beam's time scales, ≥ 17 ms for 6 modes of either rig.)
* **Air drag** is smooth and weak (it changes the first-mode decay over seconds): it is held as a
  generalized force ramping linearly over the step, extrapolated from the last two steps
  (exponential Adams–Bashforth 2, Cox & Matthews 2002), second order with one quadrature
  evaluation per step. The ramp is carried in the state (the transitions used inside a step
  advance f by h·ġ), so a step's trajectory is one and the same however it is split to locate an
  event; the force is evaluated afresh only where the state jumps (an impact, a lock).
  ``sim.substeps`` (a power of 2) splits each sample when a nonlinearity is on, for accuracy
  studies; 1 is plenty at 1 kHz.

Time is counted in integer ticks of T/2^max_level so sample instants never drift.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from labrig.sim import kernels
from labrig.sim.physics import Region, TruthModel

# Matrix–vector products are taken with the ndarray.dot method: the very routine np.dot calls (the
# same bits), without np.dot's __array_function__ dispatch, ~0.5 µs a call (an event takes ~25).


def _first_tick(ga: list[float], gb: list[float], b: list[float], n: int) -> int | None:
    """The first of the ticks 1..n of a bracket at or after the earliest crossing of the switching
    functions, estimated from a cubic Hermite fit of each (None if none changes sign).

    ``ga``, ``gb``: (a_1·z..a_j·z, ġ_1..ġ_j) at the bracket's ends, ġ per tick; ``b``: the
    offsets (g = a·z + b > 0: out of the piece)."""
    j = len(b)
    best = None
    for i in range(j):
        g0, g1 = ga[i] + b[i], gb[i] + b[i]
        if not g0 <= 0.0 < g1:
            continue
        d0, d1 = ga[j + i] * n, gb[j + i] * n          # rates per bracket length
        # p(t) = g0 + d0 t + c2 t² + c3 t³ on t ∈ [0, 1] with p(1) = g1, p'(1) = d1
        c2 = 3.0 * (g1 - g0) - 2.0 * d0 - d1
        c3 = 2.0 * (g0 - g1) + d0 + d1
        lo, hi = 0.0, 1.0
        t = g0 / (g0 - g1)
        for _ in range(12):                             # Newton, kept inside the sign change
            p = g0 + t * (d0 + t * (c2 + t * c3))
            if p > 0.0:
                hi = t
            else:
                lo = t
            if (hi - lo) * n < 0.05:
                break
            dp = d0 + t * (2.0 * c2 + 3.0 * t * c3)
            tn = t - p / dp if dp != 0.0 else -1.0
            if not lo < tn < hi:
                tn = 0.5 * (lo + hi)
            if abs(tn - t) * n < 0.01:
                t = tn
                break
            t = tn
        k = int(t * n) + 1
        if best is None or k < best:
            best = k
    return best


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
        self._loaded = False                           # any nonzero tip load (set_load)
        self._ramped: dict[Region, list] = {}          # region → ramped transitions by level (_S)
        # switching functions (_forms)
        self._form_cache: dict[tuple, tuple[np.ndarray, list[float]]] = {}
        self._row_cache: dict[Region, tuple] = {}      # switching rows of each piece (_rows)
        self._moves: dict[tuple, Region] = {}          # (piece, contact, slip) → piece (_moved)
        # Model constants the per-tick code reads (plain attributes: one lookup each).
        self._split, self._drag = model.split, model.drag
        self._im, self._ih, self._iwm = model.im, model.ih, model.nq + model.im
        self._iu = model.iu
        self._one_step = model.base_level == 0          # a period is one segment
        self._half_gap = model.half_gap
        self._sf, self._sg = model.sf, model.sg
        # z's tail (f, ġ) as _forces writes it: two buffers in turn, each with its f and ġ views
        assert model.sg.stop == model.nz and model.sf.stop == model.sg.start
        self._tail = slice(model.sf.start, model.nz)
        self._tails = []
        for _ in range(2):
            fg = np.zeros(2 * model.nq)
            self._tails.append((fg, fg[:model.nq], fg[model.nq:]))
        self._tail_k = 0
        self.region = Region(driven=False, brake=True, clamp=False, contact=0, slip=None)
        self.region = self._with_slip(self.region)
        self._fast_region: Region | None = None     # the linear piece whose period step is cached
        self._fast_S: np.ndarray | None = None
        self._f_prev: np.ndarray | None = None      # drag history (AB2)
        self._h_prev = 0.0
        self._warm = False                          # keep every transition built (see warm())
        self._load_in_slots()
        # The compiled plain period (labrig.sim.kernels; None: the numpy reference path). It
        # takes an aligned period of one segment (substeps 1): a piece's period transition, drag,
        # and the classification; an event in the period goes on here, in _segment.
        self._kernel: Any = None                   # _step.Model, or None
        self._pieces: dict[Region, object] = {}     # region → its _step.Piece (_piece)
        self._epieces: dict[Region, object] = {}    # region → its event Piece (_piece(r, True))
        step = kernels.step_module() if self._one_step else None
        if step is not None:
            m = model
            self._kernel = step.Model(
                m.nz, m.nq, m.im, m.ih, m.nq + m.im, m.sf.start, float(m.half_gap),
                int(m.split), int(m.drag), m.drag_V, getattr(m, "drag_cd", None), m.drag_P,
                self._tails[0][0], self._tails[1][0])
            self._step = step
            self._h_period = self.ticks_per_sample * self.dt_tick
            self._tail_f = (self._tails[0][1], self._tails[1][1])
            # The compiled period's end states, in turn: z after a compiled period is one of
            # these, overwritten two periods later (z is the state now: copy it to keep it).
            self._zbufs = (np.zeros(model.nz), np.zeros(model.nz))

    @property
    def compiled(self) -> bool:
        """Whether the compiled plain period steps this stepper (else the numpy reference)."""
        return self._kernel is not None

    def _piece(self, r: Region, event: bool = False):
        """The compiled step's data of piece ``r``: its period transition (as _segment takes it;
        none for an ``event`` piece, which the compiled event path takes: no transition is built
        for it), its switching rows and friction torque (_rows)."""
        lam, hold, torque = self._rows(r)
        S = None if event else self._S(r, 0)
        got = (self._epieces if event else self._pieces)[r] = self._step.Piece(
            self.m.nz, S, lam, hold, float(torque), int(r.contact), r.slip)
        return got

    def warm(self) -> None:
        """Build every transition the mechanics can need (all pieces, every step and bisection
        level) now, so no sample ever pays for a matrix exponential; from then on a clamp change
        builds the other clamp state's pieces at once (in the fixture call, not in a sample)."""
        self._warm = True
        self._warm_pieces(self.region.clamp)

    def _warm_pieces(self, clamp: bool) -> None:
        """The model's transitions of every piece with the hub clamped as given, and the stepper's
        own per-piece data derived from them (ramped transitions, switching functions, constraint
        rows), so that an event never builds one mid-sample (a switching function costs ~0.1 ms).
        All of it depends on the model alone (not on the state), so it never needs voiding."""
        m = self.m
        m.warm(clamp)
        for r in m.regions(clamp):
            for level in range(m.base(r), self.L + 1):
                self._S(r, level)
            self._rows(r)
            contacts = (False, True) if m.split else (False,)
            slips = (False, True) if r.slip is not None else (False,)
            for contact in contacts:
                for slip in slips:
                    if contact or slip:
                        self._forms(r, contact, slip)

    # ---- externals ------------------------------------------------------------------------

    @property
    def time(self) -> float:
        return self.tick * self.dt_tick

    @property
    def u(self) -> float:
        return float(self.z[self.m.iu])

    def set_inputs(self, *, u: float | None = None, driven: bool | None = None,
                   brake: bool | None = None, clamp: bool | None = None) -> None:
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
            self._warm_pieces(new.clamp)
        if new.clamp and not r.clamp:
            self.z[m.nq + m.ih] = 0.0
            self._reset_history()
        if new != r:
            self.region = self._with_slip(new)

    def set_drive(self, u: float, driven: bool, brake: bool) -> None:
        """``set_inputs(u=u, driven=driven, brake=brake)`` (the device's every accepted write): the
        held volts, and the pieces only when the amplifier or the brake changed."""
        self.z[self._iu] = u
        r = self.region
        if driven != r.driven or brake != r.brake:
            self.set_inputs(driven=driven, brake=brake)

    def set_pieces(self, driven: bool, brake: bool) -> None:
        """:meth:`set_drive` after its held volts were stored into z by the compiled drive
        (labrig.sim._step.drive): the pieces, only when the amplifier or the brake changed."""
        r = self.region
        if driven != r.driven or brake != r.brake:
            self.set_inputs(driven=driven, brake=brake)

    def set_load(self, f_gen: np.ndarray) -> None:
        self.f_load = np.asarray(f_gen, dtype=float).copy()
        self._loaded = bool(np.any(self.f_load))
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
        _, hold_row, torque = self._row_cache.get(r) or self._rows(r)
        hold = float(hold_row.dot(self.z))
        if abs(hold) > torque:
            return self._moved(r, r.contact, -1 if hold > 0 else 1)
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
            if not (self._drag or self._switching(r)):
                self._fast_region, self._fast_S = r, self.m.step_matrix(r, 0)
                self.z = self._fast_S @ self.z
                self.tick += P
                return
            if self._one_step:
                kernel = self._kernel
                if kernel is not None:
                    piece = self._pieces.get(r) or self._piece(r)
                    k = 1 - self._tail_k
                    z = self.z
                    zn = self._zbufs[0] if z is not self._zbufs[0] else self._zbufs[1]
                    got = kernel.period(piece, z, zn, k, self._f_prev is not None, self._h_prev,
                                        self.f_load if self._loaded else None)
                    if got is None:                    # stayed in the piece: the whole period
                        self.z = zn
                        self.tick += P
                        if self._drag:
                            self._tail_k = k
                            self._f_prev, self._h_prev = self._tail_f[k], self._h_period
                        return
                    if got != -1:                      # an event in the period: locate it here
                        if self._drag:
                            self._tail_k = k
                        self._segment(self.tick + P, (zn, self._moved(r, *got)))
                        return
                    # -1: the inputs just moved the state out of its piece: _settle first
                self._settle()
                self._segment(self.tick + P)
                return
        end = self.tick + ticks
        L = self.L
        while self.tick < end:
            self._settle()
            # Up to the next boundary of the piece's coarsest step (a period, or a substep), so a
            # segment is one ETD2 step: one drag evaluation, one classification.
            seg = 1 << (L - self.m.base(self.region))
            self._segment(min(end, (self.tick // seg + 1) * seg))

    def _settle(self) -> None:
        """Leave pieces the inputs just made inconsistent (after a write): engaged teeth that would
        pull, a stuck shaft whose load now exceeds the friction torque."""
        r = self.region
        if r.contact != 0:
            rows = self._row_cache.get(r) or self._rows(r)
            if r.contact * rows[0].dot(self.z) < 0.0:
                r = self._moved(r, 0, r.slip)
        if r.slip == 0:
            r = self._stick_or_slip(r)
        self.region = r

    def _forces(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The held force f (drag at z, plus the load) and its AB2 slope ġ, as z's tail (f, ġ) in
        one array, and f (a view of it, the next step's history).

        TruthModel.drag_force's operations, in its order, with the results written into the next of
        two preallocated tails (the other holds the previous f, the history ġ needs): one slice
        store into z instead of two, and no fresh arrays for f and ġ. The same bits: the products
        are the same BLAS calls (``out=`` only says where the result goes)."""
        m = self.m
        k = self._tail_k = 1 - self._tail_k
        fg, f, g = self._tails[k]
        v = m.drag_V.dot(z)
        t = m.drag_cd * v
        t *= abs(v)
        m.drag_P.dot(t, out=f)
        if self._loaded:           # no load: adding its zeros changes no value (only a −0.0's sign)
            f += self.f_load
        fp = self._f_prev
        if fp is None:
            g.fill(0.0)            # no drag history: no slope
        else:
            np.subtract(f, fp, out=g)
            g *= 1.0 / self._h_prev
        return fg, f

    def _S(self, r: Region, level: int) -> np.ndarray:
        """The transition of ``r`` over T/2^level that also carries the force ramp on: its f row
        becomes f + h·ġ, so steps compose along one trajectory (z(s) for any s in the step is a
        product of these, whatever the split). Without drag ġ = 0 and it is the model's own."""
        row = self._ramped.get(r)
        if row is None:
            row = self._ramped[r] = [None] * (self.L + 1)
        S = row[level]
        if S is None:
            m = self.m
            S = m.step_matrix(r, level)
            if m.drag:
                S = S.copy()
                S[m.sf, m.sg] = np.eye(m.nq) * (m.period / (1 << level))
                S.flags.writeable = False
            row[level] = S
        return S

    def _propagate(self, r: Region, z: np.ndarray, n: int) -> np.ndarray:
        """z after ``n`` ticks in ``r`` (n ≤ the piece's coarsest step): one product per set bit
        of n, the longest step first. The piece's transitions are read from its row of the cache
        directly (after warm() they are all there; :meth:`_S` builds any that is not)."""
        L = self.L
        row = self._ramped.get(r)
        while n:
            p = n.bit_length() - 1
            S = None if row is None else row[L - p]
            if S is None:
                S = self._S(r, L - p)
                row = self._ramped[r]
            z = S.dot(z)
            n -= 1 << p
        return z

    def _forces_c(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_forces` compiled (``_step.Model.forces``: its operations in its order into the
        same tails, the products through the same BLAS routine); :meth:`_forces` itself where the
        compiled one declines."""
        k = 1 - self._tail_k
        if self._kernel.forces(z, k, self._f_prev, self._h_prev,
                               self.f_load if self._loaded else None):
            self._tail_k = k
            fg, f, _ = self._tails[k]
            return fg, f
        return self._forces(z)

    def _propagate_c(self, r: Region, z: np.ndarray, n: int) -> np.ndarray:
        """:meth:`_propagate` compiled (``_step.Model.propagate``: its products through the same
        BLAS routine, in its order); :meth:`_propagate` itself where a transition it needs is not
        built yet (it builds it)."""
        row = self._ramped.get(r)
        if row is not None:
            got = self._kernel.propagate(row, z, n, np.empty(z.shape[0]))
            if got is not None:
                return got
        return self._propagate(r, z, n)

    def _classify_c(self, z: np.ndarray, r: Region) -> Region:
        """:meth:`_classify` compiled (``_step.Model.classify``, on the piece's event data)."""
        got = self._kernel.classify(self._epieces.get(r) or self._piece(r, True), z)
        return r if got is None else self._moved(r, *got)

    def _locate_c(self, r: Region, z: np.ndarray, n: int, zn: np.ndarray,
                  rn: Region) -> tuple[int, np.ndarray, Region]:
        """:meth:`_locate` compiled (``_step.Model.locate``: its search, _first_tick, _propagate
        and _classify, statement for statement); :meth:`_locate` itself where a transition it
        needs is not built yet."""
        M, b = self._forms(r, rn.contact != r.contact, rn.slip != r.slip)
        row = self._ramped.get(r)
        if row is not None:
            got = self._kernel.locate(self._epieces.get(r) or self._piece(r, True), row, M, b,
                                      z, n, zn, np.empty(z.shape[0]))
            if got is not None:
                k, zk, contact, slip = got
                return (k, zn, rn) if contact is None else (k, zk, self._moved(r, contact, slip))
        return self._locate(r, z, n, zn, rn)

    def _segment(self, stop: int, first: tuple[np.ndarray, Region] | None = None) -> None:
        """Advance to tick ``stop`` (at most one of the piece's coarsest steps away), taking every
        switching event on the way.

        The drag force and its AB2 slope are evaluated once, at the start: that fixes the
        trajectory z(s) of the step (linear dynamics exact, force ramping f + s·ġ), so the state at
        any tick of the step is a product of the ramped dyadic transitions. If the end lies in
        another piece, the first tick at which the piece changes is found on that one trajectory
        (:meth:`_locate`), the event is taken there (impact, lock), and the rest of the step goes on
        from the event state.

        ``first``: the end state and piece of the first product, already taken by the compiled
        period (its forces in the current tail and in z, as _forces leaves them).

        Where the compiled step runs, the forces, products, classifications and the location are
        its twins of _forces, _propagate, _classify and _locate (the same bits; each falls back to
        the Python one where a transition is not built yet)."""
        drag = self._drag
        if self._kernel is None:
            forces, propagate, classify, locate = (self._forces, self._propagate, self._classify,
                                                   self._locate)
        else:
            forces, propagate, classify, locate = (self._forces_c, self._propagate_c,
                                                   self._classify_c, self._locate_c)
        fresh, start = True, self.tick
        while True:
            r = self.region
            z = self.z
            n = stop - self.tick
            if first is not None:
                (zn, rn), first = first, None
                f = self._tails[self._tail_k][1]
                fresh = False
            else:
                if drag and fresh:
                    fg, f = forces(z)
                    z[self._tail] = fg
                    start = self.tick
                row = self._ramped.get(r) if n == self.ticks_per_sample else None
                S = None if row is None else row[0]
                # A whole period is one product with the period's transition (what _propagate
                # takes for n = 2^L), without the call.
                zn = S.dot(z) if S is not None else propagate(r, z, n)
                rn = classify(zn, r) if (self._split or r.slip is not None) else r
            if rn is r:
                self.z = zn
                self.tick = stop
                if drag:
                    self._f_prev, self._h_prev = f, (stop - start) * self.dt_tick
                return
            k, zn, rn = locate(r, z, n, zn, rn)
            self.tick += k
            if drag:
                self._f_prev, self._h_prev = f, (self.tick - start) * self.dt_tick
            self.z = zn
            self.region = self._enter(zn, r, rn)
            # An impact or a lock makes the state jump (and drops the drag history): the force is
            # evaluated afresh there. Teeth parting or a shaft breaking away leave the state
            # continuous, so the step's force ramp (carried in z) still holds.
            fresh = self._f_prev is None
            if self.tick >= stop:
                return

    def _locate(self, r: Region, z: np.ndarray, n: int, zn: np.ndarray,
                rn: Region) -> tuple[int, np.ndarray, Region]:
        """The first tick k (1..n) of the trajectory from ``z`` (in ``r``) whose state is classified
        out of ``r`` — ``zn``, ``rn``: the state and piece at tick n — with its state and piece.

        The answer is defined by :meth:`_classify` alone, tick by tick, as a bisection down to one
        tick would find it; the switching functions only make the search short. Each one that
        crossed is a linear form g = a·z + b along the trajectory, with its exact rate ġ = (aD)·z
        (D: the piece's dynamics): a cubic Hermite fit of (g, ġ) at the ends of the bracket gives
        the crossing, the ticks either side of it are classified (about log2(k)+1 cached products),
        and the bracket shrinks to them; near-linear motion over a step (the beam's time scales
        are ≥ 17 ms) makes that one round, almost always. A bracket that does not close in a few
        rounds is finished by bisection."""
        lo, hi = 0, n
        forms = self._forms(r, rn.contact != r.contact, rn.slip != r.slip)
        ga = gb = None
        for _ in range(4):
            if hi - lo <= 1:
                return hi, zn, rn
            if ga is None:
                ga = forms[0].dot(z).tolist()
            gb = forms[0].dot(zn).tolist()
            k = _first_tick(ga, gb, forms[1], hi - lo)
            if k is None:
                break
            k = lo + min(max(k, 1), hi - lo)
            # the ticks k−1 and k: the crossing between them closes the bracket at once
            zb = self._propagate(r, z, k - 1 - lo) if k - 1 > lo else z
            rb = self._classify(zb, r) if k - 1 > lo else r
            if rb is not r:
                hi, zn, rn = k - 1, zb, rb
                continue
            if k - 1 > lo:
                lo, z, ga = k - 1, zb, None
            zk = self._propagate(r, z, 1)
            rk = self._classify(zk, r)
            if rk is not r:
                return k, zk, rk
            lo, z, ga = k, zk, None
        while hi - lo > 1:                       # bisection: the interval has r at lo, not at hi
            p = (hi - lo - 1).bit_length() - 1
            zm = self._propagate(r, z, 1 << p)
            rm = self._classify(zm, r)
            if rm is r:
                lo += 1 << p
                z = zm
            else:
                hi = lo + (1 << p)
                zn, rn = zm, rm
        return hi, zn, rn

    def _forms(self, r: Region, contact: bool, slip: bool) -> tuple[np.ndarray, list[float]]:
        """The switching functions of leaving r by a contact change and/or a friction change, g =
        a·z + b (> 0: out of r), stacked with their rates per tick: rows (a_1..a_j, (aD)_1·dt..
        (aD)_j·dt) over z, and (b_1..b_j)."""
        key = (r, contact, slip)
        got = self._form_cache.get(key)
        if got is not None:
            return got
        m = self.m
        sy = m.system(r)
        nx, nq = m.nx, m.nq
        D = np.zeros((m.nz, m.nz))                  # ż = D z along a ramped step
        D[:nx, :nx] = sy.A
        D[:nx, m.iu] = sy.Bu
        D[:nx, m.ic] = sy.bc
        D[:nx, m.sf] = sy.Bf
        D[m.sf, m.sg] = np.eye(nq)
        rows, b = [], []
        if key[1]:
            a = np.zeros(m.nz)
            if r.contact == 0:          # teeth meet: |θ_m − θ| > gap/2 (either side: the larger)
                for c in (1, -1):
                    a = np.zeros(m.nz)
                    a[m.im], a[m.ih] = c, -c
                    rows.append(a)
                    b.append(-m.half_gap)
            else:                       # engaged teeth would pull: contact·λ < 0
                rows.append(-r.contact * sy.lam)
                b.append(0.0)
        if key[2]:
            if r.slip == 0:             # break-away: |R| > T (either way)
                T = m.friction_torque(r.brake)
                for s in (1, -1):
                    rows.append(s * sy.hold)
                    b.append(-T)
            else:                       # the sliding shaft stops: slip·θ̇_m < 0
                a = np.zeros(m.nz)
                a[nq + m.im] = -r.slip
                rows.append(a)
                b.append(0.0)
        A = np.array(rows)
        M = np.ascontiguousarray(np.vstack([A, (A @ D) * self.dt_tick]))   # rates per tick
        got = self._form_cache[key] = (M, b)
        return got

    def _rows(self, r: Region) -> tuple[np.ndarray | None, np.ndarray | None, float]:
        """The piece's tooth-torque row λ, friction-reaction row R (over z) and friction torque."""
        got = self._row_cache.get(r)
        if got is None:
            sy = self.m.system(r)
            got = self._row_cache[r] = (sy.lam, sy.hold, self.m.friction_torque(r.brake))
        return got

    def _moved(self, r: Region, contact: int, slip: int | None) -> Region:
        """``r`` with the given contact and slip (a piece change: cached, as _replace costs more
        than the lookup; pieces compare by value, so a cached one is as good as a new one)."""
        key = (r, contact, slip)
        got = self._moves.get(key)
        if got is None:
            got = self._moves[key] = r._replace(contact=contact, slip=slip)
        return got

    def _classify(self, z: np.ndarray, r: Region) -> Region:
        contact = r.contact
        rows = self._row_cache.get(r) or self._rows(r)
        if self._split:
            if contact == 0:
                d = z.item(self._im) - z.item(self._ih)   # Python floats: the same difference
                if d > self._half_gap:
                    contact = 1
                elif d < -self._half_gap:
                    contact = -1
            elif contact * rows[0].dot(z) < 0.0:
                contact = 0
        slip = r.slip
        if slip == 0:
            _, hold_row, torque = rows
            hold = float(hold_row.dot(z))
            if abs(hold) > torque:
                slip = -1 if hold > 0 else 1          # breaks away the way the load pushes
        elif slip is not None and slip * z.item(self._iwm) < 0.0:
            slip = 0                                  # the sliding shaft came to rest
        if contact == r.contact and slip == r.slip:
            return r
        return self._moved(r, contact, slip)

    def _enter(self, z: np.ndarray, r: Region, rn: Region) -> Region:
        m = self.m
        if rn.contact != 0 and r.contact == 0:
            # Friction is a finite force: it takes no part in the impulse, so a stuck motor side
            # is knocked loose and friction decides afresh from its new speed.
            left = m.impact(z, rn.contact, rn.clamp)
            self._reset_history()
            if left > 1e-9:      # a bouncing impact: the teeth separate again (|δ| = gap/2 is free)
                rn = self._moved(rn, 0, rn.slip)
            if rn.slip is not None:
                w = z[self._iwm]
                if w != 0.0:
                    rn = self._moved(rn, rn.contact, 1 if w > 0 else -1)
        if rn.slip == 0 and r.slip != 0:
            # Came to rest (to within the event resolution): lock the shaft, then stick or reverse.
            z[self._iwm] = 0.0
            if rn.contact != 0:
                z[m.nq + m.ih] = 0.0
            self.z = z
            self._reset_history()
            rn = self._stick_or_slip(rn)
        return rn
