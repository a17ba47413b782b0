"""The readings of the paper's command scale κ (armature volts per machine unit of controller
output), each as the rig-file values it sets, and the evidence for and against it.

The paper's gains (Table 3) act on e in machine units and give the analog computer's output u in
machine units; the armature sees e_a = κ·u. In a rig file κ is ``signal_chain.command_scale`` =
``machine_unit`` × ``motor_gain``: the design's plant input is κB (labrig.control.design), and the
simulated rig's DAC volts are u·machine_unit, its armature volts DAC·motor_gain. A reading moves κ
through the one key whose meaning it changes, so everything else of the rig file (the sensors'
volts, the limits) is what the shipped file says.

``apply`` sets a reading's values in a rig file's parsed data (before validation, as a sweep's
drawn values are set: ``labrig.sweep.draw.drawn_data``); ``config_for`` loads a rig with a reading
applied; ``rigid_body`` is the rigid-body loop of docs/reproduction.md (the hub and the beam as one
inertia, the back-EMF damping, an angle gain through κ) that the evidence below weighs.

The figures in ``evidence`` are computed by labrig's model (``labrig design --rig R --json`` on a
rig file with the reading applied, and ``rigid_body``); tests/test_fidelity.py recomputes each one
that the decision rests on and checks it against the paper's numbers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["READINGS", "SHIPPED", "Reading", "apply", "by_name", "config_for", "rigid_body"]


@dataclass(frozen=True)
class Reading:
    """One reading of the paper: ``overrides`` maps dotted rig-file keys to values in the rig
    file's own units (set before validation); ``evidence`` is markdown."""

    name: str
    title: str
    overrides: Mapping[str, float]
    evidence: str

    @property
    def command_scale(self) -> float | None:
        """κ, V/MU, when the reading sets both of its factors' keys or one of them (the other the
        shipped default: 10 V/MU, ×2.7); None when it leaves κ alone."""
        mu = self.overrides.get("signal_chain.machine_unit")
        gain = self.overrides.get("signal_chain.motor_gain")
        if mu is None and gain is None:
            return None
        return (10.0 if mu is None else mu) * (2.7 if gain is None else gain)


_KAPPA_27 = """\
**For.** It is the paper's own chain, derived and not fitted: the analog computer's output is in
machine units, "one-tenth of the actual" units (1 MU = 10 V on the EAI 2000), and "the input
signal for the electric motor ... is amplified by 2.7": e_a = 10 × 2.7 × u = 27 u volts.
It is the only reading under which Table 3's "critically damped" gains are critically damped.
The rigid-body loop (hub and beam one inertia J, back-EMF damping D, angle gain through κ;
`rigid_body`) of the solar panel (J = 64.7 kg·m², D = 178.7 N·m·s) with g₁ = −4.35 has
ζ = 1.02 (real poles −1.09 and −1.67 1/s): Table 3's gain is 0.95 of the one critical gain
(ζ = 1 at g₁ = −4.56). That is also what the text says of the slower slew: with angle
feedback alone the fastest critically damped loop has both poles at −D/2J = −1.38 1/s, so "no
solution exists that will produce a faster slew rate and still approximate a critically damped
system", and the slew had to be slowed to 4.5 s. The 3.5-s gains (g₁ = −43.48) give
ω = 4.26 rad/s, ζ = 0.32: "some overshoot" with angle feedback (Fig. 5). The steel beam
(J = 3.72 kg·m², g₁ = −14.82) gets real poles at −2.36 and −45.6 1/s: "no overshoot in the root
angle" (Fig. 4). The panel's first closed-loop frequency with Table 3's gains is 0.336 Hz
(angle) and 0.325 Hz (all), against Table 5's 0.33 and 0.30 Hz.

**Against.** The paper's gains on labrig's model miss the damping columns of Tables 4–5: steel
beam, all strains, 0.649 Hz / 7.97 % and 4.252 Hz / 1.22 % against 0.59 Hz / 6.40 % and
4.14 Hz / 5.89 %; solar panel, angle only, 3.47 % and 6.21 % against 0.52 % and 2.05 %; all
strains 4.15 % and 6.90 % against 1.32 % and 2.90 %. Over those six damping figures the
root-mean-square of ln(labrig / paper) is 1.25 (a factor of 3.5).
"""

_KAPPA_95 = """\
**For.** Closing Table 3's gains on labrig's model with κ = 95 V/MU moves the damping columns of
Tables 4–5 onto the paper's: steel beam, all strains, 0.589 Hz / 5.78 % and 4.268 Hz / 5.22 %
(paper 0.59 Hz / 6.40 %, 4.14 Hz / 5.89 %); solar panel, angle only, 0.364 Hz / 0.37 % and
2.304 Hz / 2.06 % (paper 0.33 Hz / 0.52 %, 2.10 Hz / 2.05 %); all strains 0.350 Hz / 0.70 % and
2.275 Hz / 2.55 % (paper 0.30 Hz / 1.32 %, 2.05 Hz / 2.90 %). The rms of ln(labrig / paper) over
the six damping figures falls to 0.31 (a factor of 1.36). No single κ fits them all: each figure
alone is matched at a κ between 60 and 105 V/MU (steel, all strains: 84 and 105; panel, angle:
80 and 95; panel, all strains: 60 and 86), and the best joint value is 82 V/MU (rms 0.24).

**Against.** No number in the paper gives it: 95 V/MU is 3.5 times the chain the text describes
(10 V/MU, ×2.7), and the nearest product of the paper's constants, N_g/10 = 94.1, has no place in
the command path. Under it the "critically damped" gains are not: the panel's rigid-body loop with
g₁ = −4.35 has ζ = 0.55 (ω = 2.53 rad/s, 13 % overshoot; the critical gain would be g₁ = −1.30),
and a faster, better damped slew would exist, against the text's "no solution exists that will
produce a faster slew rate and still approximate a critically damped system". The panel's first
closed-loop frequency rises to 0.364 Hz (angle) and 0.350 Hz (all) against Table 5's 0.33 and
0.30 Hz — the agreement that chose the panel's EI = 328.3 N·m² (docs/reproduction.md) is lost —
and the hub's own loop becomes a 5.7–6.0 Hz mode at 61–65 % damping that sits on Table 5's third
row. The steel beam's third mode (2.27 % in Table 4) is missed under either reading (0.13 % at
27 V/MU, 0.51 % at 95).
"""

