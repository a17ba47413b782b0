"""The ``labrig`` command. Exit codes: 0 ok · 1 internal error · 2 bad input · 3 interlock · 130 interrupted."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Sequence

import numpy as np

from labrig import __version__
from labrig.errors import BadInput

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_INTERLOCK, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line and exit code 2 (its default is 2 too,
    but it prints the whole usage block first)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise BadInput(f"{self.prog}: {message}")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="labrig", description="Control and data acquisition for a flexible-structure slewing rig.")
    p.add_argument("--version", action="version", version=f"labrig {__version__}")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)
    d = sub.add_parser("design", help="controller gains and predicted closed-loop modes (Tables 3-5)")
    d.add_argument("--rig", default="steel-beam", help="shipped rig name or path to a rig file (default: steel-beam)")
    d.add_argument("--feedback", choices=("angle", "angle+root", "all"), default=None,
                   help="which measurements are fed back (default: the rig file's)")
    d.add_argument("--torque-shaping", action="store_true", help="design with the torque-shaping state")
    d.add_argument("--velocity-gains", action="store_true", help="keep the rate gains in the closed loop")
    d.add_argument("--schedule-rate", type=float, default=1000.0, metavar="HZ",
                   help="rate of the time-varying gain schedule computed over t_f (default 1000)")
    d.add_argument("--json", action="store_true", help="print one JSON object")
    d.set_defaults(func=_cmd_design)
    return p


def _cmd_design(args: argparse.Namespace) -> int:
    from labrig import config
    from labrig.report import design_report, format_design

    if not (args.schedule_rate > 0 and np.isfinite(args.schedule_rate)):
        raise BadInput(f"labrig design: --schedule-rate must be > 0 Hz, got {args.schedule_rate}")
    cfg = config.load(args.rig)
    rep = design_report(cfg, feedback=args.feedback, torque_shaping=args.torque_shaping,
                        velocity_gains=args.velocity_gains, schedule_dt=1.0 / args.schedule_rate)
    if args.json:
        print(json.dumps(rep, allow_nan=False))
    else:
        print(format_design(rep))
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = _parser().parse_args(argv)
        if not getattr(args, "command", None):
            raise BadInput("labrig: a command is required (design); see labrig --help")
        return args.func(args)
    except BadInput as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK
    except Exception as exc:  # an internal error: say what it was, once, without a traceback wall
        print(f"internal error: {exc.__class__.__name__}: {exc} (please report it)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
