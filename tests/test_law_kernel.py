"""The control law's compiled tick (labrig/control/_law.c) against the law's Python and numpy path:
the same command, rates, y and phase, bit for bit, on every law the loop runs (issue 18).

The reference is the same ControlLaw with its compiled tick switched off (``_kernel_step = None``:
what ``LABRIG_LAW_KERNEL=numpy`` or an unbuilt extension gives), fed the same measurements.
"""

from __future__ import annotations

import numpy as np
import pytest

from labrig import config
from labrig.control import law as law_mod
from labrig.control.law import ControlLaw, LawOptions, design_for
from labrig.control.phases import Phase, PhaseCode

compiled = law_mod._kernel() is not None
needs_kernel = pytest.mark.skipif(not compiled, reason=law_mod.kernel_status())

LAWS = {
    "design": LawOptions(),
    "design-no-rates": LawOptions(velocity_gains=False),
    "table2": LawOptions(gains="table2"),
    "paper": LawOptions(gains="paper"),
    "paper-critical": LawOptions(gains="paper-critical"),
    "paper-shaping": LawOptions(gains="paper", torque_shaping=True),
    "design-shaping": LawOptions(torque_shaping=True),
    "time-varying": LawOptions(gains="table2", time_varying=True),
    "angle-only": LawOptions(feedback="angle"),
}
# the phases each law's ticks pass through over 1.4 t_f (the schedule's three; shaping's one)
EXPECTED_PHASES = {name: {Phase.CONST} for name in LAWS}
EXPECTED_PHASES.update({"paper-shaping": {Phase.SHAPING}, "design-shaping": {Phase.SHAPING},
                        "time-varying": {Phase.TV, Phase.FF, Phase.CONST}})


def _pair(rig: str, opts: LawOptions, dt: float = 1e-3) -> tuple[ControlLaw, ControlLaw]:
    cfg = config.with_gains(config.load(rig), opts.gains)
    d = design_for(cfg, opts)
    fast, ref = ControlLaw(d, dt, opts), ControlLaw(d, dt, opts)
    ref._kernel_step = None
    return fast, ref


def _state(law: ControlLaw) -> tuple:
    rf = law.rates
    return (law.u, law.phase, law.phase_code, list(rf._rate), list(rf._prev), law._y.tobytes(),
            None if law.mu is None else law.mu.tobytes())


def test_kernel_status_names_the_path():
    status = law_mod.kernel_status()
    assert status.startswith("compiled (") if compiled else status.startswith("numpy (")


@needs_kernel
@pytest.mark.parametrize("rig", ["solar-panel", "steel-beam"])
@pytest.mark.parametrize("name", list(LAWS))
def test_compiled_tick_is_the_numpy_path_bit_for_bit(rig, name):
    if name == "paper-critical" and rig == "steel-beam":
        pytest.skip("the steel beam's rig file has no Table 3 critically damped gains")
    fast, ref = _pair(rig, LAWS[name])
    assert fast._kernel_step is not None
    rng = np.random.default_rng(18)
    n = fast.n_e
    e0 = (rng.standard_normal(n) * 1e-3).tolist()
    fast.reset(e0)
    ref.reset(e0)
    # a slew's worth of ticks through every phase of the schedule (t past t_f: the frozen end)
    t_f = fast.d.cfg.controller.slew_time
    ticks = int(1.4 * t_f / fast.dt)
    seen = set()
    for k in range(ticks):
        e = (rng.standard_normal(n) * 10.0 ** rng.integers(-6, 1)).tolist()
        t = k * fast.dt
        u_fast, u_ref = fast.step(t, list(e)), ref.step(t, list(e))
        assert type(u_fast) is type(u_ref)
        assert float(u_fast).hex() == float(u_ref).hex(), (k, u_fast, u_ref)
        assert _state(fast) == _state(ref), k
        # the recorded code is the phase's (PhaseCode by the phase's name), kept with it
        assert fast.phase_code == int(PhaseCode[fast.phase.name]), k
        seen.add(fast.phase)
    assert seen == EXPECTED_PHASES[name]


def test_phase_code_follows_the_phase_however_it_is_set():
    fast, _ = _pair("steel-beam", LAWS["time-varying"])
    assert fast.phase is Phase.CONST and fast.phase_code == 0
    for phase in (Phase.TV, Phase.FF, Phase.SHAPING, Phase.CONST):
        fast.phase = phase
        assert fast.phase is phase and fast.phase_code == int(PhaseCode[phase.name])


@needs_kernel
def test_off_the_plain_case_the_python_path_runs_and_agrees():
    fast, ref = _pair("solar-panel", LAWS["design"])
    n = fast.n_e
    fast.reset([0.0] * n)
    ref.reset([0.0] * n)
    # an array, numpy floats, ints and a list the filter's state does not fit: each is the
    # reference path's (whatever it computes, or raises), and the tick after it is plain again
    inputs = [np.full(n, 1e-3), [np.float64(2e-3)] * n, [1] * n, [3e-3] * n]
    for k, e in enumerate(inputs):
        u_fast, u_ref = fast.step(k * 1e-3, e), ref.step(k * 1e-3, e)
        assert float(u_fast).hex() == float(u_ref).hex(), k
        assert _state(fast) == _state(ref), k
    with pytest.raises(ValueError):
        fast.step(0.004, [1e-3] * (n + 1))
    with pytest.raises(ValueError):
        ref.step(0.004, [1e-3] * (n + 1))


@needs_kernel
def test_the_compiled_step_touches_nothing_when_it_declines():
    kernel = law_mod._kernel()
    g = np.arange(8.0)
    y = np.zeros(8)
    rate, prev = [0.1, 0.2, 0.3, 0.4], [1.0, 2.0, 3.0, 4.0]
    for e, gg, yy in [([1.0, 2.0, 3, 4.0], g, y),          # an int among the floats
                      ([1.0, 2.0, 3.0], g, y),             # another length
                      ([1.0, 2.0, 3.0, 4.0], g[:6], y),    # g of another length
                      ([1.0, 2.0, 3.0, 4.0], g.astype(np.float32), y),
                      ([1.0, 2.0, 3.0, 4.0], g, np.zeros(8)[::1].copy().reshape(2, 4)[0]),
                      ([1.0, 2.0, 3.0, 4.0], g, bytes(64))]:  # y not writable
        r, p = list(rate), list(prev)
        before = yy.tobytes() if isinstance(yy, np.ndarray) else yy
        assert kernel.step(gg, 0.5, 2.0, r, p, e, yy) is None
        assert r == rate and p == prev
        assert (yy.tobytes() if isinstance(yy, np.ndarray) else yy) == before
    r = [0.1, 0.2, 0.3, 0.4]
    assert kernel.step(g, 0.5, 2.0, r, r, [1.0] * 4, y) is None    # the state lists aliased
    e = [1.0, 2.5, -3.0, 4.0]
    r, p = list(rate), list(prev)
    u = kernel.step(g, 0.5, 2.0, r, p, e, y)
    want = [0.5 * a + 2.0 * (x - b) for a, x, b in zip(rate, e, prev)]
    assert r == want and p == e and y.tolist() == e + want
    assert u == float(g.dot(np.array(e + want)))