_KAPPA_2_7 = """\
**For.** The analog computer's output read in volts, not machine units (the text's "machine
units are one-tenth of the actual" units left out): e_a = 2.7 u.

**Against.** It swaps the text's two panel cases. The 3.5-s gains (g₁ = −43.48) become the
critically damped ones (rigid-body ζ = 1.02), so Fig. 5's "some overshoot" with angle feedback
would not occur, and Table 3's "critically damped" gains (g₁ = −4.35) give ζ = 3.2: a slow pole
at −0.067 1/s (a 15-s time constant), far too slow for a 4.5-s slew. The steel beam's slow pole
is −0.225 1/s (a 4.4-s time constant) for a slew the paper ends in 1.5 s. The damping columns of
Tables 4–5 move far from the paper's (steel, all strains: 0.93 % and 0.11 %; panel, angle: 44 %
on the first mode; rms of ln(labrig / paper) 3.0).
"""

READINGS: tuple[Reading, ...] = (
    Reading(name="kappa-27",
            title="κ = 27 V/MU: 1 MU = 10 V, then the ×2.7 power amplifier (the text's chain)",
            overrides={"signal_chain.machine_unit": 10.0, "signal_chain.motor_gain": 2.7},
            evidence=_KAPPA_27),
    Reading(name="kappa-95",
            title="κ = 95 V/MU: the command scale that fits Tables 4–5's damping",
            overrides={"signal_chain.machine_unit": 10.0, "signal_chain.motor_gain": 9.5},
            evidence=_KAPPA_95),
    Reading(name="kappa-2.7",
            title="κ = 2.7 V/MU: the analog computer's output in volts (no machine unit)",
            overrides={"signal_chain.machine_unit": 1.0, "signal_chain.motor_gain": 2.7},
            evidence=_KAPPA_2_7),
)

# The reading the shipped rig files use (labrig/rigs/*.yaml: machine_unit 10, motor_gain 2.7).
SHIPPED: str = "kappa-27"


def by_name(name: str) -> Reading:
    """The reading called ``name``; KeyError naming the known ones otherwise."""
    for r in READINGS:
        if r.name == name:
            return r
    raise KeyError(f"no reading {name!r} (readings: {', '.join(r.name for r in READINGS)})")


def apply(data: Mapping[str, Any], reading: Reading) -> dict:
    """A rig file's parsed data with the reading's values set at their dotted keys (a copy; the
    sections a key needs are created)."""
    from labrig.sweep.draw import drawn_data

    return drawn_data(dict(data), dict(reading.overrides))


def config_for(rig: str, reading: Reading | str) -> Any:
    """The rig file ``rig`` (a name or a path) with ``reading`` applied, validated (RigConfig)."""
    from labrig import config
    from labrig.formats import safe_yaml

    if isinstance(reading, str):
        reading = by_name(reading)
    path = config.resolve(rig)
    src = path.name if path.parent == config.RIGS_DIR else str(path)
    data = safe_yaml.parse(safe_yaml.read_text(path, src), src)
    return config.from_data(apply(data, reading), src)


def rigid_body(cfg: Any, g1: float) -> dict[str, Any]:
    """The rigid-body loop J θ̈ + D θ̇ = −k θ of an angle gain g₁ (Table 3's g_ss1, on e₁ = c_p θ
    in MU) through the rig's command scale κ: J = m̂₁₁ (hub, gear train and beam as one inertia,
    Eq. 12 with Eq. 17's I_m N_g²), D = d₁₁ (back-EMF and viscous drag, Eq. 19), k = −g₁ c_p κ b̂₁
    (b̂₁ = N_g k_t/R_a, Eq. 18). Returns J, D, k, ω_n = √(k/J), ζ = D/(2√(kJ)), the two poles
    (complex as [re, im] pairs) and g₁ at ζ = 1 (the critical gain)."""
    from labrig.model.plant import build_plant

    plant = build_plant(cfg)
    J, D = float(plant.M[0, 0]), float(plant.D[0, 0])
    b = float(plant.b[0]) * cfg.signal_chain.command_scale * cfg.signal_chain.c_p
    k = -g1 * b
    disc = D * D - 4.0 * J * k
    if disc >= 0:
        r = math.sqrt(disc)
        poles = [[(-D - r) / (2 * J), 0.0], [(-D + r) / (2 * J), 0.0]]
    else:
        r = math.sqrt(-disc)
        poles = [[-D / (2 * J), -r / (2 * J)], [-D / (2 * J), r / (2 * J)]]
    omega = math.sqrt(k / J) if k > 0 else float("nan")
    zeta = D / (2.0 * math.sqrt(k * J)) if k > 0 else float("nan")
    return {"J": J, "D": D, "k": k, "omega_n": omega, "zeta": zeta, "poles": poles,
            "g1_critical": -D * D / (4.0 * J * b)}
