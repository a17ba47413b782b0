"""``labrig sweep``: Monte Carlo robustness of control laws — every sample of a sweep file's
parameters slewed with every law, each run a whole-stack virtual slew, on Dask.

The sweep file is ``labrig.sweep.spec``'s; each run ``labrig.sweep.run``'s; the runners (serial,
or Dask: a local cluster by default, any cluster with ``--scheduler``) and the rows' Parquet files
``labrig.sweep.runners`` and ``labrig.sweep.store``'s; the summary ``labrig.sweep.summary``'s.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path
from typing import Any

from labrig.errors import BadInput
from labrig.formats import jsonout

NAME = "sweep"
log = logging.getLogger(__name__)
MAX_WORKERS = 256


def add_parser(subparsers: Any, parents: dict[str, argparse.ArgumentParser]) -> None:
    s = subparsers.add_parser(NAME, parents=[parents["json"]],
                              help="Monte Carlo robustness of control laws: a sweep file's "
                                   "samples x laws as virtual slews, on Dask")
    s.add_argument("file", metavar="FILE", help="the sweep file (YAML; see docs/sweep.md)")
    s.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on the Dask cluster of this scheduler (tcp://HOST:PORT; default: a "
                        "local cluster on 127.0.0.1, started and stopped by the command)")
    s.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes of the local cluster (default: the CPUs this process "
                        "may use); 0 runs every slew in this process, without Dask")
    s.add_argument("--out", default=None, metavar="DIR",
                   help="where the rows go (DIR/rows/*.parquet as they finish, DIR/rows.parquet "
                        "at the end; default: runs/sweep-<file name>)")
    s.add_argument("--resume", action="store_true",
                   help="finish the sweep in DIR: the runs whose rows are there are skipped")
    s.add_argument("--dashboard", nargs="?", type=int, const=8787, default=None,
                   metavar="PORT",
                   help="the local cluster's Dask dashboard on 127.0.0.1:PORT (default 8787; 0: "
                        "a free port; the link is printed); needs bokeh. Default: off")
    s.add_argument("--no-plots", action="store_true",
                   help="make no pictures (default: per law, histograms of residual vibration and "
                        "final error, and each figure against each parameter, as PNG in DIR; "
                        "they need matplotlib)")
    s.set_defaults(func=run)


def _workers(args: argparse.Namespace) -> int:
    if args.workers is None:
        return max(1, len(os.sched_getaffinity(0)))
    if not 0 <= args.workers <= MAX_WORKERS:
        raise BadInput(f"labrig sweep: --workers must be within [0, {MAX_WORKERS}], got "
                       f"{args.workers}")
    if args.workers == 0 and args.scheduler is not None:
        raise BadInput("labrig sweep: --workers 0 runs in this process; it takes no --scheduler")
    return args.workers


def _dashboard(args: argparse.Namespace, workers: int) -> int | None:
    port = args.dashboard
    if port is None:
        return None
    if args.scheduler is not None:
        raise BadInput("labrig sweep: --dashboard is the local cluster's; a cluster given by "
                       "--scheduler serves its own (its scheduler's --dashboard-address)")
    if workers == 0:
        raise BadInput("labrig sweep: --dashboard is the local cluster's; --workers 0 runs "
                       "without one")
    if not 0 <= port <= 65535:
        raise BadInput(f"labrig sweep: --dashboard must be a port 0..65535, got {port}")
    return port


def run(args: argparse.Namespace) -> int:
    from labrig.sweep.run import row_schema
    from labrig.sweep.runners import run_dask, run_serial
    from labrig.sweep.spec import load
    from labrig.sweep.store import Store
    from labrig.sweep.summary import format_summary, summarise

    workers = _workers(args)
    dashboard = _dashboard(args, workers)
    sweep = load(args.file)
    out = Path(args.out) if args.out is not None else Path("runs") / f"sweep-{Path(args.file).stem}"
    store = Store(out, row_schema(sweep), sweep.fingerprint(), str(args.file))
    done = store.open(args.resume)
    keys = [k for k in sweep.keys() if k not in done]
    total = len(sweep.keys())
    progress = _Progress(total, len(done), enabled=not args.json and _isatty(sys.stderr))

    def on_row(row: dict) -> None:
        store.write(row)
        progress.step()

    try:
        if workers == 0:
            run_serial(sweep, keys, on_row)
        else:
            run_dask(sweep, keys, on_row, address=args.scheduler, workers=workers,
                     dashboard=dashboard,
                     on_dashboard=lambda link: print(f"dashboard: {link} (127.0.0.1 only)",
                                                     file=sys.stderr, flush=True))
    except KeyboardInterrupt:
        progress.close()
        store.combine()
        print(f"interrupted: {len(store.finished())} of {total} runs kept in {out} "
              f"(labrig sweep {args.file} --out {out} --resume finishes it)", file=sys.stderr)
        raise
    progress.close()
    store.combine()
    rows = store.rows()
    laws = [law.name for law in sweep.laws]
    summary = summarise(rows, laws)
    pictures = [] if args.no_plots else _pictures(rows, laws, [c.name for c in sweep.columns], out)
    if args.json:
        print(jsonout.dumps({"sweep": str(args.file), "out": str(out), "runs": total,
                             "finished": len(rows), "rows": str(out / "rows.parquet"),
                             "pictures": [str(p) for p in pictures], "laws": summary}))
    else:
        print(format_summary(summary, total=total, done=len(rows), out=str(out)))
        for p in pictures:
            print(f"  picture  {p}")
    return 0


def _pictures(rows: list[dict], laws: list[str], parameters: list[str], out: Path) -> list[Path]:
    from labrig.sweep import plots

    if not plots.available():
        log.warning("no pictures: matplotlib is not installed (pip install matplotlib)")
        return []
    return plots.plot(rows, laws, parameters, out)


class _Progress:
    """A one-line progress bar on a terminal's stderr (nothing otherwise)."""

    def __init__(self, total: int, done: int, *, enabled: bool) -> None:
        self.total, self.done, self.enabled = total, done, enabled
        self._draw()

    def _draw(self) -> None:
        if self.enabled and self.total:
            width = 30
            filled = width * self.done // self.total
            sys.stderr.write(f"\r  [{'#' * filled}{'.' * (width - filled)}] "
                             f"{self.done}/{self.total} runs")
            sys.stderr.flush()

    def step(self) -> None:
        self.done += 1
        self._draw()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()
            self.enabled = False


def _isatty(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False
