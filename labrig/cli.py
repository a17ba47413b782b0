"""The ``labrig`` command. Exit codes: 0 ok · 1 internal error · 2 bad input · 3 interlock · 130 interrupted."""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
from typing import Sequence

import numpy as np

from labrig import __version__
from labrig.errors import BadInput

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_INTERLOCK, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line and exit code 2 (its default is 2 too,
    but it prints the whole usage block first)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise BadInput(f"{self.prog}: {message}")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="labrig", description="Control and data acquisition for a flexible-structure slewing rig.")
    p.add_argument("--version", action="version", version=f"labrig {__version__}")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)
    d = sub.add_parser("design", help="controller gains and predicted closed-loop modes (Tables 3-5)")
    d.add_argument("--rig", default="steel-beam", help="shipped rig name or path to a rig file (default: steel-beam)")
    d.add_argument("--feedback", choices=("angle", "angle+root", "all"), default=None,
                   help="which measurements are fed back (default: the rig file's)")
    d.add_argument("--torque-shaping", action="store_true", help="design with the torque-shaping state")
    d.add_argument("--velocity-gains", action=argparse.BooleanOptionalAction, default=None,
                   help="keep the rate gains in the closed loop (default: the rig file's controller.velocity_gains)")
    d.add_argument("--terminal", choices=("angle", "all"), default=None,
                   help="terminal constraint of the time-varying law: the angle only, or angle and every "
                        "strain (the paper's rank-4 H) (default: the rig file's controller.H)")
    d.add_argument("--schedule-rate", type=float, default=1000.0, metavar="HZ",
                   help="rate of the time-varying gain schedule computed over t_f (default 1000)")
    d.add_argument("--json", action="store_true", help="print one JSON object")
    d.set_defaults(func=_cmd_design)

    s = sub.add_parser("slew", help="a closed-loop slew with safety interlocks, recorded in full")
    s.add_argument("--deg", type=float, default=None,
                   help="target hub angle in degrees from the pot zero (default: the rig file's slew angle)")
    s.add_argument("--rig", default="solar-panel", help="shipped rig name or path (default: solar-panel)")
    s.add_argument("--backend", default="sim",
                   help="DAQ backend: sim (the simulated rig, in this process; the default), emulator (the "
                        "simulated rig as a serial device in its own process), serial (a labrig I/O device, --port)")
    s.add_argument("--port", default=None, metavar="PATH", help="serial port of the serial backend")
    s.add_argument("--time", type=float, default=None, metavar="S", help="slew time t_f in s (default: rig file)")
    s.add_argument("--duration", type=float, default=None, metavar="S",
                   help="run time in s (default: slew time + the rig file's controller.settle_time)")
    s.add_argument("--feedback", choices=("angle", "angle+root", "all"), default=None)
    s.add_argument("--gains", choices=("design", "paper"), default="design",
                   help="labrig's Eq. 43 gains or the paper's Table 3 gains (default: design)")
    s.add_argument("--time-varying", action="store_true", help="add the time-varying terms of Eqs. 40-41")
    s.add_argument("--torque-shaping", action="store_true", help="run the command as a first-order state")
    s.add_argument("--velocity-gains", action=argparse.BooleanOptionalAction, default=None,
                   help="feed back the rate gains too (default: the rig file's controller.velocity_gains)")
    s.add_argument("--terminal", choices=("angle", "all"), default=None,
                   help="what the time-varying law brings to rest at t_f: the angle only, or angle and every "
                        "strain (the paper's rank-4 H) (default: the rig file's controller.H)")
    s.add_argument("--rate", type=float, default=1000.0, metavar="HZ", help="loop rate (default 1000)")
    s.add_argument("--virtual", action="store_true", help="run as fast as possible instead of in real time")
    s.add_argument("--record", default="runs", metavar="DIR", help="root directory of run recordings (default: runs)")
    s.add_argument("--no-record", action="store_true", help="do not record the run")
    s.add_argument("--seed", type=int, default=None, help="simulated rig's random seed")
    s.add_argument("--overrun-limit", type=int, default=5, metavar="N",
                   help="consecutive overruns that trip the loop watchdog (default 5)")
    s.add_argument("--rt", action="store_true", help="try real-time priority (SCHED_FIFO); never required")
    s.add_argument("--cpu", type=int, default=None, help="pin the loop to this CPU when the OS allows")
    s.add_argument("--spin", default=None, metavar="MS|full",
                   help="real time: 'full' (the default) never sleeps while armed (a busy core for the "
                        "run, fewest overruns); MS sleeps until MS milliseconds before each deadline, then spins")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--rerun", default=None, metavar="SINK",
                   help="live view: spawn | connect[=URL] | serve[=PORT] (127.0.0.1 only) | save=FILE.rrd | off "
                        "(default: off in CI or without a display, else spawn)")
    s.set_defaults(func=_cmd_slew)

    e = sub.add_parser("emulate", help="serve the simulated rig as a serial device on a new pty")
    e.add_argument("--rig", default="solar-panel", help="shipped rig name or path (default: solar-panel)")
    e.add_argument("--seed", type=int, default=None, help="simulated rig's random seed")
    e.add_argument("--spin", type=float, default=None, metavar="S",
                   help="s the device spins before each sample instant (default 0: it waits in select alone)")
    e.set_defaults(func=_cmd_emulate)

    from labrig import calib_cmd

    calib_cmd.add_parser(sub)
    from labrig import view_cmd

    view_cmd.add_parser(sub)
    return p


