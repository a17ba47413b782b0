"""The motor's power amplifier: command volts → armature volts, clamp, enable and brake lines.

The paper's analog computer output "is amplified by 2.7" before the motor ('Discussion of
Results'): e_a = 2.7 · command. Here that is ``stage_gain``; the armature voltage is clamped to
±``v_max``; and two digital outputs (enable, brake release) gate it.

Fail-safe convention, shared with the DAQ contract (which clears every digital output at open,
close and watchdog expiry): a *low* line is the safe state on both.

* enable line: high = amplifier enabled; low = disabled (output 0 V).
* brake line: high = brake *released*; low = brake engaged (a spring-applied brake held off by
  its coil). A rig whose brake is engaged by a high level must invert it in hardware; otherwise
  clearing the outputs would release the brake.

The output is live only when the amplifier is enabled *and* the brake released; in every other
state it is exactly 0.0 V. Initial state: disabled, brake engaged, 0 V.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import drivers._checks as _checks
from drivers.chain import MACHINE_UNIT_V


@dataclass(frozen=True, kw_only=True)
class AmplifierConfig:
    """Power-stage configuration (SI).

    name:        label for messages
    stage_gain:  armature volts per command volt (> 0; 2.7 in the paper)
    v_max:       armature clamp, ±V (> 0)
    enable_bit:  digital-output bit of the enable line (high = enabled)
    brake_bit:   digital-output bit of the brake-release line (high = released), None if the
                 rig has no brake
    dac_range_v: the command DAC's range, ±V, or None; if given, the armature limit is also
                 stage_gain·dac_range_v (the DAC cannot ask for more)
    mu_volts:    volts per machine unit for commands given in machine units (10 V)
    """

    name: str = "motor amplifier"
    stage_gain: float = 2.7
    v_max: float
    enable_bit: int = 0
    brake_bit: int | None = 1
    dac_range_v: float | None = None
    mu_volts: float = MACHINE_UNIT_V

    def __post_init__(self) -> None:
        _checks.name("AmplifierConfig", "name", self.name)
        owner = f"AmplifierConfig {self.name!r}"
        set_ = object.__setattr__
        set_(self, "stage_gain", _checks.positive(owner, "stage_gain", self.stage_gain))
        set_(self, "v_max", _checks.positive(owner, "v_max", self.v_max))
        set_(self, "enable_bit", _checks.integer(owner, "enable_bit", self.enable_bit, lo=0, hi=63))
        if self.brake_bit is not None:
            set_(self, "brake_bit",
                 _checks.integer(owner, "brake_bit", self.brake_bit, lo=0, hi=63))
            if self.brake_bit == self.enable_bit:
                raise ValueError(f"{owner}: brake_bit and enable_bit must differ, "
                                 f"both are {self.enable_bit}")
        if self.dac_range_v is not None:
            set_(self, "dac_range_v", _checks.positive(owner, "dac_range_v", self.dac_range_v))
        set_(self, "mu_volts", _checks.positive(owner, "mu_volts", self.mu_volts))

    @property
    def limit_v(self) -> float:
        """The effective armature clamp, V: v_max, or less if the DAC range cannot reach it."""
        if self.dac_range_v is None:
            return self.v_max
        return min(self.v_max, self.stage_gain * self.dac_range_v)

    @property
    def mask(self) -> int:
        """The digital-output bits this amplifier owns."""
        m = 1 << self.enable_bit
        if self.brake_bit is not None:
            m |= 1 << self.brake_bit
        return m


@dataclass(frozen=True, init=False)
class AmpOutput:
    """What the amplifier does with one command.

    dac_v:       volts to write to the amplifier's command input (the DAC channel)
    armature_v:  resulting armature volts, e_a
    requested_v: armature volts asked for, before the clamp and the enable/brake gate
    clamped:     True if |requested_v| exceeded the limit (the output sits at ±limit_v)
    live:        True if enabled and brake released (otherwise dac_v = armature_v = 0.0)
    """

    dac_v: float
    armature_v: float
    requested_v: float
    clamped: bool
    live: bool

    # One of these per tick: stored straight into the instance dict, which is what the generated
    # frozen __init__ does through object.__setattr__, at half the cost.
    def __init__(self, dac_v: float, armature_v: float, requested_v: float, clamped: bool,
                 live: bool) -> None:
        d = self.__dict__
        d["dac_v"] = dac_v
        d["armature_v"] = armature_v
        d["requested_v"] = requested_v
        d["clamped"] = clamped
        d["live"] = live


class MotorAmplifier:
    """The power stage's state (enable, brake) and its command → armature conversion."""

    def __init__(self, config: AmplifierConfig) -> None:
        if not isinstance(config, AmplifierConfig):
            raise ValueError(f"MotorAmplifier: config must be an AmplifierConfig, got {config!r}")
        self.config = config
        self._consts_for: AmplifierConfig | None = None   # the config _consts was computed from
        self._consts = self._constants()
        self._enabled = False
        self._brake = config.brake_bit is not None  # no brake line: never "engaged"
        # The most recent output as AmpOutput's fields; the object itself is built when asked
        # for (``last``, ``drive``), not by the loop's ``output`` every tick.
        self._last_fields: tuple[float, float, float, bool, bool] = (0.0, 0.0, 0.0, False, False)
        self._last: AmpOutput | None = None

    def _constants(self) -> tuple[str, float, float, int]:
        # What every command needs from the (frozen) config, computed as the properties compute
        # it; recomputed if ``config`` is replaced.
        cfg = self.config
        self._consts_for = cfg
        self._consts = (cfg.name, cfg.limit_v, cfg.stage_gain, ~cfg.mask)
        return self._consts

    # ---- state --------------------------------------------------------------------------

    @property
    def enabled(self) -> bool:
        """True if the enable line is set."""
        return self._enabled

    @property
    def brake(self) -> bool:
        """True if the brake is engaged (always False for a rig without a brake line)."""
        return self._brake

    @property
    def live(self) -> bool:
        """True if a command reaches the armature: enabled and brake released."""
        return self._enabled and not self._brake

    @property
    def last(self) -> AmpOutput:
        """The most recent output (0 V before any command)."""
        out = self._last
        if out is None:
            out = self._last = AmpOutput(*self._last_fields)
        return out

    def _set_last(self, fields: tuple[float, float, float, bool, bool]) -> None:
        self._last_fields = fields
        self._last = None

    def enable(self, *, release_brake: bool = True) -> None:
        """Set the enable line (and, by default, release the brake)."""
        self._enabled = True
        if release_brake:
            self.release_brake()

    def disable(self, *, engage_brake: bool = True) -> None:
        """Clear the enable line (and, by default, engage the brake). Output becomes 0 V."""
        self._enabled = False
        if engage_brake:
            self.engage_brake()
        self._set_last((0.0, 0.0, self._last_fields[2], False, False))

    def engage_brake(self) -> None:
        """Engage the brake (brake line low). Output becomes 0 V."""
        if self.config.brake_bit is not None:
            self._brake = True
            self._set_last((0.0, 0.0, self._last_fields[2], False, False))

    def release_brake(self) -> None:
        """Release the brake (brake line high). No-op without a brake line."""
        if self.config.brake_bit is not None:
            self._brake = False

    # ---- commands -----------------------------------------------------------------------

    def drive(self, armature_v: float) -> AmpOutput:
        """Ask for ``armature_v`` volts at the motor: clamp to ±limit_v, gate by enable/brake,
        and give the DAC volts to write (armature / stage_gain)."""
        self.output(armature_v)
        out = self._last = AmpOutput(*self._last_fields)
        return out

    def output(self, armature_v: float, do: int = 0) -> tuple[float, float, int]:
        """:meth:`drive` without building its AmpOutput (the loop's path, every tick): returns
        (dac_v, armature_v, the digital-output word ``do`` with this amplifier's bits, as
        :meth:`merge_do`); ``last`` is the same AmpOutput as after ``drive``."""
        if self.config is self._consts_for:
            name, limit, stage_gain, not_mask = self._consts
        else:
            name, limit, stage_gain, not_mask = self._constants()
        if type(armature_v) is float and math.isfinite(armature_v):
            requested = armature_v
        else:
            requested = _checks.finite(name, "armature command (V)", armature_v)
        if type(do) is not int or do < 0:
            do = _checks.integer(name, "digital-output word", do, lo=0)
        if not (self._enabled and not self._brake):   # not self.live
            self._last_fields = (0.0, 0.0, requested, False, False)
            self._last = None
            return 0.0, 0.0, (do & not_mask) | self.do_bits
        clamped = abs(requested) > limit
        # max(-limit, min(limit, requested)), without the builtins' argument parsing
        armature = limit if requested > limit else -limit if requested < -limit else requested
        # + 0.0 turns a −0.0 into 0.0: "exactly 0 V" should print as 0.0, too.
        dac_v, armature = armature / stage_gain + 0.0, armature + 0.0
        self._last_fields = (dac_v, armature, requested, clamped, True)
        self._last = None
        # live: enabled and the brake released, so do_bits is every bit this amplifier owns
        return dac_v, armature, (do & not_mask) | ~not_mask

    def command(self, command_v: float) -> AmpOutput:
        """A command in volts at the amplifier's input (the DAC / analog-computer output):
        armature = stage_gain · command_v, then as :meth:`drive`."""
        if type(command_v) is float and math.isfinite(command_v):
            return self.drive(self.config.stage_gain * command_v)
        v = _checks.finite(self.config.name, "command (V)", command_v)
        return self.drive(self.config.stage_gain * v)

    def command_mu(self, command_mu: float) -> AmpOutput:
        """A command in analog-computer machine units: command_v = command_mu · mu_volts."""
        mu = _checks.finite(self.config.name, "command (MU)", command_mu)
        return self.command(mu * self.config.mu_volts)

    def dac_volts_for(self, armature_v: float) -> float:
        """The DAC volts to write for ``armature_v`` (armature / stage_gain, clamped and
        gated as :meth:`drive`; records it as the last output)."""
        return self.drive(armature_v).dac_v

    # ---- digital outputs ----------------------------------------------------------------

    @property
    def do_bits(self) -> int:
        """This amplifier's digital-output pattern: enable bit if enabled, brake-release bit if
        the brake is released; 0 in the safe state."""
        cfg = self.config
        bits = (1 << cfg.enable_bit) if self._enabled else 0
        if cfg.brake_bit is not None and not self._brake:
            bits |= 1 << cfg.brake_bit
        return bits

    def merge_do(self, do: int) -> int:
        """``do`` with this amplifier's bits replaced by :attr:`do_bits` (other lines kept)."""
        if type(do) is not int or do < 0:
            do = _checks.integer(self.config.name, "digital-output word", do, lo=0)
        not_mask = (self._consts if self.config is self._consts_for else self._constants())[3]
        return (do & not_mask) | self.do_bits
