"""The sampled control law of Eq. 43 as the loop runs it: one ``step`` per tick, pure numerics.

u = g_ss·y + g(t)·y + g_s(t)·ψ                                         (Eq. 43)

with y = (e, ė), u the analog computer's output in machine units (armature e_a = κu), e measured
from the target (the reference pot nulls at the target, so ψ = 0 and only the constant and the
Z_m⁻¹ terms act; ``GainSchedule`` documents the frozen-multiplier end). Options:

* ``gains`` (``labrig.config.GAINS_CHOICES``): ``"design"`` uses labrig's Eq. 43 gains for the
  rig file's own weights (its default law); ``"table2"`` the same design with Table 2's weights
  (the caller designs it on ``labrig.config.with_gains(cfg, "table2")``, and the law checks it
  was); ``"paper"`` Table 3's gains (on e, no rate gains) — the gains the experiment ran in
  Figs. 4, 5 and 7; ``"paper-critical"`` Table 3's critically damped gains (Fig. 6).
* ``time_varying`` adds g(t) (and after the freeze −R⁻¹BᵀΦᵀμ). Needs a designed law.
* ``torque_shaping``: the command is a first-order state u̇ = a·u + g_y·y (a = the torque-shaping
  constant, Table 3: −6.5 1/s), advanced exactly over each sample (zero-order hold on y). With
  the paper's gains the paper's words are taken literally (Fig. 7: "the control gains are the same
  as those used in case 2 with the addition of a torque shaping constant", the constant being "the
  gain coefficient for the state e_a ... in the closed-loop torque state equation"):
  u̇ = a·u + g·e with g Table 3's case-2 gains. Its DC gain is g/|a|; docs/reproduction.md.

``phase`` says which of these a tick computed (labrig.control.phases: ``Phase``), and
``phase_code`` is the integer the recording's ``phase`` column holds (``PhaseCode``).

Rates ė come from a filtered derivative, not an observer: ė ≈ s/(1 + s/ω_c) e with ω_c = 2π f_c,
f_c = ``controller.rate_cutoff_hz``. An observer would rest on the design model, which the real
rig (and the simulated one: 6 modes, backlash, drag) does not obey; the derivative needs no model.
Its bandwidth is the spillover guard: rates are fed back only where the 3-mode design model holds.
At 50 Hz the panel's rate gains destabilise its 4th truth mode (13 Hz, outside the model) and the
time-varying law's large rate gains amplify the strain noise into the voltage clamp; the shipped
rigs use 5 Hz (docs/slew.md). Discretised by Tustin.
"""

from __future__ import annotations

import array
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from labrig.config import DESIGNED_GAINS, GAINS_CHOICES, RigConfig
from labrig.control.design import Design, design, feedback_mask, output_mask
from labrig.control.phases import PHASE_CODES, Phase, PhaseCode
from labrig.numeric import numpy_openblas

__all__ = ["ControlLaw", "LawOptions", "Phase", "PhaseCode", "RateFilter"]

# The phases as module constants: step() sets and compares them every tick, and a global is
# read faster than an enum class's attribute.
_CONST, _TV, _FF, _SHAPING = Phase.CONST, Phase.TV, Phase.FF, Phase.SHAPING

KERNEL_ENV = "LABRIG_LAW_KERNEL"    # "numpy": the law's Python and numpy path, whatever is built
_DDOT = "scipy_cblas_ddot64_"       # numpy >= 2's wheels: OpenBLAS as scipy-openblas64 (ILP64)
_kernel_state: tuple[object | None, str] | None = None


