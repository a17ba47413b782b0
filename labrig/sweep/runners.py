"""The runners: every (sample, law) not yet finished, run serially or on Dask, each row stored the
moment it is back (``labrig.sweep.store``).

Dask (``dask.distributed``): by default a ``LocalCluster`` of ``workers`` processes of one thread
each on this machine, bound to 127.0.0.1, its dashboard off, started and stopped here; with an
``address`` (``tcp://HOST:PORT``), the cluster of that scheduler. One task per run
(``run.run_one``: the sweep travels with it, so a worker needs labrig installed but none of the
user's files). A worker that dies has its tasks rerun on the others by the scheduler; a task that
fails for good (its exception, or ``KilledWorker`` after the scheduler's allowed failures) is a
row with that error. Each run's key is stored once: the runner writes what ``as_completed``
yields, once per future.

An interruption (Ctrl-C, SIGTERM as ``KeyboardInterrupt``) cancels the outstanding tasks, stops a
local cluster and propagates; the finished rows are on disk.
"""

from __future__ import annotations

import logging
import math
import signal
import threading
from collections.abc import Callable, Iterable
from typing import Any

from labrig.errors import BadInput, ExitCode, clip
from labrig.sweep.draw import draw
from labrig.sweep.run import ERROR_CHARS, FIGURES, run_one
from labrig.sweep.spec import Sweep

__all__ = ["failed_row", "run_dask", "run_on", "run_serial"]

OnRow = Callable[[dict], None]
CONNECT_TIMEOUT_S = 10.0
# The local workers' Dask configuration, over this process's (each nanny hands it to its worker
# at every start, a restarted one included). No statistical profiler: it samples the stack of the
# thread running a slew every 10 ms for the dashboard's profile page (off here); on 1 worker, 8 of
# benchmarks/sweep.py's runs took 8.8 s of wall (8.0 s of that thread's CPU) with it against
# 7.8 s (7.5 s) without, the mean of 3 interleaved pairs on this machine, one BLAS thread each.
# The event loops' watchdog tick at 1 s instead of Dask's 20 ms, in the workers and in this
# process (the local cluster's scheduler and nannies): it only times how long a loop was blocked,
# for a warning after distributed.admin.tick.limit (3 s), yet waking 50 times a second cost the
# idle cluster 0.24 s of this process's CPU and 0.08–0.10 s of each worker's in 5 s (0.11 and 0.04
# at 1 s): on 2 cores with 2 workers busy, CPU taken from the slews.
TICK_INTERVAL = "1s"
WORKER_CONFIG = {"worker": {"profile": {"enabled": False}},
                 "admin": {"tick": {"interval": TICK_INTERVAL}}}


def _worker_config() -> dict:
    """The Dask configuration for a nanny's ``config``: the nanny merges it into this process's
    one level deep only (a key of its replaces that whole section), so the whole ``distributed``
    section, deep-merged with ``WORKER_CONFIG``."""
    import dask.config

    return {"distributed": dask.config.merge(dask.config.get("distributed"), WORKER_CONFIG)}


def failed_row(sweep: Sweep, sample: int, law: str, error: str) -> dict:
    """The row of a run whose task failed outside ``run_one`` (a worker lost for good)."""
    d = draw(sweep, sample)
    return {"sample": sample, "law": law, **d.columns, **{f: math.nan for f in FIGURES},
            "rig_seed": d.rig_seed, "ticks": 0, "overruns": 0, "voltage_clamp_ticks": 0,
            "interlock": "", "interlocks": "", "exit_status": "internal error",
            "exit_code": int(ExitCode.INTERNAL), "error": clip(error, ERROR_CHARS),
            "warnings": "", "wall_s": math.nan}


def run_serial(sweep: Sweep, keys: Iterable[tuple[int, str]], on_row: OnRow) -> None:
    """Each run in this process, in order."""
    for sample, law in keys:
        on_row(run_one(sweep, sample, law))


