"""The rig file's ``sim:`` section → a validated, frozen :class:`SimConfig`.

The section describes the *simulated* rig only: the truth model (more modes than the design,
always coupled), the nonlinearities the paper leaves out (each switchable), the "true" sensor
constants that calibration has to find, noise, and injected faults. The design model never reads
it. Validation uses :func:`labrig.config.schema.build`, so a bad key reads like every other rig-file
error: ``steel-beam.yaml: sim.backlash.gap must be > 0, got -0.1`` (ConfigError, exit 2).

This module imports only :mod:`labrig.config.schema`, :mod:`labrig.errors` and the fault schema
(:mod:`labrig.config.faults`) — never ``labrig.config``: it checks a section against a rig typed as
the :class:`RigFile` protocol, so ``labrig.config`` may import it to validate ``sim:`` at load
without an import cycle.

Defaults (no ``sim:`` section) are a *clean* simulated rig: 6 truth modes, motor with back-EMF and
gear drag, no structural damping, no backlash, friction, drag, noise or offsets, 16-bit
converters. The shipped rig files switch the realistic effects on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

from labrig.config.faults import KINDS, Fault
from labrig.config.schema import build, spec
from labrig.errors import ConfigError


class RigFile(Protocol):
    """The parts of a rig (``labrig.config.RigConfig``) that a ``sim:`` section is checked against:
    the protocol, not the class, because ``labrig.config`` imports this module to validate the
    section at load."""

    source: str
    sim: Any
    n_gauges: int
    beam: Any
    motor: Any
    signal_chain: Any
    limits: Any
    wiring: Any


# Bounds of the sim: section (each check states its bound). The simulator's cost per sample grows
# with the truth modes (~4 ms a sample at 30: not a rig that runs at 1 kHz), its memory with the
# substeps and drag points; the physical values stay where double precision keeps the physics sane.
MAX_TRUTH_MODES = 24
MAX_SENSORS = 16            # the pot and the gauges (labrig.config.MAX_GAUGES + 1)
MAX_FAULTS = 64
MAX_ANGLE = 2 * math.pi


@dataclass(frozen=True, kw_only=True)
class MotorSim:
    """The geared DC motor as simulated (Eqs. 14–18)."""

    connected: bool = spec(True, doc="armature wired to the amplifier; false = disconnected: no "
                                     "drive, no back-EMF (a test switch for free vibration)")
    gear_drag: bool = spec(True, doc="gear-train viscous drag c_v (Eq. 18)")
    armature_current: bool = spec(False, doc="integrate L_a di_a/dt = e_a − R_a i_a − k_b N_g θ̇_m "
                                             "(Eq. 14) instead of neglecting L_a/R_a")
    brake_torque: float = spec(20.0, check="nonneg", hi=1e4,
                               doc="holding torque of the spring-applied brake at the output "
                                   "shaft, N·m")


@dataclass(frozen=True, kw_only=True)
class Backlash:
    """Gear backlash: a dead zone between the motor side and the hub side of the output shaft."""

    enabled: bool = spec(False)
    gap: float = spec(0.0035, check="positive", hi=0.5,
                      doc="total width of the dead zone at the output shaft, rad")
    restitution: float = spec(0.0, check="nonneg",
                              doc="coefficient of restitution of a tooth impact, [0, 1)")

    def validate(self, src: str, prefix: str) -> None:
        if self.restitution >= 1.0:
            raise ConfigError(src, f"{prefix}.restitution",
                              "must be < 1 (an impact cannot gain energy)",
                              self.restitution)


@dataclass(frozen=True, kw_only=True)
class Friction:
    """Coulomb friction on the motor side of the gear train (output-shaft units)."""

    enabled: bool = spec(False)
    torque: float = spec(1.0, check="nonneg", hi=1e4,
                         doc="Coulomb (and breakaway) torque, N·m at the output shaft")


@dataclass(frozen=True, kw_only=True)
class Drag:
    """Quadratic air drag on the beam: −½ ρ_air C_d w |v| v per unit length, v(x) = xθ̇ + ẏ.

    With ``kc_coefficient`` set, C_d depends on how the air moves past each point: a plate
    oscillating in still air sees an oscillatory flow whose drag coefficient grows as the
    Keulegan–Carpenter number KC = 2πA/w falls (sharp edges shed a vortex every half cycle;
    C_d ∝ KC^(−1/3) at low KC, Graham 1980). Each quadrature point's KC is taken from the stroke of
    its last completed half cycle (A = half the travel between velocity reversals), and
    C_d = clip(kc_coefficient · KC^(−1/3), Cd, Cd_max); ``Cd`` (the steady-flow value) holds until
    the first reversal and wherever the strokes are long (a slew).
    """

    enabled: bool = spec(False)
    rho_air: float = spec(1.204, check="positive", hi=2000.0, doc="air density, kg/m³")
    Cd: float = spec(1.98, check="positive", hi=100.0,
                     doc="steady-flow drag coefficient of the section (flat plate, normal flow)")
    width: float | None = spec(None, check="positive", hi=10.0,
                               doc="beam width facing the flow, m (required when enabled)")
    points: int = spec(16, check="positive", hi=256, doc="Gauss–Legendre points along the beam")
    kc_coefficient: float | None = spec(None, check="positive", hi=1e3,
                                        doc="a in C_d = a·KC^(−1/3) for oscillatory flow "
                                            "(None: C_d = Cd always)")
    Cd_max: float = spec(20.0, check="positive", hi=1e3,
                         doc="upper bound of the oscillatory-flow C_d (very short strokes)")
    kc_min: float = spec(0.2, check="positive", hi=1e3,
                         doc="a velocity reversal counts only after a stroke of KC ≥ this")

    def validate(self, src: str, prefix: str) -> None:
        if self.enabled and self.width is None:
            raise ConfigError(src, f"{prefix}.width", "is required when drag is enabled",
                              show_value=False)


@dataclass(frozen=True, kw_only=True)
class SimConfig:
    """The ``sim:`` section. Per-sensor lists are ordered pot, then the gauges; one entry = all."""

    seed: int = spec(0, check="nonneg", hi=2**63 - 1,
                     doc="seed of every random draw (noise, drift)")
    sample_rate: float = spec(1000.0, check="positive", lo=10.0, hi=20_000.0,
                              doc="device sample clock, Hz")
    truth_modes: int = spec(6, check="positive", hi=MAX_TRUTH_MODES,
                            why="the simulator's cost per sample",
                            doc="cantilever modes in the truth model")
    substeps: int = spec(1, check="positive", hi=64,
                         doc="steps per sample while a nonlinearity is on (a power of 2)")
    event_bisections: int = spec(10, check="nonneg", hi=24,
                                 doc="halvings that locate a switching event (T/2^k resolution)")
    modal_damping: list[float] = spec([0.0], check="nonneg", hi=1.0, min_len=1,
                                      max_len=MAX_TRUTH_MODES,
                                      doc="structural ζ_i per truth mode (one value = all)")
    initial_angle: float = spec(0.0, lo=-MAX_ANGLE, hi=MAX_ANGLE, doc="hub angle at power-up, rad")
    motor: MotorSim = field(default_factory=MotorSim)
    backlash: Backlash = field(default_factory=Backlash)
    friction: Friction = field(default_factory=Friction)
    drag: Drag = field(default_factory=Drag)
    true_c_p: float | None = spec(None, check="positive", lo=1e-4, hi=1e4,
                                  doc="true pot factor, MU/rad (None = signal_chain.c_p)")
    true_c_s: list[float] | None = spec(None, check="positive", lo=1e-4, hi=1e4,
                                        max_len=MAX_SENSORS,
                                        doc="true strain factors, V/strain at the bridge "
                                            "(None = nominal)")
    pot_null: float = spec(0.0, lo=-MAX_ANGLE, hi=MAX_ANGLE,
                           doc="angle where the pot bridge reads 0 V (the reference pot), rad")
    offsets: list[float] = spec([0.0], min_len=1, max_len=MAX_SENSORS,
                                doc="amplifier offsets, V at the ADC")
    noise: list[float] = spec([0.0], check="nonneg", hi=10.0, min_len=1, max_len=MAX_SENSORS,
                              doc="white noise σ, V at the ADC")
    drift: list[float] = spec([0.0], check="nonneg", hi=10.0, min_len=1, max_len=MAX_SENSORS,
                              doc="σ of the slow offset drift (Gauss–Markov), V at the ADC")
    drift_time: float = spec(100.0, check="positive", lo=1e-3, hi=1e6,
                             doc="correlation time of the drift, s")
    quantization: bool = spec(True, doc="quantize the ADC and the DAC (false: range clipping only)")
    dac_bits: int = spec(16, check="positive", lo=2, hi=32, doc="motor-command DAC resolution")
    amp_rail: float = spec(9.9, check="positive",
                           doc="conditioning amplifiers saturate at ±this, V")
    faults: list[Fault] = spec([], max_len=MAX_FAULTS, doc="faults injected at given sim times")

    def validate(self, src: str, prefix: str) -> None:
        s = self.substeps
        if s & (s - 1):
            raise ConfigError(src, f"{prefix}.substeps", "must be a power of 2 (1, 2, 4, ...)", s)
        for i, f in enumerate(self.faults):
            _check_fault_sizes(f, src, f"{prefix}.faults[{i}]")


# A fault's times and counts (labrig.sim.faults checks what each kind uses): bounded like every
# size.
# The simulator lives through each dropped sample (~50 µs of physics each): 10 000 is half a second.
_FAULT_BOUNDS = {"at": 1e6, "duration": 1e6, "sigma": 100.0, "delay": 1e3, "count": 10_000}


def _check_fault_sizes(f: Fault, src: str, where: str) -> None:
    for name, hi in _FAULT_BOUNDS.items():
        v = getattr(f, name)
        if v is not None and v > hi:
            raise ConfigError(src, f"{where}.{name}", f"must be <= {hi:g}", v)
    if f.volts is not None and abs(f.volts) > 1e3:
        raise ConfigError(src, f"{where}.volts", "must be within [-1000, 1000]", f.volts)


def _per(values: list[float], n: int, src: str, key: str, what: str) -> list[float]:
    if len(values) == 1:
        return [float(values[0])] * n
    if len(values) != n:
        raise ConfigError(src, key, f"must have 1 or {n} entries ({what})", values)
    return [float(v) for v in values]


@dataclass(frozen=True)
class Resolved:
    """A SimConfig with the per-sensor lists expanded against one rig (what the sim runs on)."""

    sim: SimConfig
    modal_damping: tuple[float, ...]
    true_c_p: float                 # MU/rad
    true_c_s: tuple[float, ...]     # V/strain at the bridge, per gauge
    offsets: tuple[float, ...]      # per sensor: pot, gauges (V at the ADC)
    noise: tuple[float, ...]
    drift: tuple[float, ...]


def sim_config(cfg: RigFile, section: Any = None) -> SimConfig:
    """Validate a rig's ``sim:`` section (``cfg.sim``, or ``section`` if given).

    Accepts the raw mapping (``RigConfig.sim`` is a dict today) or an already built SimConfig.
    Raises ConfigError naming ``sim.<key>`` on any problem, including cross-checks against the rig.
    """
    data = cfg.sim if section is None else section
    src = cfg.source
    if isinstance(data, SimConfig):
        sim = data
    else:
        sim = build(SimConfig, {} if data is None else data, "sim", src)
    resolve(cfg, sim)   # the cross-checks
    return sim


def resolve(cfg: RigFile, sim: SimConfig, src: str | None = None) -> Resolved:
    """Cross-check ``sim`` against the rig and expand its per-sensor lists (ConfigError if wrong).

    ``src`` names the file in messages (default ``cfg.source``; pass it when calling from
    ``RigConfig.validate``, before the source is set)."""
    src = cfg.source if src is None else src
    n_g = cfg.n_gauges
    n_s = 1 + n_g
    chain = cfg.signal_chain
    zeta = _per(sim.modal_damping, sim.truth_modes, src, "sim.modal_damping", "one per truth mode")
    offsets = _per(sim.offsets, n_s, src, "sim.offsets", "pot then one per gauge")
    noise = _per(sim.noise, n_s, src, "sim.noise", "pot then one per gauge")
    drift = _per(sim.drift, n_s, src, "sim.drift", "pot then one per gauge")
    for i, v in enumerate(offsets):
        if abs(v) >= sim.amp_rail:
            raise ConfigError(src, f"sim.offsets[{i if len(sim.offsets) > 1 else 0}]",
                              f"must lie inside the amplifier rail ±{sim.amp_rail:g} V", v)
    if sim.true_c_s is not None and len(sim.true_c_s) != n_g:
        raise ConfigError(src, "sim.true_c_s", f"must have one entry per gauge ({n_g})",
                          sim.true_c_s)
    if sim.amp_rail > chain.adc_range:
        raise ConfigError(src, "sim.amp_rail",
                          f"must be <= signal_chain.adc_range ({chain.adc_range:g} V)",
                          sim.amp_rail)
    if sim.drag.enabled and sim.drag.points < 2:
        raise ConfigError(src, "sim.drag.points", "must be >= 2", sim.drag.points)
    if sim.drag.enabled:
        # The stepper holds the drag force explicitly over a sample (labrig.sim.stepper: drag is
        # weak). Its damping rate ρ_air·C_d·w·|v|/ρ at the tip's top speed (the motor's no-load
        # speed at limits.motor_voltage) must stay below the sample rate, or the simulated beam
        # blows up (a 3-g/m panel 0.64 m wide: NaN within 0.1 s). The shipped panel's is 55 times
        # below.
        d, m = sim.drag, cfg.motor
        tip_speed = cfg.beam.length * cfg.limits.motor_voltage / (m.k_b * m.N_g)
        cd = max(d.Cd, d.Cd_max) if d.kc_coefficient is not None else d.Cd
        rate = d.rho_air * cd * d.width * tip_speed / cfg.beam.rho
        if not rate < sim.sample_rate:
            raise ConfigError(src, "sim.drag",
                              f"is too strong for this beam: its damping rate at the tip's top "
                              f"speed ({tip_speed:.3g} m/s) must be below sim.sample_rate "
                              f"({sim.sample_rate:g} Hz) for the simulator (beam.rho "
                              f"{cfg.beam.rho:.3g} kg/m, width {d.width:g} m, C_d up to {cd:g})",
                              f"{rate:.3g} 1/s")
    w = cfg.wiring
    n_ai = 1 + max(w.pot_channel, *w.strain_channels)
    for i, f in enumerate(sim.faults):
        key = f"sim.faults[{i}].channel"
        if f.channel is not None and f.channel >= n_ai:
            raise ConfigError(src, key, f"must be an analog input of the rig (0..{n_ai - 1})",
                              f.channel)
        if f.kind == "open_bridge" and f.channel not in w.strain_channels:
            raise ConfigError(src, key, f"must be a strain-gauge channel ({w.strain_channels})",
                              f.channel)
    return Resolved(
        sim=sim, modal_damping=tuple(zeta),
        true_c_p=float(chain.c_p if sim.true_c_p is None else sim.true_c_p),
        true_c_s=tuple(float(v) for v in (chain.c_s if sim.true_c_s is None else sim.true_c_s)),
        offsets=tuple(offsets), noise=tuple(noise), drift=tuple(drift),
    )


def check_fault(cfg: RigFile, fault: Fault, src: str = "inject") -> Fault:
    """Validate a programmatic Fault (``RigSim.inject``) as if it were in the rig file."""
    if not isinstance(fault, Fault):
        raise ConfigError(src, "fault", "must be a labrig.sim.Fault", fault)
    if fault.kind not in KINDS:
        raise ConfigError(src, "fault.kind", "must be one of " + ", ".join(KINDS), fault.kind)
    fault.validate(src, "fault")
    if fault.at < 0:
        raise ConfigError(src, "fault.at", "must be >= 0", fault.at)
    for name in ("duration", "sigma", "delay"):
        v = getattr(fault, name)
        if v is not None and v <= 0:
            raise ConfigError(src, f"fault.{name}", "must be > 0", v)
    if isinstance(fault.count, bool) or not isinstance(fault.count, int) or fault.count < 1:
        raise ConfigError(src, "fault.count", "must be an integer >= 1", fault.count)
    w = cfg.wiring
    n_ai = 1 + max(w.pot_channel, *w.strain_channels)
    if fault.channel is not None and (isinstance(fault.channel, bool)
                                      or not isinstance(fault.channel, int)
                                      or not 0 <= fault.channel < n_ai):
        raise ConfigError(src, "fault.channel",
                          f"must be an analog input of the rig (0..{n_ai - 1})",
                          fault.channel)
    if fault.kind == "open_bridge" and fault.channel not in w.strain_channels:
        raise ConfigError(src, "fault.channel",
                          f"must be a strain-gauge channel ({w.strain_channels})",
                          fault.channel)
    if fault.switch is not None and fault.switch not in ("low", "high"):
        raise ConfigError(src, "fault.switch", "must be one of low, high", fault.switch)
    _check_fault_sizes(fault, src, "fault")
    return fault


__all__ = ["Backlash", "Drag", "Friction", "MotorSim", "Resolved", "RigFile", "SimConfig",
           "check_fault", "resolve", "sim_config"]


def nominal_sensors(section: dict | None, **extra: Any) -> dict:
    """A copy of a ``sim:`` mapping whose sensors read exactly as the rig file's nominal chain says:
    true constants equal to nominal, no offsets, no drift — what a perfect calibration would give.
    For slews that are about the control law, not about calibration. ``extra`` overrides keys."""
    sim = dict(section or {})
    for k in ("true_c_p", "true_c_s"):
        sim.pop(k, None)
    sim.update(offsets=[0.0], drift=[0.0], **extra)
    return sim
