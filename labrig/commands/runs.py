"""``labrig runs [DIR] [--json]``: the recordings under runs/ (or DIR), newest first, one line
each (``labrig.report.runs``): start time, rig, target, law and feedback, exit status and
interlock, final error, residual vibration, the ERA first mode. A torn recording is listed as torn
and one that cannot be read as unreadable with its reason; only meta.json (and a torn run's
events.jsonl) is read, never the samples.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from labrig.errors import BadInput, ExitCode

NAME = "runs"


def add_parser(subparsers: Any, parents: dict[str, argparse.ArgumentParser]) -> None:
    r = subparsers.add_parser(NAME, parents=[parents["json"]],
                              help="list the recordings under runs/ (or DIR), newest first")
    r.add_argument("dir", metavar="DIR", nargs="?", default="runs",
                   help="the directory the runs were recorded into (default: runs)")
    r.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from labrig.formats import jsonout
    from labrig.record import shown_path
    from labrig.report import runs

    root = Path(args.dir)
    if not root.exists():
        raise BadInput(f"labrig runs: {shown_path(root)}: no such directory")
    if not root.is_dir():
        raise BadInput(f"labrig runs: {shown_path(root)}: not a directory")
    try:
        entries = runs.scan(root)
    except OSError as exc:          # a directory that cannot be listed (permissions, I/O)
        raise BadInput(f"labrig runs: {shown_path(root)}: cannot be listed "
                       f"({exc.strerror or type(exc).__name__})") from None
    if args.json:
        print(jsonout.dumps(entries))
    elif not entries:
        print(f"no recordings in {shown_path(root)}")
    else:
        print(runs.table(entries))
    return ExitCode.OK
