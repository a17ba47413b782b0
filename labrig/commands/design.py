"""``labrig design``: the controller's gains and the predicted closed-loop modes (Tables 3-5)."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from labrig.commands import options
from labrig.errors import BadInput, ExitCode
from labrig.formats import jsonout

NAME = "design"


def add_parser(subparsers: Any, parents: dict[str, argparse.ArgumentParser]) -> None:
    law = options.law(torque_shaping="design with the torque-shaping state",
                      velocity_gains="keep the rate gains in the closed loop (default: the rig "
                                     "file's controller.velocity_gains)",
                      terminal="terminal constraint of the time-varying law: the angle only, or "
                               "angle and every strain (the paper's rank-4 H) (default: the rig "
                               "file's controller.H)")
    d = subparsers.add_parser(NAME, parents=[parents["rig"], parents["feedback"], law,
                                             parents["json"]],
                              help="controller gains and predicted closed-loop modes (Tables 3-5)")
    d.add_argument("--gains", choices=("design", "table2"), default="design",
                   help="the weights designed: the rig file's own (controller.Q/R, its default "
                        "law) or the paper's Table 2 (paper.weights) (default: design); the "
                        "paper's Table 3 gains are closed on the model beside it either way")
    d.add_argument("--schedule-rate", type=float, default=1000.0, metavar="HZ",
                   help="rate of the time-varying gain schedule computed over t_f (default 1000)")
    d.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from labrig import config
    from labrig.report.design import design_report, format_design

    if not (args.schedule_rate > 0 and np.isfinite(args.schedule_rate)):
        raise BadInput(f"labrig design: --schedule-rate must be > 0 Hz, got {args.schedule_rate}")
    cfg = config.with_terminal(config.with_gains(config.load(args.rig), args.gains),
                               args.terminal)
    rep = design_report(cfg, feedback=args.feedback, torque_shaping=args.torque_shaping,
                        velocity_gains=args.velocity_gains, schedule_dt=1.0 / args.schedule_rate,
                        gains=args.gains)
    if args.json:
        print(jsonout.dumps(rep))
    else:
        print(format_design(rep))
    return ExitCode.OK