def _with_terminal(cfg, terminal: str | None):
    """The rig file's terminal constraint, or the one asked for (--terminal angle|all)."""
    if terminal is None:
        return cfg
    return cfg.replace(controller={"H": "angle" if terminal == "angle" else "identity"})


def _cmd_design(args: argparse.Namespace) -> int:
    from labrig import config
    from labrig.report import design_report, format_design

    if not (args.schedule_rate > 0 and np.isfinite(args.schedule_rate)):
        raise BadInput(f"labrig design: --schedule-rate must be > 0 Hz, got {args.schedule_rate}")
    cfg = _with_terminal(config.load(args.rig), args.terminal)
    rep = design_report(cfg, feedback=args.feedback, torque_shaping=args.torque_shaping,
                        velocity_gains=args.velocity_gains, schedule_dt=1.0 / args.schedule_rate)
    if args.json:
        print(json.dumps(rep, allow_nan=False))
    else:
        print(format_design(rep))
    return EXIT_OK


def _spin(value: str | None) -> float | None:
    """--spin: milliseconds of spin before each deadline; 'full' (and no option) is None, the loop's
    whole-period spin."""
    if value is None or value == "full":
        return None
    try:
        ms = float(value)
    except ValueError:
        ms = math.nan
    if not (math.isfinite(ms) and ms >= 0.0):
        raise BadInput(f"labrig slew: --spin must be milliseconds >= 0 or 'full', got {value!r}")
    return ms * 1e-3


def _positive(name: str, value: float | None) -> None:
    if value is not None and not (np.isfinite(value) and value > 0):
        raise BadInput(f"labrig slew: {name} must be > 0, got {value}")


def _cmd_slew(args: argparse.Namespace) -> int:
    from labrig import config
    from labrig.rig import build_rig, check_port

    for name, value in (("--time", args.time), ("--duration", args.duration), ("--rate", args.rate)):
        _positive(name, value)
    if args.overrun_limit < 1:
        raise BadInput(f"labrig slew: --overrun-limit must be >= 1, got {args.overrun_limit}")
    if args.deg is not None and not np.isfinite(args.deg):
        raise BadInput(f"labrig slew: --deg must be a finite angle, got {args.deg}")
    _spin(args.spin)                     # checked before anything is built
    cfg = config.load(args.rig)
    if args.time is not None:
        if args.time <= cfg.controller.terminal_freeze:
            raise BadInput(f"labrig slew: --time must be longer than controller.terminal_freeze "
                           f"({cfg.controller.terminal_freeze:g} s), got {args.time}")
        cfg = cfg.replace(controller={"slew_time": args.time})
    cfg = _with_terminal(cfg, args.terminal)
    check_port("labrig slew", args.backend, args.port)
    if args.virtual and args.backend != "sim":
        raise BadInput(f"labrig slew: --virtual needs the in-process simulated rig (--backend sim), not {args.backend}")
    device_cpus = None
    if args.backend == "emulator":
        from labrig.sim.emulator import placement

        args.cpu, device_cpus = placement(args.cpu)     # the loop and the device each on its own CPU
    rig = build_rig(cfg, args.backend, seed=args.seed, max_sample_age=None, realtime=args.backend != "sim",
                    sample_rate=args.rate, port=args.port, device_cpus=device_cpus)
    try:
        return _slew_on(rig, cfg, args)
    finally:
        rig.release()