def _client(address: str | None, workers: int,
            dashboard: int | None = None) -> tuple[Any, Any]:
    """A Client, and the LocalCluster it owns (None for a scheduler given by address);
    ``dashboard``: the local cluster's dashboard on this port of 127.0.0.1 (0: a free one)."""
    import dask.config
    from distributed import Client, LocalCluster

    if dashboard is not None:
        try:
            import bokeh  # noqa: F401 - distributed serves its dashboard with it
        except ImportError:
            raise BadInput("labrig sweep: --dashboard needs bokeh (pip install bokeh)") from None

    if address is not None:
        try:
            return Client(address, timeout=CONNECT_TIMEOUT_S), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise BadInput(f"labrig sweep: --scheduler {clip(address, 80)}: no Dask scheduler "
                           f"answers ({exc.__class__.__name__}: {clip(str(exc), 120)})") from None
    # A terminal's Ctrl-C reaches the whole process group: the workers would each die of it with
    # a traceback while the command cancels their tasks. While the cluster starts, SIGINT is
    # ignored (a disposition the worker processes inherit across exec, so Python and asyncio in
    # them leave it ignored) and blocked (so the cluster's own thread never takes it). A Ctrl-C
    # in those seconds of start-up is lost: the next one stops the sweep.
    block = threading.current_thread() is threading.main_thread()
    previous = None
    if block:
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        # dashboard_address=None turns the dashboard off, but the scheduler still serves its
        # small HTTP routes (health, info) on its host, by default at port 8787 (a warning when
        # taken): any free port of 127.0.0.1 instead.
        web = ({"dashboard_address": None,
                "scheduler_kwargs": {"dashboard_address": "127.0.0.1:0"}} if dashboard is None
               else {"dashboard_address": f"127.0.0.1:{dashboard}"})
        with dask.config.set({"distributed.admin.tick.interval": TICK_INTERVAL}):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", silence_logs=logging.ERROR,
                                   config=_worker_config(), **web)
    finally:
        if block:
            signal.signal(signal.SIGINT, previous)
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    try:
        return Client(cluster), cluster
    except BaseException:
        cluster.close()
        raise


def run_dask(sweep: Sweep, keys: Iterable[tuple[int, str]], on_row: OnRow, *,
             address: str | None = None, workers: int = 2, dashboard: int | None = None,
             on_dashboard: Callable[[str], None] | None = None) -> None:
    """Each run a Dask task; rows handed to ``on_row`` as they complete. ``dashboard``: the local
    cluster's dashboard port on 127.0.0.1, its link handed to ``on_dashboard``."""
    keys = list(keys)
    client, cluster = _client(address, workers, dashboard)
    if dashboard is not None and on_dashboard is not None:
        on_dashboard(str(client.dashboard_link))
    try:
        run_on(client, sweep, keys, on_row)
    except KeyboardInterrupt:
        # Stopped by the user: what the scheduler then logs of the keys it loses ("Couldn't
        # gather keys") is not an error of the sweep, and the screen keeps its two lines.
        logging.getLogger("distributed").setLevel(logging.CRITICAL)
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_on(client: Any, sweep: Sweep, keys: Iterable[tuple[int, str]], on_row: OnRow) -> None:
    """Each run a task of ``client``'s cluster (which the caller owns: benchmarks/sweep.py times
    the runs apart from the cluster's start); rows handed to ``on_row`` as they complete, the
    outstanding tasks cancelled on the way out."""
    from distributed import as_completed

    futures: dict[Any, tuple[int, str]] = {}
    try:
        for sample, law in keys:
            fut = client.submit(run_one, sweep, sample, law, pure=False)
            futures[fut] = (sample, law)
        for fut in as_completed(list(futures)):
            sample, law = futures[fut]
            if fut.status == "finished":
                row = fut.result()
            else:                              # raised past run_one, or a worker lost for good
                exc = fut.exception()
                row = failed_row(sweep, sample, law, f"{exc.__class__.__name__}: {exc}")
            on_row(row)
            fut.release()
    finally:
        outstanding = [f for f in futures if f.status == "pending"]
        if outstanding:
            client.cancel(outstanding)
