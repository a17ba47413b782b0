"""Rig files: YAML → validated, typed configuration in SI units.

A rig file holds one physical rig (beam, motor, signal chain, controller weights, limits) and the
paper's own numbers for comparison. Every number is traceable to Tables 1–3 of the paper or to a
documented correction (docs/reproduction.md). Shipped rigs live in ``labrig/rigs/NAME.yaml`` and
are selected by name; any other rig is selected by path.

Units. Everything is SI except the two measurement scales that define the controller's output
vector e (Eq. 26) exactly as the paper does: ``c_p`` in analog-computer machine units per radian
and ``c_s`` in volts per unit strain at the bridge (Table 1). Those scales only fix the units of
e and of the gains; the volts the drivers read are converted with the physical chain below.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from labrig.config.can import Can
from labrig.config.schema import build, spec, to_dict
from labrig.errors import ConfigError
from labrig.formats import safe_yaml

RIGS_DIR = Path(__file__).parent.parent / "rigs"     # labrig/rigs, the shipped rig files

# Bounds of a rig file's values (each check states its bound in its message). They are far from any
# lab rig's values and keep what the numbers drive bounded and well-posed: array sizes and loop
# lengths (modes, channels, samples, seconds), the digital words of the serial protocol, and the
# conditioning of the model and of the Riccati design in double precision (a beam of 1e-308 m, a
# weight of 1e-300 are not rigs, and they end in overflow or a singular matrix, not in a result).
MAX_GAUGES = 15             # the pot and the gauges on at most 16 analog inputs
MAX_CHANNEL = 15            # analog input/output numbers 0..15
MAX_BIT = 31                # digital words are 32 bits on the wire (docs/serial-protocol.md)
MAX_MODES = 12              # assumed modes of the design: its cost grows as n³
MAX_ANGLE = 2 * math.pi     # rad: angles of a hub with limit switches, within a turn either way
NAME_CHARS = 64
_NAME_PUNCT = set(" ._+-")


@dataclass(frozen=True, kw_only=True)
class Beam:
    """The cantilevered beam (Eqs. 1–13, 22). Positions of the gauges as fractions of ℓ."""

    length: float = spec(check="positive", lo=0.01, hi=100.0, doc="ℓ, m")
    EI: float = spec(check="positive", lo=1e-4, hi=1e8, doc="bending rigidity, N·m²")
    rho: float = spec(check="positive", lo=1e-4, hi=1e4, doc="mass per unit length, kg/m")
    h: float = spec(check="positive", lo=1e-6, hi=0.5, doc="half-thickness (Eq. 22), m")
    gauges: list[float] = spec([0.0, 0.22, 0.5], check="fraction", min_len=1, max_len=MAX_GAUGES,
                               doc="strain-gauge positions x/ℓ")
    gauge_names: list[str] = spec([], max_len=MAX_GAUGES, item_len=32,
                                  doc="labels for the gauges (default: root, 0.22l, ...)")

    def validate(self, src: str, prefix: str) -> None:
        for i, g in enumerate(self.gauges):
            if not 0.0 <= g < 1.0:
                # ε = h y,xx vanishes at the free tip: a gauge there measures nothing.
                raise ConfigError(src, f"{prefix}.gauges[{i}]",
                                  "must lie on the beam, within [0, 1) of its length", g)
            if g in self.gauges[:i]:
                # Two gauges at one point read the same strain: Ĉ (Eq. 26) is singular, no
                # g = −K Ĉ⁻¹.
                raise ConfigError(src, f"{prefix}.gauges[{i}]",
                                  f"must differ from gauges[{self.gauges.index(g)}] "
                                  "(two gauges at one point measure one strain)", g)
        if self.gauge_names and len(self.gauge_names) != len(self.gauges):
            raise ConfigError(src, f"{prefix}.gauge_names",
                              f"must have {len(self.gauges)} entries (one per gauge)",
                              self.gauge_names)
        for i, label in enumerate(self.gauge_names):
            if not label.strip():
                raise ConfigError(src, f"{prefix}.gauge_names[{i}]", "must not be empty", label)

    @property
    def gauge_x(self) -> list[float]:
        """Gauge positions in metres."""
        return [g * self.length for g in self.gauges]

    @property
    def names(self) -> list[str]:
        if self.gauge_names:
            return list(self.gauge_names)
        return ["root" if g == 0 else f"{g:g}l" for g in self.gauges]


@dataclass(frozen=True, kw_only=True)
class Model:
    """Assumed-modes model options (Eqs. 6–20)."""

    n_modes: int = spec(3, check="positive", lo=1, hi=MAX_MODES,
                        doc="number of assumed cantilever modes n")
    coupling: str = spec("coupled", choices=("coupled", "decoupled"),
                         doc="decoupled grounds m[0, 1:] as the paper does for the steel beam")
    armature_current: bool = spec(False, doc="keep i_a as a state instead of neglecting L_a/R_a")


@dataclass(frozen=True, kw_only=True)
class Motor:
    """Geared DC motor (Eqs. 14–18, Table 1), SI at the motor shaft."""

    k_t: float = spec(check="positive", lo=1e-5, hi=100.0, doc="torque constant, N·m/A")
    k_b: float = spec(check="positive", lo=1e-5, hi=100.0, doc="back-EMF constant, V·s/rad")
    R_a: float = spec(check="positive", lo=1e-4, hi=1e4, doc="armature resistance, Ω")
    L_a: float = spec(check="positive", lo=1e-7, hi=10.0, doc="armature inductance, H")
    I_m: float = spec(check="positive", lo=1e-10, hi=100.0, doc="motor + gear-train inertia, kg·m²")
    N_g: float = spec(check="positive", lo=1e-2, hi=1e5, doc="overall gear ratio")
    c_v: float = spec(check="nonneg", hi=100.0,
                      doc="gear-train viscous drag at the motor shaft, N·m·s/rad")


@dataclass(frozen=True, kw_only=True)
class SignalChain:
    """Sensors, amplifiers and the analog-computer scale (Eqs. 21, 24; 'Discussion of Results')."""

    c_p: float = spec(check="positive", lo=1e-4, hi=1e4,
                      doc="pot conversion factor, machine units per rad (after the ×20 amp)")
    c_s: list[float] = spec(check="positive", lo=1e-4, hi=1e4, min_len=1, max_len=MAX_GAUGES,
                            doc="strain conversion per gauge, V per strain at the bridge")
    gauge_factor: float = spec(check="positive", lo=1e-2, hi=1e4, doc="G")
    bridge_excitation: float = spec(check="positive", lo=1e-3, hi=1e3, doc="e_i, V")
    pot_gain: float = spec(20.0, check="positive", lo=1e-3, hi=1e6)
    strain_gain: float = spec(100.0, check="positive", lo=1e-3, hi=1e6)
    motor_gain: float = spec(2.7, check="positive", lo=1e-3, hi=1e3,
                             doc="power-amplifier gain, armature V per DAC V")
    machine_unit: float = spec(10.0, check="positive", lo=1e-3, hi=1e3,
                               doc="volts per analog-computer machine unit")
    adc_bits: int = spec(16, check="positive", lo=2, hi=32, why="the converters the drivers model")
    adc_range: float = spec(10.0, check="positive", lo=1e-3, hi=1e3, doc="ADC input range ±V")
    dac_range: float = spec(10.0, check="positive", lo=1e-3, hi=1e3, doc="DAC output range ±V")

    @property
    def c_s_spec(self) -> float:
        """The specification value G·e_i/4 of Eq. 24, V per strain at the bridge."""
        return self.gauge_factor * self.bridge_excitation / 4.0

    @property
    def command_scale(self) -> float:
        """Armature volts per machine unit of controller output: 1 MU = machine_unit V, then
        ×motor_gain."""
        return self.machine_unit * self.motor_gain


@dataclass(frozen=True, kw_only=True)
class TorqueShaping:
    """Torque shaping (the paper's last case): e_a becomes a state, ė_a the input, penalised."""

    constant: float = spec(-6.5, check="negative", lo=-1e4, hi=-1e-3,
                           doc="closed-loop pole of the torque state, 1/s (Table 3)")


@dataclass(frozen=True, kw_only=True)
class Controller:
    """Optimal terminal controller weights and the slew (Eqs. 27–43, Table 2)."""

    Q: list[float] = spec(check="nonneg", hi=1e12, min_len=2, max_len=2 * (1 + MAX_GAUGES),
                          doc="diag of Q on (e, ė), Table 2")
    R: float = spec(check="positive", lo=1e-12, hi=1e12, doc="control weight, Table 2")
    weight_scale: float = spec(1.0, check="positive", lo=1e-6, hi=1e6,
                               doc="inferred scale s: the design uses s²·Q with R "
                                   "(docs/reproduction.md)")
    slew_angle: float = spec(lo=-MAX_ANGLE, hi=MAX_ANGLE, doc="slew angle, rad")
    slew_time: float = spec(check="positive", hi=60.0,
                            why="the time-varying schedule holds a step per tick of t_f",
                            doc="terminal time t_f − t_0, s")
    settle_time: float = spec(3.0, check="positive", hi=600.0,
                              why="a run's columns are reserved before arming",
                              doc="a slew runs this long past t_f by default, s")
    H: Any = spec("identity",
                  doc="terminal constraint matrix on e(t_f) (Eq. 30): 'identity' (the paper's "
                      "rank 4: angle and every strain), 'angle' (the angle only) or rows")
    feedback: str = spec("all", choices=("angle", "angle+root", "all"))
    velocity_gains: bool = spec(False, doc="keep the ė gains in the loop (the paper drops them)")
    rate_cutoff_hz: float = spec(50.0, check="positive", lo=1e-3, hi=1e4,
                                 doc="bandwidth of the filtered derivative that gives ė, Hz "
                                     "(labrig.control.law)")
    terminal_freeze: float = spec(0.25, check="positive", hi=60.0,
                                  doc="the terminal multiplier is frozen this long before t_f, s")
    torque_shaping: TorqueShaping = field(default_factory=TorqueShaping)


@dataclass(frozen=True, kw_only=True)
class Limits:
    """Travel and command limits."""

    soft_angle: list[float] = spec(check="finite", lo=-MAX_ANGLE, hi=MAX_ANGLE, min_len=2,
                                   max_len=2, doc="[min, max] hub angle, rad")
    limit_switch_angle: list[float] = spec(check="finite", lo=-MAX_ANGLE, hi=MAX_ANGLE, min_len=2,
                                           max_len=2, doc="[min, max] switch angles, rad")
    motor_voltage: float = spec(check="positive", hi=1000.0, doc="|e_a| limit at the armature, V")
    # The limit_cycle interlock (labrig.safety). A slew's start sits on the clamp for up to ~1.1 s
    # on the shipped rigs (the panel's largest slews); a limit cycle of an unstable law held by the
    # clamp sits there ~60 % of the time: 3 s and a half trips the one and never the other.
    limit_cycle_window: float = spec(3.0, check="positive", hi=60.0,
                                     doc="window of the limit_cycle interlock, s: the run stops "
                                         "when the command sat on the voltage clamp for "
                                         "limit_cycle_fraction of it")
    limit_cycle_fraction: float = spec(0.5, check="fraction",
                                       doc="fraction of limit_cycle_window on the clamp that trips "
                                           "it, (0, 1]")

    def validate(self, src: str, prefix: str) -> None:
        if self.limit_cycle_fraction <= 0.0:
            raise ConfigError(src, f"{prefix}.limit_cycle_fraction",
                              "must be > 0 (0 would trip at once)",
                              self.limit_cycle_fraction)
        for key in ("soft_angle", "limit_switch_angle"):
            lo_hi = getattr(self, key)
            if len(lo_hi) != 2 or not lo_hi[0] < lo_hi[1]:
                raise ConfigError(src, f"{prefix}.{key}", "must be [min, max] with min < max",
                                  lo_hi)
        if not (self.limit_switch_angle[0] <= self.soft_angle[0]
                and self.soft_angle[1] <= self.limit_switch_angle[1]):
            raise ConfigError(src, f"{prefix}.soft_angle", "must lie inside limit_switch_angle",
                              self.soft_angle)


@dataclass(frozen=True, kw_only=True)
class Wiring:
    """Digital lines and device timing of the DAQ (which bit does what)."""

    enable_bit: int = spec(0, check="nonneg", hi=MAX_BIT,
                           doc="digital output: amplifier enable (high = enabled)")
    brake_bit: int = spec(1, check="nonneg", hi=MAX_BIT,
                          doc="digital output: brake release (high = released)")
    limit_low_bit: int = spec(0, check="nonneg", hi=MAX_BIT,
                              doc="digital input: limit switch at the low end")
    limit_high_bit: int = spec(1, check="nonneg", hi=MAX_BIT,
                               doc="digital input: limit switch at the high end")
    limit_active_high: bool = spec(False,
                                   doc="normally-closed switches read low when tripped (fail-safe)")
    limit_debounce: int = spec(2, check="positive", hi=1000,
                               doc="consecutive samples before a trip counts")
    watchdog: float = spec(0.05, check="positive", lo=1e-3, hi=10.0,
                           doc="device watchdog: outputs to 0 V without a write, s")
    loop_watchdog: float = spec(0.02, check="positive",
                                doc="host loop watchdog: an armed run stops when its command has "
                                    "gone unrefreshed this long, s (below watchdog: the host stops "
                                    "first)")
    max_sample_age: float = spec(0.02, check="positive", hi=10.0,
                                 doc="while armed, a sample older than this when read is "
                                     "stale_sample: the law acts on fresh data or the run stops, s")
    pot_channel: int = spec(0, check="nonneg", hi=MAX_CHANNEL, doc="analog input of the pot")
    strain_channels: list[int] = spec([1, 2, 3], check="nonneg", hi=MAX_CHANNEL, max_len=MAX_GAUGES,
                                      doc="analog inputs of the gauges")
    motor_channel: int = spec(0, check="nonneg", hi=MAX_CHANNEL,
                              doc="analog output to the motor amplifier")

    def validate(self, src: str, prefix: str) -> None:
        if not self.loop_watchdog < self.watchdog:
            raise ConfigError(src, f"{prefix}.loop_watchdog",
                              f"must be shorter than wiring.watchdog ({self.watchdog:g} s): the "
                              "host must stop before the device's watchdog acts",
                              self.loop_watchdog)
        if self.enable_bit == self.brake_bit:
            raise ConfigError(src, f"{prefix}.brake_bit", "must differ from enable_bit",
                              self.brake_bit)
        if self.limit_low_bit == self.limit_high_bit:
            raise ConfigError(src, f"{prefix}.limit_high_bit", "must differ from limit_low_bit",
                              self.limit_high_bit)
        chans = [self.pot_channel, *self.strain_channels]
        if len(set(chans)) != len(chans):
            raise ConfigError(src, f"{prefix}.strain_channels",
                              "must not repeat the pot channel or each other",
                              chans)


@dataclass(frozen=True, kw_only=True)
class PaperModes:
    """Frequencies (Hz) and damping ratios (%) of a Table 4/5 half, modes 1..k."""

    frequency_hz: list[float] = spec([], check="positive", lo=1e-6, hi=1e5, max_len=64)
    damping_percent: list[float] = spec([], check="nonneg", hi=1000.0, max_len=64)


@dataclass(frozen=True, kw_only=True)
class PaperWeights:
    """Table 2's weights of one maneuver, in the units of ``controller.Q``/``R`` (the design uses
    ``controller.weight_scale``² × Q with R, as for the rig's own weights)."""

    Q: list[float] = spec([], check="nonneg", hi=1e12, max_len=2 * (1 + MAX_GAUGES),
                          doc="diag of Q on (e, ė), Table 2 (empty: none given)")
    R: float | None = spec(None, check="positive", lo=1e-12, hi=1e12, doc="control weight")


@dataclass(frozen=True, kw_only=True)
class PaperGainSet:
    """One more row of Table 3 (the panel's critically damped gains, Fig. 6) with the Table 2
    weights the paper gives for it and the slew the paper ran with it."""

    gains: list[float] = spec([], lo=-1e9, hi=1e9, max_len=2 * (1 + MAX_GAUGES),
                              doc="Table 3 g_ss, in the units of e (empty: none given)")
    weights: PaperWeights = field(default_factory=PaperWeights)
    slew_time: float | None = spec(None, check="positive", hi=60.0,
                                   doc="the paper's slew time with these gains, s (default t_f of "
                                       "--gains with them)")


@dataclass(frozen=True, kw_only=True)
class Paper:
    """The paper's own numbers for this rig, kept beside the model for comparison, and the gains
    and weights ``--gains paper``, ``paper-critical`` and ``table2`` run."""

    gains: list[float] = spec([], lo=-1e9, hi=1e9, max_len=2 * (1 + MAX_GAUGES),
                              doc="Table 3 g_ss, in the units of e")
    weights: PaperWeights = field(default_factory=PaperWeights)
    critically_damped: PaperGainSet = field(default_factory=PaperGainSet)
    torque_shaping_constant: float | None = spec(None, check="negative", lo=-1e4)
    analysis_angle: PaperModes = field(default_factory=PaperModes)
    analysis_all: PaperModes = field(default_factory=PaperModes)
    experiment_angle: PaperModes = field(default_factory=PaperModes)
    experiment_all: PaperModes = field(default_factory=PaperModes)


@dataclass(frozen=True, kw_only=True)
class Calibration:
    """How ``labrig calibrate`` runs on this rig and when its result counts (calibration/,
    issue 5)."""

    directory: str = spec("calibrations", max_len=1024,
                          doc="calibration files searched here too (relative to the working "
                              "directory) besides the per-user data directory")
    max_age_days: float = spec(30.0, check="positive", hi=3650.0,
                               doc="older calibrations are stale (hardware refuses to arm)")
    angles_deg: list[float] = spec([], lo=-360.0, hi=360.0, max_len=64,
                                   doc="known hub angles, deg (default: 7 over the soft range)")
    max_strain: float = spec(4e-4, check="positive", hi=1e-2,
                             doc="largest root strain of the known loads")
    strain_steps: int = spec(3, check="positive", hi=100,
                             doc="known loads of each sign, up to max_strain")
    samples: int = spec(200, check="positive", hi=100_000, doc="samples averaged per point")
    settle_samples: int = spec(20, check="nonneg", hi=100_000,
                               doc="samples discarded after each point is set")
    zero_samples: int = spec(1000, check="positive",
                             hi=100_000, doc="samples of the zero/bias window")
    max_residual_deg: float = spec(0.02, check="positive", hi=10.0,
                                   doc="largest pot-fit residual accepted, deg")
    max_nonlinearity_percent: float = spec(0.1, check="positive", hi=100.0,
                                           doc="largest residual accepted, % of span")
    max_strain_residual_percent: float = spec(0.5, check="positive", hi=100.0,
                                              doc="largest gauge-fit residual accepted, % of span")
    hysteresis_detect_deg: float = spec(0.01, check="positive", hi=10.0,
                                        doc="hysteresis above this is reported, deg")


@dataclass(frozen=True, kw_only=True)
class BiasRemoval:
    """The strain gauges' zero offsets measured at rest just before arming (``labrig slew``; off
    with ``--no-bias-removal``): the beam must be still, judged per gauge by its noise (σ over the
    window) and drift (the spread of the window's block means, which a slow mode's swing shows as
    well as a drifting amplifier). Strains are dimensionless (1e-6 = 1 µε), read with the gauge's
    c_s."""

    samples: int = spec(500, check="positive", hi=10_000,
                        why="the preflight holds the rig that long",
                        doc="samples at rest averaged per gauge (one per loop period)")
    max_noise: float = spec(1.0e-5, check="positive", hi=1e-2,
                            doc="largest σ of a gauge's strain at rest (strain)")
    max_drift: float = spec(5.0e-6, check="positive", hi=1e-2,
                            doc="largest spread of a gauge's block means over the window (strain)")
    blocks: int = spec(5, check="positive", hi=100,
                       doc="consecutive blocks of the window whose means give the drift")

    def validate(self, src: str, prefix: str) -> None:
        if self.blocks < 2 or self.samples < 2 * self.blocks:
            raise ConfigError(src, f"{prefix}.samples",
                              f"must be at least twice bias_removal.blocks "
                              f"({self.blocks}, itself at least 2)", self.samples)


@dataclass(frozen=True, kw_only=True)
class RigConfig:
    """One rig file, validated. ``source`` is the file it came from (for messages)."""

    name: str = spec(max_len=NAME_CHARS,
                     doc="the rig's name: in file names, run directories and the device's INFO")
    description: str = spec("", max_len=4096, multiline=True)
    beam: Beam = spec()
    model: Model = field(default_factory=Model)
    motor: Motor = spec()
    signal_chain: SignalChain = spec()
    controller: Controller = spec()
    limits: Limits = spec()
    wiring: Wiring = field(default_factory=Wiring)
    paper: Paper = field(default_factory=Paper)
    calibration: Calibration = field(default_factory=Calibration)
    bias_removal: BiasRemoval = field(default_factory=BiasRemoval)
    can: Can = field(default_factory=Can)
    sim: dict = spec({}, doc="simulated-rig options (validated by labrig.sim)")
    source: str = field(default="<memory>", metadata={"doc": "file path"})

    def validate(self, src: str, prefix: str) -> None:
        name = self.name
        if not (name and name[0].isalnum() and not name.endswith(" ")
                and all(c.isalnum() or c in _NAME_PUNCT for c in name)):
            raise ConfigError(src, "name",
                              "must be letters, digits, spaces and ._+- only, starting with a "
                              "letter or digit (it names files and directories)", name)
        n_g = len(self.beam.gauges)
        if len(self.signal_chain.c_s) != n_g:
            raise ConfigError(src, "signal_chain.c_s", f"must have one entry per gauge ({n_g})",
                              self.signal_chain.c_s)
        if len(self.wiring.strain_channels) != n_g:
            raise ConfigError(src, "wiring.strain_channels",
                              f"must have one entry per gauge ({n_g})",
                              self.wiring.strain_channels)
        n_e = 1 + n_g
        if len(self.controller.Q) != 2 * n_e:
            raise ConfigError(src, "controller.Q",
                              f"must have {2 * n_e} entries (weights on e then ė for the pot and "
                              f"{n_g} gauges)",
                              self.controller.Q)
        if not self.controller.Q[0] > 0:
            # Only the angle's weight sees the rigid-body mode (a pole at 0): without it no
            # stabilising solution of Eq. 31 exists, and no gain holds the hub.
            raise ConfigError(src, "controller.Q[0]",
                              "must be > 0 (the weight on the angle: without it nothing "
                              "holds the hub)", self.controller.Q[0])
        for key, gains in (("paper.gains", self.paper.gains),
                           ("paper.critically_damped.gains", self.paper.critically_damped.gains)):
            if gains and len(gains) != n_e:
                raise ConfigError(src, key, f"must be empty or have {n_e} entries (Table 3: one "
                                  "per measurement)", gains)
        for key, w in (("paper.weights", self.paper.weights),
                       ("paper.critically_damped.weights", self.paper.critically_damped.weights)):
            if not w.Q and w.R is None:
                continue
            if len(w.Q) != 2 * n_e:
                raise ConfigError(src, f"{key}.Q", f"must have {2 * n_e} entries (weights on e "
                                  f"then ė for the pot and {n_g} gauges)", w.Q)
            if not w.Q[0] > 0:
                raise ConfigError(src, f"{key}.Q[0]", "must be > 0 (the weight on the angle: "
                                  "without it nothing holds the hub)", w.Q[0])
            if w.R is None:
                raise ConfigError(src, f"{key}.R", "must be given with its Q", w.R)
        H = self.controller.H
        if isinstance(H, str):
            if H not in ("identity", "angle"):
                raise ConfigError(src, "controller.H",
                                  "must be 'identity', 'angle' or a list of rows", H)
        else:
            if (not isinstance(H, list) or not H
                    or not all(isinstance(r, list) and len(r) == n_e for r in H)):
                raise ConfigError(src, "controller.H",
                                  f"must be 'identity', 'angle' or rows of {n_e} numbers", H)
            if len(H) > n_e:
                raise ConfigError(src, "controller.H",
                                  f"must have at most {n_e} rows (one constraint per "
                                  "measurement)", H)
            for i, row in enumerate(H):
                for j, v in enumerate(row):
                    if (isinstance(v, bool) or not isinstance(v, (int, float))
                            or not math.isfinite(v)):
                        raise ConfigError(src, f"controller.H[{i}][{j}]",
                                          "must be a finite number", v)
                    if abs(v) > 1e6:
                        raise ConfigError(src, f"controller.H[{i}][{j}]",
                                          "must be within [-1e+06, 1e+06]", v)
            # Eq. 30's constraints must be independent: dependent rows make the terminal Gramian of
            # Eqs. 36-41 singular (no multiplier solves them).
            if np.linalg.matrix_rank(np.asarray(H, dtype=float)) < len(H):
                rank = np.linalg.matrix_rank(np.asarray(H, dtype=float))
                raise ConfigError(src, "controller.H", "must have independent rows (rank "
                                  f"{rank} of {len(H)})", H)
        if not self.controller.terminal_freeze < self.controller.slew_time:
            raise ConfigError(src, "controller.terminal_freeze",
                              "must be shorter than controller.slew_time "
                              f"({self.controller.slew_time:g} s)", self.controller.terminal_freeze)
        if not self.can.host_heartbeat < self.wiring.watchdog:
            raise ConfigError(src, "can.host_heartbeat",
                              f"must be shorter than wiring.watchdog ({self.wiring.watchdog:g} s, "
                              "the node's consumer heartbeat time): the node would trip on a live "
                              "host", self.can.host_heartbeat)
        if not self.can.sync_window < self.wiring.loop_watchdog:
            raise ConfigError(src, "can.sync_window",
                              f"must be shorter than wiring.loop_watchdog "
                              f"({self.wiring.loop_watchdog:g} s): a read must end before the "
                              "loop's watchdog", self.can.sync_window)
        lim = self.limits
        target = self.controller.slew_angle
        if not lim.soft_angle[0] <= target <= lim.soft_angle[1]:
            raise ConfigError(src, "controller.slew_angle", "must lie within limits.soft_angle "
                              f"[{lim.soft_angle[0]:.4g}, {lim.soft_angle[1]:.4g}] rad", target)

    @property
    def n_gauges(self) -> int:
        return len(self.beam.gauges)

    @property
    def H_matrix(self) -> list[list[float]]:
        n_e = 1 + self.n_gauges
        if self.controller.H == "angle":
            return [[1.0 if j == 0 else 0.0 for j in range(n_e)]]
        if isinstance(self.controller.H, str):
            return [[1.0 if i == j else 0.0 for j in range(n_e)] for i in range(n_e)]
        return [[float(v) for v in row] for row in self.controller.H]

    def to_dict(self) -> dict:
        d = to_dict(self)
        d.pop("source", None)
        return d

    def replace(self, **sections: Any) -> RigConfig:
        """A copy with whole sections or nested fields replaced, e.g.
        ``replace(model={'n_modes': 5})``."""
        changes = {}
        for key, value in sections.items():
            current = getattr(self, key)
            if isinstance(value, dict) and dataclasses.is_dataclass(current):
                changes[key] = dataclasses.replace(current, **value)
            else:
                changes[key] = value
        return dataclasses.replace(self, **changes)


def with_terminal(cfg: RigConfig, terminal: str | None) -> RigConfig:
    """The rig file's terminal constraint (Eq. 30's H), or the one asked for (``--terminal``
    angle|all, a sweep law's ``terminal``): ``angle`` brings the angle to the target at t_f,
    ``all`` every measurement to rest."""
    if terminal is None:
        return cfg
    return cfg.replace(controller={"H": "angle" if terminal == "angle" else "identity"})


# The gains a slew runs (``labrig slew --gains``, a sweep law's ``gains``): the rig file's own law
# (controller.Q/R, the design of Eq. 43), that design with Table 2's weights (paper.weights), and
# the paper's Table 3 gains as they stand (paper.gains; paper.critically_damped.gains, Fig. 6).
GAINS_CHOICES = ("design", "table2", "paper", "paper-critical")
DESIGNED_GAINS = ("design", "table2")       # Eq. 43 designed by labrig: rate gains, schedule


def with_gains(cfg: RigConfig, gains: str) -> RigConfig:
    """The rig file as the gains ``gains`` need it: for ``table2`` the controller's weights
    replaced by Table 2's (``paper.weights``), for ``paper-critical`` the slew time the paper ran
    them with (``paper.critically_damped.slew_time``, when given) — an explicit slew time is set
    after this. ``design`` and ``paper`` leave it as it is. Raises ConfigError (one line) when the
    rig file lacks what the gains need."""
    if gains not in GAINS_CHOICES:
        raise ConfigError(cfg.source, "gains", f"must be one of {', '.join(GAINS_CHOICES)}",
                          gains)
    paper = cfg.paper
    if gains == "table2":
        if not paper.weights.Q:
            raise ConfigError(cfg.source, "paper.weights",
                              "is not in this rig file: --gains table2 needs Table 2's weights "
                              "(paper.weights: {Q, R})", show_value=False)
        return cfg.replace(controller={"Q": list(paper.weights.Q), "R": paper.weights.R})
    if gains == "paper" and not paper.gains:
        raise ConfigError(cfg.source, "paper.gains",
                          "is not in this rig file: --gains paper needs Table 3's gains",
                          show_value=False)
    if gains == "paper-critical":
        crit = paper.critically_damped
        if not crit.gains:
            raise ConfigError(cfg.source, "paper.critically_damped.gains",
                              "is not in this rig file: --gains paper-critical needs Table 3's "
                              "critically damped gains", show_value=False)
        if crit.slew_time is not None and crit.slew_time > cfg.controller.terminal_freeze:
            return cfg.replace(controller={"slew_time": crit.slew_time})
    return cfg


def shipped_rigs() -> list[str]:
    """Names of the rig files shipped in the package."""
    return sorted(p.stem for p in RIGS_DIR.glob("*.yaml"))


def resolve(rig: str) -> Path:
    """A rig name (``steel-beam``) or a path to a YAML file → the file's path."""
    p = Path(rig)
    try:
        exists = p.exists()
    except OSError:         # a name too long for the file system: not a rig here, said by load
        exists = False
    if p.suffix in (".yaml", ".yml") or exists or "/" in rig:
        return p
    return RIGS_DIR / f"{rig}.yaml"


def load(rig: str | Path) -> RigConfig:
    """Load and validate a rig file by name or path. Raises ConfigError (one clear line) on any
    problem."""
    path = resolve(str(rig))
    src = path.name if path.parent == RIGS_DIR else str(path)
    try:
        exists = path.exists()
    except OSError as exc:          # a name too long for the file system, say
        raise ConfigError(src, "", f"cannot be read ({exc.__class__.__name__}: {exc.strerror})",
                          show_value=False) from None
    if not exists and path.parent == RIGS_DIR:
        raise ConfigError(str(rig), "", f"no such rig (shipped rigs: {', '.join(shipped_rigs())})",
                          show_value=False)
    if not exists:
        raise ConfigError(src, "", "no such rig file", show_value=False)
    # A regular file of bounded size (not a FIFO, a device or a gigabyte), UTF-8.
    return loads(safe_yaml.read_text(path, src), src)


def loads(text: str, src: str = "<string>") -> RigConfig:
    """Validate a rig file's text."""
    data = safe_yaml.parse(text, src)   # strict: duplicate keys, alias bombs, deep nesting refused
    if data is None:
        raise ConfigError(src, "", "is empty", show_value=False)
    return from_data(data, src)


def from_data(data: Any, src: str) -> RigConfig:
    """Validate a rig file's parsed data (what ``loads`` parses; a sweep's drawn rig)."""
    cfg = dataclasses.replace(build(RigConfig, data, "", src), source=src)
    # The sim: section is validated now too, so a bad one fails at load like any other key
    # (labrig.config.sim imports only the schema, not the simulator).
    from labrig.config.sim import sim_config

    sim_config(cfg)
    return cfg
