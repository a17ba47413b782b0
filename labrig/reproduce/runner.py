"""The cases' slews in parallel processes, each recorded like any slew, and the figures drawn there.

One slew is ``labrig slew --virtual``'s path (labrig.commands.slew, as labrig.sweep.run takes it):
the rig file's data with the reading's and the case's dotted overrides set, validated
(``labrig.config.from_data``), the in-process simulated rig from the backend registry
(``labrig.rig.build_rig``, virtual time), the law designed (``labrig.control.design``) and run by
``labrig.loop.SlewLoop``, recorded into a run directory of its own. Unlike ``labrig slew`` no
calibration file is looked up: the loop arms on the rig file's nominal constants, so the report
does not depend on the user's calibration store (the simulated rig's true constants still differ
from them, as a real rig's do).

The processes are ``spawn``ed (no fork of a parent's threads or its BLAS), each pinned to one
BLAS thread (two cores, two processes: more threads only contend), and ignore SIGINT: the parent
decides what Ctrl-C means (labrig.commands.reproduce: the running slews finish, the pending are
cancelled). A case that raises is a failed result with its one line, never a failed command.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from labrig.reproduce.cases import Case

__all__ = ["DrawJob", "Job", "Pool", "draw_job", "run_job"]

RATE_HZ = 1000.0
ERROR_CHARS = 400
# BLAS and OpenMP thread counts, set in the environment the workers are spawned with.
_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@dataclass(frozen=True)
class Job:
    """One case under one reading, recorded into ``run_dir``."""

    case: Case
    reading: str
    reading_overrides: tuple[tuple[str, Any], ...]
    seed: int | None
    run_dir: str


@dataclass(frozen=True)
class DrawJob:
    """One figure: the runs of a group side by side (labrig.report.plot.draw), into ``out``."""

    reading: str
    group: str
    runs: tuple[str, ...]
    out: str
    titles: tuple[str, ...]


def rig_data(rig: str) -> tuple[dict, str]:
    """A rig file's parsed data and its source name, as ``labrig.config.load`` reads it."""
    from labrig import config
    from labrig.formats import safe_yaml

    cfg = config.load(rig)                   # the rig's own checks first: one line if bad
    path = config.resolve(rig)
    return safe_yaml.parse(safe_yaml.read_text(path, cfg.source), cfg.source), cfg.source


def case_config(case: Case, overrides: Mapping[str, Any] | Sequence[tuple[str, Any]],
                seed: int | None = None) -> Any:
    """The case's rig: the rig file's data with the reading's overrides, then the case's, set
    at their dotted keys (labrig.sweep.draw.drawn_data), validated, with the case's t_f. A seed
    is set as the rig file's ``sim.seed`` (not build_rig's seed=), so the recording's meta.json
    names the seed the simulated rig ran with."""
    from labrig import config
    from labrig.sweep.draw import drawn_data

    data, src = rig_data(case.rig)
    seeded = {} if seed is None else {"sim.seed": int(seed)}
    data = drawn_data(data, {**dict(overrides), **dict(case.overrides), **seeded})
    # As labrig slew sets it: the rig file as the gains need it (Table 2's weights for table2),
    # then the slew time.
    cfg = config.with_gains(config.from_data(data, src), case.gains)
    return cfg.replace(controller={"slew_time": case.slew_time})


def run_job(job: Job) -> dict[str, Any]:
    """The job's slew, recorded: a result dict (case, reading, run_dir, exit, wall and CPU time,
    the predicted closed-loop modes of the gains that ran, or the error's one line)."""
    started, cpu0 = time.perf_counter(), time.process_time()
    out: dict[str, Any] = {"case": job.case.name, "reading": job.reading, "run_dir": job.run_dir,
                           "ok": False, "error": None, "exit_code": None, "exit_status": None,
                           "predicted": None}
    try:
        out.update(_slew(job))
        out["ok"] = True
    except Exception as exc:     # a bad override, a degenerate design, a bug: the case says which
        from labrig.errors import BadInput, clip

        text = str(exc) if isinstance(exc, BadInput) else f"{exc.__class__.__name__}: {exc}"
        out["error"] = clip(text.replace("\n", " "), ERROR_CHARS)
    out["wall_s"] = time.perf_counter() - started
    out["cpu_s"] = time.process_time() - cpu0
    return out