def _kernel_check(law) -> str | None:
    """The compiled tick against the Python and numpy path on deterministic values of the sizes a
    law has (2–16 measurements): None if bit for bit, else what differed."""
    for n in (1, 2, 3, 4, 5, 6, 8):
        g = np.sin(np.arange(2 * n) * 0.913 + n) * 3e2
        e = (np.cos(np.arange(n) * 1.7 + n) * 1e-3).tolist()
        rate = (np.sin(np.arange(n) * 2.3) * 1e-2).tolist()
        prev = (np.cos(np.arange(n) * 0.37) * 1e-3).tolist()
        a, b = 0.9690674351, 30.9325648
        y = array.array("d", bytes(16 * n))
        r2, p2 = list(rate), list(prev)
        u = law.step(g, a, b, r2, p2, list(e), y)
        want_rates = [a * r + b * (x - p) for r, x, p in zip(rate, e, prev)]
        want = float(g.dot(np.array(e + want_rates)))
        if u != want or r2 != want_rates or p2 != e or list(y) != e + want_rates:
            return f"the compiled law tick of {n} measurements differs from numpy's"
        if law.dot(g, np.array(e + want_rates)) != want:
            return f"a {2 * n}-vector dot through the binding differs from numpy's"
    return None


def _load_kernel() -> tuple[object | None, str]:
    if os.environ.get(KERNEL_ENV, "").strip().lower() == "numpy":
        return None, f"numpy (the reference path: {KERNEL_ENV}=numpy)"
    try:
        from labrig.control import _law
    except ImportError as exc:
        return None, f"numpy (the compiled law tick is not built: {exc})"
    lib = numpy_openblas()
    if lib is None:
        return None, "numpy (numpy's BLAS is not the OpenBLAS of its wheels: nothing to bind)"
    try:
        _law.bind(str(lib), _DDOT)
    except OSError as exc:
        return None, f"numpy (numpy's BLAS could not be bound: {exc})"
    bad = _kernel_check(_law)
    if bad is not None:
        return None, f"numpy ({bad})"
    return _law, f"compiled ({Path(_law.__file__).name}, BLAS {lib.name})"


def kernel_status() -> str:
    """Which path computes the law's tick in this process, and why: ``compiled (...)`` (the rate
    filter and g·y in labrig/control/_law.c, numpy's own ddot: the same bits) or ``numpy
    (...)``."""
    global _kernel_state
    if _kernel_state is None:
        _kernel_state = _load_kernel()
    return _kernel_state[1]


def _kernel():
    kernel_status()
    assert _kernel_state is not None
    return _kernel_state[0]


class RateFilter:
    """Band-limited derivative of a vector signal, Tustin-discretised: H(s) = ω_c s/(s + ω_c)."""

    def __init__(self, n: int, dt: float, cutoff_hz: float = 50.0) -> None:
        wc = 2 * np.pi * cutoff_hz
        k = 2.0 / dt
        self._a = (k - wc) / (k + wc)            # pole of the discrete filter
        self._b = wc * k / (k + wc)              # gain on (e_k − e_{k−1})
        # The state as lists of floats: one tick's filter is a handful of scalar operations, and
        # plain floats do them for less than the numpy calls on 4-element arrays would cost.
        self._prev = [0.0] * n
        self._rate = [0.0] * n
        self._primed = False

    def reset(self, e: np.ndarray) -> None:
        prev = np.array(e, dtype=float)
        self._prev = prev.tolist()
        self._rate = np.zeros_like(prev).tolist()
        self._primed = True

    def step(self, e: np.ndarray) -> np.ndarray:
        return np.array(self.step_list(np.array(e, dtype=float).tolist()))

    def step_list(self, e: list[float]) -> list[float]:
        """:meth:`step` on a list of floats, returning a list (the loop's path: no arrays).

        Element by element the same IEEE operations, in the same order, as the array expression
        a·rate + b·(e − prev), so the rates are bit for bit those of numpy's arithmetic."""
        if not self._primed:
            self.reset(e)
            return list(self._rate)
        prev = self._prev
        if len(e) != len(prev):                 # numpy's broadcasting (and its error) decides
            rate = (self._a * np.array(self._rate)
                    + self._b * (np.array(e, dtype=float) - np.array(prev))).tolist()
        else:
            a, b = self._a, self._b
            rate = [a * r + b * (x - p) for r, x, p in zip(self._rate, e, prev)]
        self._rate = rate
        self._prev = e[:]                       # the caller's list may be reused
        return rate[:]


