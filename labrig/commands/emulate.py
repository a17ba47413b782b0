"""``labrig emulate``: serve the simulated rig as a device on a new pty, until Ctrl-C: a labrig
serial I/O device (``labrig.sim.emulator``), or with ``--can`` a CANopen CiA 401 node behind SLCAN
(``labrig.sim.can_emulator``)."""

from __future__ import annotations

import argparse
from typing import Any

from labrig.commands.options import spin_seconds
from labrig.errors import BadInput

NAME = "emulate"


def add_parser(subparsers: Any, parents: dict[str, argparse.ArgumentParser]) -> None:
    e = subparsers.add_parser(NAME, parents=[parents["rig"], parents["seed"]],
                              help="serve the simulated rig as a serial device (or, with --can, "
                                   "a CANopen node behind SLCAN) on a new pty")
    e.add_argument("--can", action="store_true",
                   help="a CANopen CiA 401 node behind SLCAN (python-can's slcan interface): "
                        "prints the channel for --backend can --can-interface slcan "
                        "--can-channel")
    e.add_argument("--spin", default=None, metavar="MS",
                   help="milliseconds the serial device spins before each sample instant, as "
                        "slew's --spin (default 0: it waits in select alone; not with --can, "
                        "whose samples are clocked by the host's SYNC)")
    e.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.can:
        if args.spin is not None:
            raise BadInput("labrig emulate: --spin is for the serial device; the CAN node "
                           "samples at each SYNC (drop --spin or --can)")
        from labrig.sim import can_emulator

        return can_emulator.serve_on_new_pty(args.rig, seed=args.seed)
    from labrig.sim import emulator

    spin = spin_seconds(args.spin, NAME)
    return emulator.serve_on_new_pty(args.rig, seed=args.seed,
                                     spin_s=emulator.SPIN_S if spin is None else spin)
