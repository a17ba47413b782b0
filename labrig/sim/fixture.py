"""Test and calibration fixtures of the simulated rig — NOT part of the DAQ contract.

On the real rig these are physical acts: clamping the hub at a protractor angle to calibrate the
pot, hanging a weight on the tip (or pushing the tip to a measured deflection) to calibrate the
gauges ("calibrated by straining the beam to a known value"). A calibration procedure written
against the DAQ contract asks the operator to do them; in the sim, tests and the calibration
tests do them through ``rig_sim.fixture``. The mechanics change at the current sim time; the next
``read()`` sees the result.

* ``set_angle(θ)``: clamp the hub at θ (motor side with it), at rest, beam in its static shape
  under the current tip load. The clamp holds whatever the motor does, until ``release()``.
* ``tip_load(F)``: a static tip force F (N, in the direction of positive θ); with the hub clamped
  the beam is put straight into its static deflection (no ring-down to wait for).
* ``tip_deflection(y)``: the tip force that deflects the clamped beam's tip by y (m) on the truth
  modes, applied as ``tip_load``; clamps the hub where it is if it was free. Returns F.
* ``release()``: clamp and load off; the beam rings from where it is.
* ``set_state(...)``: any initial condition (tests).
* ``set_point(kind, value, direction)``: a known calibration point (``calibration.points.Point``)
  set as an operator sets it on the real rig. The one implementation of the in-process setter
  (``labrig.sim.setter.SimFixtureSetter``) and of the emulated device's FIXTURE frames.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from labrig.errors import BadInput
from labrig.sim.physics import TruthModel
from labrig.sim.stepper import Stepper


class Mechanics(Protocol):
    """What a fixture acts on: the sim's truth model, its stepper, and the sample it computed ahead
    (``RigSim``; typed against this so that the fixture need not import the DAQ that holds it)."""

    model: TruthModel
    stepper: Stepper
    _ready: Any


def _finite(what: str, v: float) -> float:
    if (isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer))
            or not np.isfinite(v)):
        raise BadInput(f"sim fixture: {what} must be a finite number, got {v!r}")
    return float(v)


class Fixture:
    """The fixtures of one :class:`~labrig.sim.daq.RigSim` (``rig_sim.fixture``)."""

    def __init__(self, sim: Mechanics) -> None:
        self._sim = sim
        self._force = 0.0

    @property
    def clamped(self) -> bool:
        return self._sim.stepper.region.clamp

    @property
    def load(self) -> float:
        """The tip force applied, N."""
        return self._force

    def set_angle(self, theta: float) -> None:
        """Clamp the hub at ``theta`` rad, at rest; the beam in its static shape under the tip
        load."""
        self._sim._ready = None             # a sample computed ahead in idle() is void
        theta = _finite("angle", theta)
        st, m = self._sim.stepper, self._sim.model
        z = st.z
        offset = z[m.im] - z[m.ih] if m.split else 0.0
        z[m.ih] = theta
        z[m.im] = theta + offset
        z[m.nq:2 * m.nq] = 0.0
        if m.icur is not None:
            z[m.icur] = 0.0
        z[m.iq] = m.static_modes(m.load_vector(self._force))
        st.set_inputs(clamp=True)
        st.state_changed()

    def tip_load(self, force: float, *, settle: bool | None = None) -> None:
        """Apply a static tip force (N). ``settle`` (default: when clamped) puts the beam at rest in
        its static deflection; with the hub free that equilibrium does not exist (the hub turns)."""
        self._sim._ready = None             # a sample computed ahead in idle() is void
        force = _finite("tip force", force)
        st, m = self._sim.stepper, self._sim.model
        settle = self.clamped if settle is None else settle
        if settle and not self.clamped:
            raise BadInput("sim fixture: tip_load(settle=True) needs the hub clamped "
                           "(set_angle first)")
        self._force = force
        st.set_load(m.load_vector(force))
        if settle:
            z = st.z
            z[m.iq] = m.static_modes(m.load_vector(force))
            z[m.nq + m.iq.start:m.nq + m.iq.stop] = 0.0
            st.state_changed()

    def tip_deflection(self, y: float) -> float:
        """Deflect the clamped beam's tip by ``y`` m with a static tip force; returns that force,
        N."""
        self._sim._ready = None             # a sample computed ahead in idle() is void
        y = _finite("tip deflection", y)
        m = self._sim.model
        if not self.clamped:
            self.set_angle(float(self._sim.stepper.z[m.ih]))
        per_newton = float(m.tip_phi @ m.static_modes(m.load_vector(1.0)))
        force = y / per_newton
        self.tip_load(force, settle=True)
        return force

    def release(self) -> None:
        """Take the clamp and the tip load off; the beam starts ringing from where it is."""
        self._sim._ready = None             # a sample computed ahead in idle() is void
        st, m = self._sim.stepper, self._sim.model
        self._force = 0.0
        st.set_load(np.zeros(m.nq))
        st.set_inputs(clamp=False)
        st.state_changed()

    def warm(self) -> None:
        """Build the clamped hub's transitions now (~1 s), not at the first point set: a device on a
        real-time clock (the emulator) must not stall that long in a fixture call."""
        self._sim.stepper._warm_pieces(True)

    def set_point(self, kind: str, value: float = 0.0, direction: int = 0) -> None:
        """Put the rig at one known calibration point, as an operator sets it on the real rig.

        ``rest``: the hub at 0 (``value`` is an error in setting it, rad: tests), unloaded.
        ``angle``: the hub at ``value`` rad approached from ``direction`` (+1 below, −1 above). With
        backlash the known angle is set on the drive side of the gear train (the motor is turned
        to the mark) and the hub, dragged through the dead zone from the approach direction, rests
        against the trailing tooth flank, half the gap behind: the same mark approached from below
        and from above gives two pot readings, as on the real rig. Any tip load is taken off.
        ``load``: a static tip force ``value`` N on the clamped hub (clamped at 0 if it was free).
        ``deflection``: the clamped beam's tip pushed ``value`` m (clamped at 0 if it was free).
        ``release``: clamp and load off. BadInput for another kind or a value that is not finite."""
        m = self._sim.model
        if kind in ("rest", "angle"):
            drive = _finite("angle", value)
            half_gap = 0.5 * m.sim.backlash.gap if m.split else 0.0
            self.set_angle(drive - (direction if kind == "angle" else 0) * half_gap)
            if self._force != 0.0:
                self.tip_load(0.0)
            if m.split:
                self.set_state(theta_motor=drive)
        elif kind == "load":
            if not self.clamped:
                self.set_angle(0.0)
            self.tip_load(value)
        elif kind == "deflection":
            if not self.clamped:
                self.set_angle(0.0)
            self.tip_deflection(value)
        elif kind == "release":
            self.release()
        else:
            raise BadInput(f"sim fixture: cannot set a {kind!r} point")

    def set_state(self, *, theta: float | None = None, dtheta: float | None = None,
                  q=None, dq=None, theta_motor: float | None = None) -> None:
        """Set any part of the mechanical state (hub angle/rate, modal coordinates/rates, motor
        side)."""
        self._sim._ready = None             # a sample computed ahead in idle() is void
        st, m = self._sim.stepper, self._sim.model
        z = st.z
        if theta is not None:
            th = _finite("theta", theta)
            shift = th - z[m.ih]
            z[m.ih] = th
            if m.split and theta_motor is None:
                z[m.im] += shift
        if theta_motor is not None:
            if not m.split:
                raise BadInput("sim fixture: theta_motor needs sim.backlash.enabled "
                               "(otherwise it is theta)")
            z[m.im] = _finite("theta_motor", theta_motor)
        if dtheta is not None:
            z[m.nq + m.ih] = _finite("dtheta", dtheta)
            z[m.nq + m.im] = z[m.nq + m.ih]
        rates = slice(m.nq + m.iq.start, m.nq + m.iq.stop)
        for name, val, sl in (("q", q, m.iq), ("dq", dq, rates)):
            if val is not None:
                arr = np.asarray(val, dtype=float).reshape(-1)
                if arr.shape[0] > m.n or not np.all(np.isfinite(arr)):
                    raise BadInput(f"sim fixture: {name} must be at most {m.n} finite numbers, "
                                   f"got {val!r}")
                full = np.zeros(m.n)
                full[:arr.shape[0]] = arr
                z[sl] = full
        st.state_changed()
