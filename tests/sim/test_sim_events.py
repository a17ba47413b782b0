"""Switching events (tooth impacts and separations, stick and slip) are taken at the first tick of
T/2^(event_bisections) at which the motion leaves its piece: against a tick-by-tick scan of the
same step with the model's finest transition and the pieces' own switching rules, written out
here."""

from __future__ import annotations

import numpy as np
import pytest

from labrig.sim import stepper as stepper_mod

from sim_helpers import build_rig, clean

SCENARIOS = {
    # dead zone crossed both ways, impacts and separations
    "backlash": (clean(truth_modes=3, backlash={"enabled": True, "gap": 0.01}),
                 lambda k: 3.0 if (k // 120) % 2 == 0 else -3.0),
    # sliding shaft comes to rest, sticks, breaks away
    "friction": (clean(truth_modes=3, friction={"enabled": True, "torque": 1.0}),
                 lambda k: 2.0 * np.sin(2 * np.pi * k / 150.0)),
    # both, with the motor pushed back and forth through the gap while friction holds it
    "both": (clean(truth_modes=3, backlash={"enabled": True, "gap": 0.004},
                   friction={"enabled": True, "torque": 1.0}),
             lambda k: 1.5 * np.sin(2 * np.pi * k / 90.0)),
}


def _left(m, r, z) -> bool:
    """Whether state z is outside piece r (the rules of labrig.sim.physics, independently coded)."""
    if m.split:
        if r.contact == 0:
            if abs(z[m.im] - z[m.ih]) > m.half_gap:
                return True
        elif r.contact * float(m.system(r).lam @ z) < 0.0:
            return True
    if r.slip == 0:
        if abs(float(m.system(r).hold @ z)) > m.friction_torque(r.brake):
            return True
    elif r.slip is not None and r.slip * z[m.nq + m.im] < 0.0:
        return True
    return False


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_event_is_taken_at_the_first_tick_out_of_the_piece(steel, name, monkeypatch):
    options, volts = SCENARIOS[name]
    rig = build_rig(steel, sim_options=options)
    st = rig.sim.stepper
    m = st.m
    entered = []
    real_enter = stepper_mod.Stepper._enter

    def spy(self, z, r, rn):
        entered.append((self.tick, r, z.copy()))
        return real_enter(self, z, r, rn)

    monkeypatch.setattr(stepper_mod.Stepper, "_enter", spy)
    checked = 0
    with rig:
        rig.enable()
        for k in range(900):
            rig.command(volts(k))
            z0, t0 = st.z.copy(), st.tick
            entered.clear()
            rig.read()
            if not entered:
                continue
            tick, r, z_event = entered[0]        # the first event of this sample period
            S = m.step_matrix(r, m.max_level)     # one tick, T/2^max_level
            z = z0
            for j in range(1, st.ticks_per_sample + 1):  # noqa: B007 - j is read after the loop
                z = S @ z
                if _left(m, r, z):
                    break
            else:
                pytest.fail(f"tick {t0}: the scan never leaves {r}")
            assert tick == t0 + j, (k, r)
            np.testing.assert_allclose(z_event, z, rtol=1e-9, atol=1e-12 * (1 + np.max(np.abs(z))))
            checked += 1
    assert checked >= 10, checked                 # the scenario really switches, many times