@dataclass(frozen=True)
class LawOptions:
    feedback: str = "all"
    gains: str = "design"           # labrig.config.GAINS_CHOICES
    time_varying: bool = False
    torque_shaping: bool = False
    velocity_gains: bool | None = None     # None: the design's (controller.velocity_gains)
    rate_cutoff_hz: float | None = None    # None: the rig file's controller.rate_cutoff_hz


def design_for(cfg: RigConfig, opts: LawOptions) -> Design:
    """The design a law of ``opts`` runs on, as ``labrig slew`` makes it (and the sweep and the
    reproduction, the same slew): the torque-shaping design (Eq. 28 augmented) only for labrig's
    designed gains — Table 3's are shaped by the paper's closed-loop torque equation on the plain
    design. ``cfg`` is the rig file as the gains need it (labrig.config.with_gains)."""
    return design(cfg, torque_shaping=opts.torque_shaping and opts.gains in DESIGNED_GAINS,
                  velocity_gains=opts.velocity_gains)


class ControlLaw:
    """Eq. 43 on a fixed sample grid. ``step(t, e)`` returns u (MU) for the tick at time t (s from
    the start of the slew) given e (the measurement from the target, paper units)."""

    def __init__(self, d: Design, dt: float, opts: LawOptions) -> None:
        if opts.gains not in GAINS_CHOICES:
            raise ValueError(f"gains must be one of {', '.join(GAINS_CHOICES)}, got "
                             f"{opts.gains!r}")
        designed = opts.gains in DESIGNED_GAINS
        if opts.time_varying and opts.torque_shaping:
            raise ValueError("the time-varying law and torque shaping cannot be combined "
                             "(the schedule is designed for the plant without the torque state)")
        if opts.time_varying and not designed:
            raise ValueError("the time-varying law needs the design's gains (--gains design "
                             "or table2)")
        if opts.gains == "table2":
            w, ctl = d.cfg.paper.weights, d.cfg.controller
            if not w.Q or list(ctl.Q) != list(w.Q) or ctl.R != w.R:
                # A law called table2 that ran other weights would mislabel its recording.
                raise ValueError("--gains table2 needs a design made with Table 2's weights "
                                 "(labrig.config.with_gains(cfg, 'table2'): paper.weights)")
        self.d, self.dt, self.opts = d, dt, opts
        n_e = d.n_e
        self.n_e = n_e
        pos = feedback_mask(opts.feedback, n_e - 1)
        if opts.velocity_gains is None:     # Table 3 has none; the design's as the rig file says
            velocity = d.velocity_gains and designed
        else:
            velocity = bool(opts.velocity_gains)
        if velocity and not designed:
            raise ValueError("Table 3 has no rate gains: velocity gains need designed gains "
                             "(--gains design or table2)")
        self.mask = output_mask(opts.feedback, n_e - 1, velocity)
        if not designed:
            key = "gains" if opts.gains == "paper" else "critically_damped.gains"
            g = np.asarray(d.cfg.paper.gains if opts.gains == "paper"
                           else d.cfg.paper.critically_damped.gains, dtype=float)
            if g.size != n_e:
                raise ValueError(f"the rig file has no Table 3 gains for {n_e} measurements "
                                 f"(paper.{key})")
            self.g = np.concatenate([g * pos, np.zeros(n_e)])
        else:
            self.g = d.g_ss * self.mask
        self.shaping = None
        self.torque: tuple[float, np.ndarray] | None = None     # (a, g_y) of u̇ = a·u + g_y·y
        if opts.torque_shaping:
            a = d.cfg.controller.torque_shaping.constant
            if not designed:
                gy = self.g                           # u̇ = a·u + g·e: case 2's gains, Fig. 7's text
            else:
                if d.torque is None:
                    raise ValueError("torque shaping needs a design made with "
                                     "torque_shaping=True")
                a = d.torque.constant
                gy = d.torque.g_y * self.mask
            self.torque = (float(a), gy)
            phi = np.exp(a * dt)
            self.shaping = (phi, (phi - 1.0) / a * gy)   # u_{k+1} = φ u_k + (φ−1)/a · g_y·y_k
        self.schedule = d.gain_schedule(dt=dt) if opts.time_varying else None
        cutoff = opts.rate_cutoff_hz
        if cutoff is None:
            cutoff = d.cfg.controller.rate_cutoff_hz
        self.rates = RateFilter(n_e, dt, cutoff)
        # step's y = (e, ė): a numpy view of doubles the step overwrites in place (an array
        # slice assignment is one copy; nothing keeps y past the step).
        self._y_doubles = array.array("d", bytes(16 * n_e))
        self._y = np.frombuffer(self._y_doubles, dtype=np.float64)
        # The compiled tick (labrig/control/_law.c; kernel_status() says why or why not), or None:
        # the Python and numpy path. The same bits either way (checked once a process).
        kernel = _kernel()
        self._kernel_step = kernel.step if kernel is not None else None
        self.u = 0.0
        self.mu = None
        self._phase: Phase = _CONST
        self.phase_code = PHASE_CODES[_CONST]   # kept with the phase (the row reads it a tick)

    def reset(self, e0: np.ndarray) -> None:
        self.rates.reset(e0)
        self.u = 0.0
        self.mu = None

    def step(self, t: float, e: np.ndarray | list[float]) -> float:
        shaping = self.shaping
        dot = None
        kernel = self._kernel_step
        if kernel is not None and type(e) is list and self.rates._primed:
            # The rate filter, y = (e, ė) into y's memory and the product below, compiled (the
            # same operations on the same doubles; None: something off the plain case).
            rf = self.rates
            dot = kernel(self.g if shaping is None else shaping[1], rf._a, rf._b, rf._rate,
                         rf._prev, e, self._y_doubles)
        y = self._y
        if dot is None:
            y = self._fill_y(e)
            # ndarray.dot, not @: for two vectors both are numpy's DOUBLE_dot (the same sum, bit
            # for bit), and the method skips the matmul ufunc's dispatch (a third of the cost).
            dot = float((self.g if shaping is None else shaping[1]).dot(y))
        if shaping is not None:
            u = self.u                                 # the command state holds over this sample
            self.u = shaping[0] * self.u + dot         # φ u_k + (φ−1)/a · g_y·y_k
            if self._phase is not _SHAPING:
                self.phase = _SHAPING
            return u
        u = dot
        if self.schedule is not None:
            phase, k = self.schedule.phase(t)
            if phase is not self._phase:
                self.phase = phase
            if phase == _TV:
                u += float(self.schedule.g[k, 0] @ y)
            elif phase == _FF:
                if self.mu is None:                    # freeze the terminal multiplier (ψ = 0)
                    C = self.d.C                       # once per slew: the state behind y
                    if C.shape[0] == C.shape[1]:
                        x = np.linalg.solve(C, y)
                    else:
                        x = np.linalg.lstsq(C, y, rcond=None)[0]
                    self.mu = self.schedule.mu_x @ x
                u -= float(self.schedule.Lff[k, 0] @ self.mu)
        return u

    def _fill_y(self, e: np.ndarray | list[float]) -> np.ndarray:
        """The rate filter's step and y = (e, ė) in Python and numpy (the compiled tick's
        reference): y's own memory, or a fresh array when y cannot take it."""
        # y = (e, ė) from floats: the same values np.concatenate would give, packed into the one
        # preallocated array (a struct pack is one call; nothing keeps y past this step).
        el = e if type(e) is list else np.array(e, dtype=float).tolist()
        rates = self.rates.step_list(el)
        try:
            self._y_doubles[:] = array.array("d", el + rates)   # y's memory, the same doubles
        except (BufferError, TypeError):      # another length (y cannot resize), or not floats
            return np.array(el + rates)
        return self._y

    @property
    def phase(self) -> Phase:
        """Which law this tick computed (``Phase``); ``phase_code`` is its recorded integer
        (``PhaseCode``'s value, as a plain int), kept with it."""
        return self._phase

    @phase.setter
    def phase(self, phase: Phase) -> None:
        self.phase_code = PHASE_CODES[phase]
        self._phase = phase