def _slew(job: Job) -> dict[str, Any]:
    from labrig.analysis.run_modes import predicted_modes
    from labrig.control.law import LawOptions, design_for
    from labrig.loop import SlewLoop, SlewOptions
    from labrig.rig import build_rig

    case = job.case
    cfg = case_config(case, job.reading_overrides, job.seed)
    law = LawOptions(feedback=case.feedback, gains=case.gains, time_varying=case.time_varying,
                     torque_shaping=case.torque_shaping)
    d = design_for(cfg, law)        # as labrig slew designs it
    rig = build_rig(cfg, "sim", max_sample_age=None, realtime=False,
                    sample_rate=RATE_HZ)
    try:
        opts = SlewOptions(target=math.radians(case.target_deg), duration=case.duration,
                           rate_hz=RATE_HZ, realtime=False, law=law, record_root=None,
                           record_dir=Path(job.run_dir), calibration=None,
                           install_signals=False)
        loop = SlewLoop(rig, d, opts)
        result = loop.run()
    finally:
        rig.release()
    # The whole predicted table (the summary keeps only the modes ERA matched): the design model
    # closed with the gains that ran, as the loop's summary predicts them.
    predicted = predicted_modes(d, loop.law.g, loop.law.torque)
    return {"exit_code": int(result.exit_code), "exit_status": str(result.exit_status),
            "predicted": predicted}


def draw_job(job: DrawJob) -> dict[str, Any]:
    """One figure drawn (labrig.report.plot.draw): {path, panels, error: None} or {error}."""
    started = time.perf_counter()
    try:
        from labrig.report.plot import draw

        res = draw([Path(r) for r in job.runs], Path(job.out), titles=list(job.titles))
        out: dict[str, Any] = {"path": str(res.path), "panels": list(res.panels),
                               "error": None}
    except Exception as exc:
        from labrig.errors import clip

        out = {"path": None, "panels": [],
               "error": clip(f"{exc.__class__.__name__}: {exc}".replace("\n", " "), ERROR_CHARS)}
    out["wall_s"] = time.perf_counter() - started
    return out


def _init_worker() -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)     # Ctrl-C is the parent's to handle


@contextlib.contextmanager
def _one_blas_thread() -> Iterator[None]:
    """The environment spawned workers inherit: one BLAS thread each, unless the user set it."""
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    for k in _THREAD_VARS:
        os.environ.setdefault(k, "1")
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class Pool:
    """``jobs`` spawned worker processes; ``submit`` a run or a draw, ``wait_any`` for results.

    Workers start when work is first submitted (ProcessPoolExecutor spawns on demand), so every
    submit happens with the one-BLAS-thread environment in place."""

    def __init__(self, jobs: int) -> None:
        import multiprocessing

        self.jobs = jobs
        self._ex = ProcessPoolExecutor(max_workers=jobs,
                                       mp_context=multiprocessing.get_context("spawn"),
                                       initializer=_init_worker)
        self.pending: dict[Future, Any] = {}

    def submit(self, fn: Callable[[Any], dict], job: Any) -> None:
        with _one_blas_thread():
            self.pending[self._ex.submit(fn, job)] = job

    def wait_any(self) -> list[tuple[Any, dict | None, BaseException | None]]:
        """The jobs that finished: (job, result, None), or (job, None, the exception) for one
        whose process died (a killed or crashed worker: BrokenProcessPool)."""
        done, _ = wait(list(self.pending), return_when=FIRST_COMPLETED)
        out = []
        for f in done:
            job = self.pending.pop(f)
            exc = f.exception()
            out.append((job, None, exc) if exc is not None else (job, f.result(), None))
        return out

    def kill(self) -> None:
        """End the worker processes now (a second Ctrl-C): their runs are left as they stand."""
        for p in list(getattr(self._ex, "_processes", {}).values()):
            with contextlib.suppress(OSError):
                p.terminate()
        self.pending.clear()
        self._ex.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        self._ex.shutdown(wait=True, cancel_futures=True)
