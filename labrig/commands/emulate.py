"""``labrig emulate``: serve the simulated rig as a serial device on a new pty, until Ctrl-C."""

from __future__ import annotations

import argparse
from typing import Any

from labrig.commands.options import spin_seconds

NAME = "emulate"


def add_parser(subparsers: Any, parents: dict[str, argparse.ArgumentParser]) -> None:
    e = subparsers.add_parser(NAME, parents=[parents["rig"], parents["seed"]],
                              help="serve the simulated rig as a serial device on a new pty")
    e.add_argument("--spin", default=None, metavar="MS",
                   help="milliseconds the device spins before each sample instant, as slew's "
                        "--spin (default 0: it waits in select alone)")
    e.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from labrig.sim import emulator

    spin = spin_seconds(args.spin, NAME)
    return emulator.serve_on_new_pty(args.rig, seed=args.seed,
                                     spin_s=emulator.SPIN_S if spin is None else spin)