def _slew_on(rig, cfg, args: argparse.Namespace) -> int:
    from pathlib import Path

    from labrig.calib_cmd import apply_calibration, newest_valid
    from labrig.control import design
    from labrig.control.law import LawOptions
    from labrig.live import build_stream
    from labrig.loop import SlewLoop, SlewOptions
    from labrig.slew_report import format_slew, slew_json

    spin_s = _spin(args.spin)

    cal, cal_warning = newest_valid(cfg, args.backend)
    if cal is not None:
        apply_calibration(rig, cal)
    if cal is not None and cal_warning and not args.json:
        print(f"warning: {cal_warning}", file=sys.stderr)     # e.g. newer files were invalid and skipped
    d = design(cfg, torque_shaping=args.torque_shaping and args.gains == "design",
               velocity_gains=args.velocity_gains)
    target = math.radians(args.deg) if args.deg is not None else cfg.controller.slew_angle
    opts = SlewOptions(target=target, duration=args.duration, rate_hz=args.rate, realtime=not args.virtual,
                       law=LawOptions(feedback=args.feedback or cfg.controller.feedback, gains=args.gains,
                                      time_varying=args.time_varying, torque_shaping=args.torque_shaping,
                                      velocity_gains=args.velocity_gains),
                       record_root=None if args.no_record else Path(args.record), rt_priority=args.rt,
                       overrun_limit=args.overrun_limit, calibration=cal,
                       calibration_note=None if cal is not None else cal_warning,
                       cpu=args.cpu, spin_s=spin_s)

    stream = build_stream(args.rerun, cfg, rate_hz=args.rate, torque_shaping=args.torque_shaping,
                          warn=lambda text: print(f"warning: {text}", file=sys.stderr))
    opts.stream = stream
    loop = SlewLoop(rig, d, opts)
    if stream is not None:
        stream.watch_events(loop.events)
    try:
        result = loop.run()
    finally:
        drops = stream.close() if stream is not None else 0
    result.summary["stream_drops"] = result.summary.get("stream_drops", 0) + drops
    if args.json:
        print(json.dumps(slew_json(result), allow_nan=True))
    elif result.summary["loop"]["ticks"] == 0 and result.interlocks:
        # Stopped before the first tick (a device that is not what the rig file says, a port
        # that answers nothing): the slew's screen would be all dashes; the reason is one line.
        first = result.interlocks[0]
        where = f"; recording {result.record_dir}" if result.record_dir is not None else ""
        print(f"error: {first['interlock']}: {first.get('detail', '')} (never armed{where})", file=sys.stderr)
    else:
        for w in result.warnings:
            print(f"warning: {w}", file=sys.stderr)
        print(format_slew(result))
    return result.exit_code


class Terminated(KeyboardInterrupt):
    """SIGTERM outside the armed loop (which handles it itself): building, designing, reporting."""


def _on_sigterm(signum, frame) -> None:
    raise Terminated()


def _cmd_emulate(args: argparse.Namespace) -> int:
    from labrig.sim import emulator

    spin = emulator.SPIN_S if args.spin is None else args.spin
    return emulator.serve_on_new_pty(args.rig, seed=args.seed, spin_s=spin)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # SIGTERM is an interruption like Ctrl-C wherever it lands (exit 130, the rig made safe on the
    # way out); the loop installs its own while armed and puts this one back.
    old_term = signal.signal(signal.SIGTERM, _on_sigterm) if threading.current_thread() is threading.main_thread() \
        else None
    try:
        return _main(argv)
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


def _main(argv: list[str]) -> int:
    try:
        args = _parser().parse_args(argv)
        if not getattr(args, "command", None):
            raise BadInput("labrig: a command is required (design, slew, calibrate, view, emulate); see labrig --help")
        return args.func(args)
    except BadInput as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt as exc:
        print("terminated" if isinstance(exc, Terminated) else "interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK
    except Exception as exc:  # an internal error: say what it was, once, without a traceback wall
        print(f"internal error: {exc.__class__.__name__}: {exc} (please report it)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
