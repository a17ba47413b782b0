"""The options several commands share, each defined once as an argparse parent parser, and what
they mean (the spin).

``parents()`` builds them: ``rig`` (--rig), ``json`` (--json), ``seed`` (--seed), ``backend``
(--backend and every option a backend of the registry takes: ``labrig.backends.OPTIONS``) and
``feedback`` (--feedback). A command passes the ones it takes as ``parents=`` to its sub-parser;
:func:`law` builds the law's options that ``design`` and ``slew`` share, with their help texts.
"""

from __future__ import annotations

import argparse
import math

from labrig import backends
from labrig.errors import BadInput

FEEDBACK_HELP = ("what the law feeds back (with the rates too when the rate gains are on): angle, "
                 "the hub angle alone; angle+root, the angle and the root strain gauge; all, the "
                 "angle and every strain gauge (default: the rig file's controller.feedback)")


def _parent() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(add_help=False)


def parents() -> dict[str, argparse.ArgumentParser]:
    """The shared options' parent parsers, by name."""
    rig = _parent()
    rig.add_argument("--rig", default="solar-panel",
                     help="shipped rig name or path (default: solar-panel)")
    json = _parent()
    json.add_argument("--json", action="store_true",
                      help="print the result as strict JSON (one object; runs: a list)")
    seed = _parent()
    seed.add_argument("--seed", type=int, default=None, help="simulated rig's random seed")
    backend = _parent()
    backend.add_argument("--backend", default="sim", help=backends.help_text())
    for dest, option in backends.OPTIONS.items():
        backend.add_argument(option.flag, dest=dest, default=None, metavar=option.metavar,
                             help=option.help)
    feedback = _parent()
    feedback.add_argument("--feedback", choices=("angle", "angle+root", "all"), default=None,
                          help=FEEDBACK_HELP)
    return {"rig": rig, "json": json, "seed": seed, "backend": backend, "feedback": feedback}


def law(*, torque_shaping: str, velocity_gains: str, terminal: str) -> argparse.ArgumentParser:
    """The law's options that ``design`` and ``slew`` share (--torque-shaping,
    --[no-]velocity-gains, --terminal), each command saying in its own words what they do there."""
    p = _parent()
    p.add_argument("--torque-shaping", action="store_true", help=torque_shaping)
    p.add_argument("--velocity-gains", action=argparse.BooleanOptionalAction, default=None,
                   help=velocity_gains)
    p.add_argument("--terminal", choices=("angle", "all"), default=None, help=terminal)
    return p


def spin_seconds(value: str | None, command: str = "slew") -> float | None:
    """--spin: milliseconds of spin before each deadline, in s; 'full' (and no option) is None, the
    loop's whole-period spin (slew only: the device emulator has no whole-period spin)."""
    if value is None or (value == "full" and command == "slew"):
        return None
    try:
        ms = float(value)
    except ValueError:
        ms = math.nan
    if not (math.isfinite(ms) and ms >= 0.0):
        what = "milliseconds >= 0 or 'full'" if command == "slew" else "milliseconds >= 0"
        raise BadInput(f"labrig {command}: --spin must be {what}, got {value[:40]!r}")
    return ms * 1e-3
