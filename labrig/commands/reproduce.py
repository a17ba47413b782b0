"""``labrig reproduce``: the paper's cases (Figs. 4–7) and labrig's own laws on the simulated rig,
each a recorded 10-s virtual slew, under each reading of the paper, in parallel processes; then
OUT/report.html (self-contained), OUT/report.md and OUT/results.json made from the runs
(``labrig.reproduce``).

Exit 0 when every case ran; 1 when one failed (its line is in the report, the others are
reported); 2 bad input (before anything runs); 130 interrupted: Ctrl-C cancels the cases not
started, lets the running ones finish (a second Ctrl-C ends them) and writes the report of those
that finished.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from labrig.errors import BadInput, ExitCode

NAME = "reproduce"
MAX_JOBS = 64


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def add_parser(subparsers: Any, parents: dict[str, argparse.ArgumentParser]) -> None:
    r = subparsers.add_parser(NAME, parents=[parents["seed"], parents["json"]],
                              help="the paper's cases on the simulated rig: figures, Tables 3-5 "
                                   "and a scoreboard of its claims")
    r.add_argument("--out", default="reproduce", metavar="DIR",
                   help="where the runs, report.html, report.md and results.json go (default: "
                        "reproduce); a directory an earlier labrig reproduce wrote is replaced")
    r.add_argument("--jobs", type=int, default=None, metavar="N",
                   help=f"cases run at once, each in its own process (default: the cores, "
                        f"{_cores()} here)")
    r.add_argument("--cases", default=None, metavar="LIST",
                   help="comma-separated cases or figures (fig4, fig4-angle, panel-labrig, ...; "
                        "default: all)")
    r.add_argument("--readings", default=None, metavar="LIST",
                   help="comma-separated readings of the paper to run the figures under "
                        "(default: all; the rig files' own is always the first shown)")
    r.set_defaults(func=run)


def _readings(names: str | None) -> tuple[list[Any], str]:
    from labrig.reproduce.readings import READINGS, SHIPPED

    if names is None:
        chosen = list(READINGS)
    else:
        chosen = []
        for raw in names.split(","):
            name = raw.strip()
            r = next((x for x in READINGS if x.name == name), None)
            if r is None:
                known = ", ".join(x.name for x in READINGS)
                raise BadInput(f"labrig reproduce: --readings: no reading {name[:60]!r} "
                               f"(known: {known})")
            if r not in chosen:
                chosen.append(r)
    chosen.sort(key=lambda r: r.name != SHIPPED)       # the rig files' own first
    return chosen, SHIPPED


def run(args: argparse.Namespace) -> int:
    from labrig.reproduce import cases as case_list

    jobs = _cores() if args.jobs is None else args.jobs
    if not 1 <= jobs <= MAX_JOBS:
        raise BadInput(f"labrig reproduce: --jobs must be 1 to {MAX_JOBS}, got {args.jobs}")
    cases = case_list.select(args.cases)
    if not cases:
        raise BadInput("labrig reproduce: --cases selects no case")
    readings, shipped = _readings(args.readings)
    return reproduce(Path(args.out), cases, readings, shipped, jobs=jobs, seed=args.seed,
                     as_json=args.json, argv=_argv(args, jobs))


def _argv(args: argparse.Namespace, jobs: int) -> list[str]:
    """The options as given, for the report's first line."""
    out = ["--out", str(args.out), "--jobs", str(jobs)]
    for flag, value in (("--seed", args.seed), ("--cases", args.cases),
                        ("--readings", args.readings)):
        if value is not None:
            out += [flag, str(value)]
    return out


def reproduce(out: Path, cases: Any, readings: list[Any], shipped: str, *, jobs: int,
              seed: int | None, as_json: bool, argv: list[str]) -> int:
    """The command after its options are checked (tests call it with their own cases)."""
    from labrig.formats import jsonout
    from labrig.record import shown_path
    from labrig.reproduce import results, session, write

    session.check_out(out)
    progress = None if as_json or not _isatty(sys.stdout) else _Progress()
    try:
        outcome = session.run(out, cases, readings, shipped, jobs=jobs, seed=seed,
                              progress=progress.update if progress else None)
    finally:
        if progress is not None:
            progress.close()
    res = results.build(outcome, readings, shipped, seed=seed, jobs=jobs, argv=argv)
    paths = write(res, out)
    failed = [e for e in res["runs"] if not e["ok"]]
    verdicts = {r: {c["id"]: c["verdict"] for c in v["claims"]}
                for r, v in res["by_reading"].items()}
    if as_json:
        print(jsonout.dumps({"out": str(out), **{k.replace(".", "_"): str(p)
                                                 for k, p in paths.items()},
                             "runs": len(res["runs"]), "failed": [e["case"] for e in failed],
                             "interrupted": outcome.interrupted, "claims": verdicts,
                             "wall_s": outcome.wall_s}))
    else:
        _scoreboard(res, verdicts)
        for e in failed:
            print(f"failed: {e['reading']} {e['case']}: {e['error']}", file=sys.stderr)
        print(f"{len(res['runs'])} runs in {outcome.wall_s:.1f} s; report: "
              f"{shown_path(paths['report.html'])} (also report.md, results.json)")
    if outcome.interrupted:
        if not as_json:
            print(f"interrupted: {len(res['runs'])} of {len(outcome.jobs)} runs finished "
                  f"(kept under {shown_path(out / 'runs')})", file=sys.stderr)
        return ExitCode.INTERRUPTED
    return ExitCode.INTERNAL if failed else ExitCode.OK


def _scoreboard(res: dict, verdicts: dict[str, dict[str, str]]) -> None:
    """The verdicts on screen: a rich table on a terminal, aligned plain text otherwise."""
    names = list(verdicts)
    if not names:
        return
    first = res["by_reading"][names[0]]["claims"]
    if _isatty(sys.stdout):
        from rich.console import Console
        from rich.table import Table

        style = {"holds": "green", "does not hold": "bold red", "not run": "dim"}
        t = Table(title="the paper's claims on the simulated rig")
        t.add_column("claim")
        t.add_column("source")
        for n in names:
            t.add_column(n + (" (rig files)" if n == res["shipped_reading"] else ""))
        for c in first:
            t.add_row(c["id"], c["source"],
                      *(f"[{style[v]}]{v}[/]" for v in (verdicts[n][c["id"]] for n in names)))
        Console().print(t)
        return
    width = max(len(c["id"]) for c in first)
    print(f"{'claim':<{width}}  " + "  ".join(f"{n:<14}" for n in names))
    for c in first:
        print(f"{c['id']:<{width}}  " + "  ".join(f"{verdicts[n][c['id']]:<14}" for n in names))


class _Progress:
    """rich's progress bar on the terminal: the runs, then the figures."""

    def __init__(self) -> None:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

        self._p = Progress(TextColumn("{task.description:<8}"), BarColumn(),
                           MofNCompleteColumn(), TextColumn("{task.fields[last]}"),
                           transient=False)
        self._tasks: dict[str, Any] = {}
        self._p.start()

    def update(self, kind: str, done: int, total: int, text: str) -> None:
        label = "runs" if kind == "run" else "figures"
        if kind not in self._tasks:
            self._tasks[kind] = self._p.add_task(label, total=total, last="")
        self._p.update(self._tasks[kind], completed=done, total=total, last=text)

    def close(self) -> None:
        self._p.stop()


def _isatty(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False
