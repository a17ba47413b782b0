"""``labrig plot RUN_DIR [RUN_DIR ...]``: recorded slews drawn in the paper's layout (Figs. 4–7;
``labrig.report.plot``): one column per run, rows the hub angle with its target, the strain of the
chosen gauges and the motor command; t_f, interlocks and the stop marked. PNG next to the (first)
run by default, SVG or PDF by ``--out``'s extension; the path written is printed.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
from typing import Any

from labrig.errors import BadInput, ExitCode, show

NAME = "plot"

GAUGES_HELP = ("the strain rows, comma-separated (default: root, the gauge nearest the hub): a "
               "gauge's name as the rig file "
               "gives it (root, 0.22l, 0.5l, or its beam.gauge_names); its position as a fraction "
               "of the beam's length, with a decimal point (0.22, 0.5); the recorded column's "
               "number without one (0 is strain_0, the first gauge; or strain_0); all, every "
               "gauge. E.g. --gauges root,0.22,0.5")


def _seconds(text: str) -> float:
    # argparse's float takes "nan" and "inf": a window needs a finite time, named as bad input.
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a time in seconds, got {show(text)}") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"must be a time in seconds >= 0, got {show(text)}")
    return v


def add_parser(subparsers: Any, parents: dict[str, argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        NAME, parents=[parents["json"]],
        help="draw recorded runs in the paper's layout (angle, strain, command)",
        description="Draw recorded slews as the paper's Figs. 4-7: one column per run (its "
                    "feedback in the title), rows the hub angle with its target, the strain "
                    "of the chosen gauges and the motor command; t_f, interlocks and the stop "
                    "marked. Times are the run's, 0 at arming.")
    p.add_argument("runs", metavar="RUN_DIR", nargs="+", help="a run directory labrig recorded")
    p.add_argument("--out", metavar="FILE", default=None,
                   help="the picture to write: .png, .svg or .pdf (default: RUN_DIR/plot.png, "
                        "next to the first run when there are several)")
    p.add_argument("--from", dest="t_from", metavar="S", type=_seconds, default=None,
                   help="start of the window, s after arming (default: the run's start)")
    p.add_argument("--to", dest="t_to", metavar="S", type=_seconds, default=None,
                   help="end of the window, s after arming (default: the run's end)")
    p.add_argument("--units", choices=("si", "volts"), default="si",
                   help="si: degrees, µε and the motor's volts (default); volts: the sensor "
                        "chain's volts (the pot's and the bridges' converter channels, the "
                        "command at the DAC), as the paper's vertical axes are")
    p.add_argument("--gauges", metavar="LIST", default=None, help=GAUGES_HELP)
    p.add_argument("--overlay", action="store_true",
                   help="draw all runs on one column of shared axes, with a legend")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from labrig.formats import jsonout
    from labrig.report import plot

    dirs = [Path(d) for d in args.runs]
    runs = [plot.load_run(d) for d in dirs]          # each named, one line, before any drawing
    gauges = None
    if args.gauges is not None:
        per_run = [plot.gauge_indices(args.gauges, r) for r in runs]
        if any(g != per_run[0] for g in per_run):
            raise BadInput(f"labrig plot: --gauges {show(args.gauges)} names different gauges "
                           "in the runs: " + "; ".join(f"{plot.where(r.path)}: {g}"
                                                       for r, g in zip(runs, per_run)))
        gauges = per_run[0]
    if args.out is None:
        out, note = dirs[0] / plot.DEFAULT_NAME, None
        if len(dirs) > 1:
            note = f"(next to the first of the {len(dirs)} runs)"
    else:
        out, note = Path(args.out), None
        plot.out_format(out)                        # a bad extension before the drawing
    result = plot.draw(runs, out, t_from=args.t_from, t_to=args.t_to, units=args.units,
                       gauges=gauges, overlay=args.overlay)
    if args.json:
        obj = result.to_json()
        obj["note"] = note
        print(jsonout.dumps(obj))
    else:
        print(f"wrote {os.fspath(result.path)}" + (f" {note}" if note else ""))
    return ExitCode.OK
