"""``labrig slew``: a closed-loop slew with safety interlocks, recorded in full.

The checks that need nothing built come first (the options, the rig file, the port, the
recording root, what the live view needs), then the rig is built from the backend registry, the
calibration chosen (``labrig.calibrations``), and the loop (``labrig.loop``) runs it; the screen
and the JSON object are ``labrig.report.slew``'s.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import sys
from typing import Any

import numpy as np

from labrig import backends
from labrig.commands.options import law as law_options
from labrig.commands.options import spin_seconds
from labrig.config import GAINS_CHOICES
from labrig.errors import BadInput
from labrig.formats import jsonout

NAME = "slew"
log = logging.getLogger(__name__)

# The largest a slew's options may ask for: the loop reserves its per-tick columns for the whole
# run before arming (an hour at 1 kHz is ~0.3 GB), and the simulated rig samples at --rate.
MAX_RUN_S, MAX_RATE_HZ = 3600.0, 10_000.0


def add_parser(subparsers: Any, parents: dict[str, argparse.ArgumentParser]) -> None:
    law = law_options(torque_shaping="run the command as a first-order state",
                      velocity_gains="feed back the rate gains too (default: the rig file's "
                                     "controller.velocity_gains)",
                      terminal="what the time-varying law brings to rest at t_f: the angle only, "
                               "or angle and every strain (the paper's rank-4 H) (default: the "
                               "rig file's controller.H)")
    shared = [parents[k] for k in ("rig", "backend", "feedback")] + [law]
    s = subparsers.add_parser(NAME, parents=shared + [parents["seed"], parents["json"]],
                              help="a closed-loop slew with safety interlocks, recorded in full")
    s.add_argument("--deg", type=float, default=None,
                   help="target hub angle in degrees from the pot zero (default: the rig file's "
                        "slew angle)")
    s.add_argument("--time", type=float, default=None, metavar="S",
                   help="slew time t_f in s (default: rig file)")
    s.add_argument("--duration", type=float, default=None, metavar="S",
                   help="run time in s (default: slew time + the rig file's "
                        "controller.settle_time)")
    s.add_argument("--gains", choices=GAINS_CHOICES, default="design",
                   help="design: labrig's Eq. 43 law for the rig file's weights (its default "
                        "law); table2: that design with the paper's Table 2 weights "
                        "(paper.weights); paper: Table 3's gains; paper-critical: Table 3's "
                        "critically damped gains (Fig. 6; its slew time, 4.5 s, unless --time) "
                        "(default: design)")
    s.add_argument("--time-varying", action="store_true",
                   help="add the time-varying terms of Eqs. 40-41")
    s.add_argument("--rate", type=float, default=1000.0, metavar="HZ",
                   help="loop rate (default 1000)")
    s.add_argument("--virtual", action="store_true",
                   help="run as fast as possible instead of in real time")
    s.add_argument("--record", default="runs", metavar="DIR",
                   help="root directory of run recordings (default: runs)")
    s.add_argument("--no-record", action="store_true", help="do not record the run")
    s.add_argument("--calibration", default=None, metavar="FILE",
                   help="arm with this calibration file (default: the newest valid one for the rig "
                        "and backend)")
    s.add_argument("--allow-unstable", action="store_true",
                   help="arm even if the design model closed with these gains is unstable "
                        "(experiments; the limit_cycle interlock stops a run held on the voltage "
                        "clamp)")
    s.add_argument("--bias-removal", action=argparse.BooleanOptionalAction, default=True,
                   help="measure the strain gauges' zero offsets at rest before arming and remove "
                        "them (default: on; the rig file's bias_removal: bounds refuse a moving "
                        "beam)")
    s.add_argument("--overrun-limit", type=int, default=None, metavar="N",
                   help="also trip the loop watchdog after N consecutive overruns (default: off; "
                        "the watchdog always bounds the time between two commands, the rig file's "
                        "wiring.loop_watchdog)")
    s.add_argument("--rt", action="store_true",
                   help="try real-time priority (SCHED_FIFO); never required")
    s.add_argument("--cpu", type=int, default=None,
                   help="pin the loop to this CPU when the OS allows")
    s.add_argument("--spin", default=None, metavar="MS|full",
                   help="real time: 'full' (the default) never sleeps while armed (a busy core for "
                        "the run, fewest overruns); MS sleeps until MS milliseconds before each "
                        "deadline, then spins")
    s.add_argument("--rerun", default=None, metavar="SINK",
                   help="live view: spawn (a viewer on 127.0.0.1; a --virtual run's is sent the "
                        "recording afterwards) | connect[=URL] | serve[=PORT] (127.0.0.1 only; "
                        "prints the URL to open) | save=FILE.rrd | off (default: off in CI or "
                        "without a display, else spawn)")
    s.set_defaults(func=run)


def _positive(name: str, value: float | None, most: float | None = None) -> None:
    if value is not None and not (np.isfinite(value) and value > 0):
        raise BadInput(f"labrig slew: {name} must be > 0, got {value}")
    if value is not None and most is not None and value > most:
        raise BadInput(f"labrig slew: {name} must be at most {most:g}, got {value:g}")


def run(args: argparse.Namespace) -> int:
    from labrig import config
    from labrig.rig import build_rig

    for name, value, most in (("--time", args.time, MAX_RUN_S),
                              ("--duration", args.duration, MAX_RUN_S),
                              ("--rate", args.rate, MAX_RATE_HZ)):
        _positive(name, value, most)
    if args.overrun_limit is not None and args.overrun_limit < 1:
        raise BadInput(f"labrig slew: --overrun-limit must be >= 1, got {args.overrun_limit}")
    if args.deg is not None and not np.isfinite(args.deg):
        raise BadInput(f"labrig slew: --deg must be a finite angle, got {args.deg}")
    spin_s = spin_seconds(args.spin)     # checked before anything is built
    cfg = config.with_gains(config.load(args.rig), args.gains)   # refused: no such gains here
    if args.time is not None:
        if args.time <= cfg.controller.terminal_freeze:
            raise BadInput(f"labrig slew: --time must be longer than controller.terminal_freeze "
                           f"({cfg.controller.terminal_freeze:g} s), got {args.time}")
        cfg = cfg.replace(controller={"slew_time": args.time})
    cfg = config.with_terminal(cfg, args.terminal)
    options = backends.given(args)
    backends.check_options("labrig slew", args.backend, options)
    in_process = backends.in_process(args.backend)   # False for an unknown one (build_rig refuses)
    if args.virtual and not in_process:
        raise BadInput(f"labrig slew: --virtual needs the in-process simulated rig "
                       f"(--backend sim), not {args.backend}")
    _check_environment(args)       # the recording root, the live view's needs: before the rig
    device_cpus = None
    entry = backends.REGISTRY.get(args.backend)
    if entry is not None and entry.spawns_device:      # the loop and the device each on a CPU
        args.cpu, device_cpus = backends.load(entry.name).placement(args.cpu)
    rig = build_rig(cfg, args.backend, seed=args.seed, max_sample_age=None, realtime=not in_process,
                    sample_rate=args.rate, options=options, device_cpus=device_cpus)
    try:
        return _slew_on(rig, cfg, args, spin_s)
    finally:
        rig.release()


def _check_environment(args: argparse.Namespace) -> None:
    """What a slew needs of the machine besides the rig, refused with one line (exit 2) before
    anything is connected or armed: a recording root that can take a run directory, and what the
    --rerun sink needs (a display, a writable file, a free port)."""
    from labrig.live import check_sink
    from labrig.record import check_root

    if not args.no_record:
        check_root(args.record, what="labrig slew: --record")
    check_sink(args.rerun, who="labrig slew: --rerun")


def _one_blas_thread(virtual: bool) -> Any:
    """A virtual slew's BLAS on one thread: its matrix exponentials (the sim's transitions, built as
    the run meets them) and the summary's ERA SVD are small, and a second BLAS thread on a loaded
    machine only contends with the loop's own (docs/benchmarks.md). A real-time run keeps the
    default: its transitions are built before arming."""
    if not virtual:
        return contextlib.nullcontext()
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


def _slew_on(rig: Any, cfg: Any, args: argparse.Namespace, spin_s: float | None) -> int:
    from pathlib import Path

    from labrig.calibrations import apply_calibration, slew_calibration
    from labrig.control.law import LawOptions, design_for
    from labrig.live import build_stream, sink_kind
    from labrig.loop import SlewLoop, SlewOptions
    from labrig.report.slew import format_slew, slew_json

    # --calibration FILE, or the newest valid one (a device asked first which rig it serves).
    cal, cal_warning = slew_calibration(rig, args.calibration, args.port)
    if cal is not None:
        apply_calibration(rig, cal)
    target = math.radians(args.deg) if args.deg is not None else cfg.controller.slew_angle
    law = LawOptions(feedback=args.feedback or cfg.controller.feedback, gains=args.gains,
                     time_varying=args.time_varying, torque_shaping=args.torque_shaping,
                     velocity_gains=args.velocity_gains)
    d = design_for(cfg, law)
    opts = SlewOptions(target=target, duration=args.duration, rate_hz=args.rate,
                       realtime=not args.virtual, law=law,
                       record_root=None if args.no_record else Path(args.record),
                       rt_priority=args.rt, overrun_limit=args.overrun_limit, calibration=cal,
                       calibration_note=cal_warning,   # the loop warns with it (text, json, events)
                       cpu=args.cpu, spin_s=spin_s, bias_removal=args.bias_removal,
                       allow_unstable=args.allow_unstable)

    # A virtual run is over in moments: a spawned viewer gets it from its recording afterwards
    # (labrig view, in a process of its own), so the run never waits for a viewer to start.
    replay_later = args.virtual and not args.no_record and sink_kind(args.rerun) == "spawn"
    stream = None if replay_later else build_stream(args.rerun, cfg, rate_hz=args.rate,
                                                    torque_shaping=args.torque_shaping)
    opts.stream = stream
    # Warnings are logged as they arise (before arming for those of the checks), once; on a
    # terminal, a live status line besides (labrig.report.status).
    shown: list[str] = []
    status = None
    if not args.json and _isatty(sys.stdout):
        from labrig.report.status import StatusLine

        status = StatusLine(sys.stdout)

    def on_event(ev: dict) -> None:
        if ev["name"] == "warning" and not args.json:
            shown.append(ev["text"])
            log.warning(ev["text"])
        if status is not None:
            status.event(ev)

    opts.on_event = on_event
    loop = SlewLoop(rig, d, opts)
    if status is not None:
        status.attach(loop)
    if stream is not None:
        stream.watch_events(loop.events)
    try:
        with _one_blas_thread(args.virtual):
            result = loop.run()
    finally:
        if status is not None:
            status.close()
        drops = stream.close() if stream is not None else 0
    result.summary["stream_drops"] = result.summary.get("stream_drops", 0) + drops
    if replay_later and result.record_dir is not None:
        from labrig.replay import replay_detached

        replay_detached(result.record_dir)
        if not args.json:
            print(f"viewer: the run is replayed into a viewer (labrig view {result.record_dir})",
                  file=sys.stderr)
    if args.json:
        print(jsonout.dumps(slew_json(result)))      # strict JSON: a metric that is NaN is null
    elif result.summary["loop"]["ticks"] == 0 and result.interlocks:
        # Stopped before the first tick (a device that is not what the rig file says, a port
        # that answers nothing): the slew's screen would be all dashes; the reason is one line.
        first = result.interlocks[0]
        where = f"; recording {result.record_dir}" if result.record_dir is not None else ""
        print(f"error: {first['interlock']}: {first.get('detail', '')} (never armed{where})",
              file=sys.stderr)
    else:
        for w in result.warnings:
            if w not in shown:
                log.warning(w)
        print(format_slew(result))
    return result.exit_code


def _isatty(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False
