"""One ``labrig reproduce``: the jobs (each case under each reading it runs under), the pool, the
figures drawn as their runs finish, and the outcome the report is made from.

Which case runs under which reading: the paper's figures (``Case.paper``) under every reading
asked for; labrig's own laws under the shipped reading (the rig files' own), or under the first
reading asked for when the shipped one is not. Every run is recorded into
``OUT/runs/<reading>_<case>``; each figure is drawn into ``OUT/figures/<reading>_<group>.png`` as
soon as its runs are done.

The output directory must be empty, absent, or one an earlier ``labrig reproduce`` wrote (it
holds the marker file ``.labrig-reproduce``): only then are its runs, figures and report files
replaced, so nothing else is ever deleted.
"""

from __future__ import annotations

import shutil
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from labrig.errors import BadInput
from labrig.reproduce.cases import Case
from labrig.reproduce.runner import DrawJob, Job, Pool, draw_job, run_job

__all__ = ["MARKER", "Outcome", "check_out", "plan", "run"]

MARKER = ".labrig-reproduce"
OURS = ("runs", "figures", "report.html", "report.md", "results.json")

# (event, done, total, text): "run" or "figure" finished, the counts so far
Progress = Callable[[str, int, int, str], None]


@dataclass
class Outcome:
    out: Path
    jobs: list[Job]
    results: dict[tuple[str, str], dict] = field(default_factory=dict)   # (reading, case) →
    figures: dict[tuple[str, str], dict] = field(default_factory=dict)   # (reading, group) →
    interrupted: bool = False
    wall_s: float = 0.0


def check_out(out: Path) -> Path:
    """``out`` made ready: created if absent; refused (one line) if it is a file, not writable,
    or a non-empty directory that an earlier labrig reproduce did not write."""
    from labrig.record import check_root, shown_path

    shown = shown_path(out)
    if out.exists() and not out.is_dir():
        raise BadInput(f"labrig reproduce: --out {shown}: a file is in the way, not a directory")
    if out.is_dir():
        try:
            names = {p.name for p in out.iterdir()}
        except OSError as exc:
            raise BadInput(f"labrig reproduce: --out {shown}: cannot be listed "
                           f"({exc.strerror})") from None
        if names and MARKER not in names:
            raise BadInput(f"labrig reproduce: --out {shown}: not empty and not written by "
                           f"labrig reproduce (no {MARKER}); give a new or empty directory")
    check_root(out, what="labrig reproduce: --out")     # creatable and writable, or one line
    try:
        (out / MARKER).write_text("written by labrig reproduce: its runs, figures and reports "
                                  "are replaced by the next run into this directory\n",
                                  encoding="utf-8")
        for name in OURS:
            p = out / name
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            elif p.exists() or p.is_symlink():
                p.unlink()
        (out / "runs").mkdir()
        (out / "figures").mkdir()
    except OSError as exc:
        raise BadInput(f"labrig reproduce: --out {shown}: cannot be written "
                       f"({exc.strerror})") from None
    return out


def plan(out: Path, cases: Sequence[Case], readings: Sequence[Any], shipped: str,
         seed: int | None) -> list[Job]:
    """The jobs: each case under the readings it runs under (module docstring)."""
    home = shipped if any(r.name == shipped for r in readings) else readings[0].name
    jobs = []
    for r in readings:
        for c in cases:
            if c.paper or r.name == home:
                jobs.append(Job(case=c, reading=r.name,
                                reading_overrides=tuple(dict(r.overrides).items()), seed=seed,
                                run_dir=str(out / "runs" / f"{r.name}_{c.name}")))
    return jobs


def _draw_for(out: Path, reading: str, group: str, jobs: list[Job],
              results: dict[tuple[str, str], dict]) -> DrawJob | None:
    """The figure of ``group`` under ``reading`` once all its runs are done (None until then,
    or when none of them recorded anything)."""
    mine = [j for j in jobs if j.reading == reading and j.case.group == group]
    if not mine or any((reading, j.case.name) not in results for j in mine):
        return None
    done = [j for j in mine if results[(reading, j.case.name)]["ok"]]
    if not done:
        return None
    return DrawJob(reading=reading, group=group, runs=tuple(j.run_dir for j in done),
                   out=str(out / "figures" / f"{reading}_{group}.png"),
                   titles=tuple(j.case.law for j in done))   # plot adds the run's name


def run(out: Path, cases: Sequence[Case], readings: Sequence[Any], shipped: str, *,
        jobs: int, seed: int | None, progress: Progress | None = None) -> Outcome:
    """Every job on a pool of ``jobs`` processes, each figure drawn when its runs are done.

    At most ``jobs`` jobs are handed to the pool at a time (a figure before the next slew), so a
    job not yet handed over can always be cancelled. KeyboardInterrupt: the jobs not started are
    dropped, the running ones finish (a second one ends them at once), and the outcome so far is
    returned with ``interrupted``."""
    started = time.perf_counter()
    todo = plan(out, cases, readings, shipped, seed)
    outcome = Outcome(out=out, jobs=todo)
    total_draws = len({(j.reading, j.case.group) for j in todo})
    queue: deque[tuple[Callable[[Any], dict], Any]] = deque((run_job, j) for j in todo)
    if progress is not None:                     # both counts on screen from the start
        progress("run", 0, len(todo), "")
        progress("figure", 0, total_draws, "")
    pool = Pool(jobs)
    killed = False
    try:
        try:
            _drain(pool, queue, outcome, total_draws, progress)
        except KeyboardInterrupt:
            outcome.interrupted = True
            queue.clear()
            try:
                while pool.pending:              # the running slews finish and are kept
                    for job, res, _exc in pool.wait_any():
                        if isinstance(job, Job) and res is not None:
                            outcome.results[(job.reading, job.case.name)] = res
            except KeyboardInterrupt:
                killed = True
                pool.kill()
    finally:
        if not killed:
            pool.close()
    outcome.wall_s = time.perf_counter() - started
    return outcome


def _drain(pool: Pool, queue: deque, outcome: Outcome, total_draws: int,
           progress: Progress | None) -> None:
    n_runs = len(outcome.jobs)
    while queue or pool.pending:
        while queue and len(pool.pending) < pool.jobs:
            pool.submit(*queue.popleft())
        for job, res, exc in pool.wait_any():
            if isinstance(job, Job):
                if res is None:            # its process died (killed, out of memory)
                    res = {"case": job.case.name, "reading": job.reading,
                           "run_dir": job.run_dir, "ok": False, "exit_code": None,
                           "exit_status": None, "predicted": None, "wall_s": None,
                           "cpu_s": None,
                           "error": f"the worker process died ({exc.__class__.__name__})"}
                outcome.results[(job.reading, job.case.name)] = res
                d = _draw_for(outcome.out, job.reading, job.case.group, outcome.jobs,
                              outcome.results)
                if d is not None:
                    queue.appendleft((draw_job, d))
                if progress is not None:
                    status = "ok" if res["ok"] else "failed"
                    progress("run", len(outcome.results), n_runs,
                             f"{job.reading} {job.case.name}: {status}")
            else:
                outcome.figures[(job.reading, job.group)] = res if res is not None else {
                    "path": None, "panels": [],
                    "error": f"the worker process died ({exc.__class__.__name__})"}
                if progress is not None:
                    progress("figure", len(outcome.figures), total_draws,
                             f"{job.reading} {job.group}")
