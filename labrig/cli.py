"""The ``labrig`` command. Exit codes: 0 ok · 1 internal error · 2 bad input · 3 interlock · 130 interrupted."""

from __future__ import annotations

import argparse
import errno
import math
import signal
import sys
import threading
from typing import Sequence

import numpy as np

from labrig import __version__, jsonout
from labrig.errors import BadInput, clip

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_INTERLOCK, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line and exit code 2 (its default is 2 too,
    but it prints the whole usage block first)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise BadInput(f"{self.prog}: {message}")


_FEEDBACK_HELP = ("what the law feeds back (with the rates too when the rate gains are on): angle, the hub "
                  "angle alone; angle+root, the angle and the root strain gauge; all, the angle and every "
                  "strain gauge (default: the rig file's controller.feedback)")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="labrig", description="Control and data acquisition for a flexible-structure slewing rig.")
    p.add_argument("--version", action="version", version=f"labrig {__version__}")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)
    d = sub.add_parser("design", help="controller gains and predicted closed-loop modes (Tables 3-5)")
    d.add_argument("--rig", default="solar-panel", help="shipped rig name or path to a rig file (default: solar-panel)")
    d.add_argument("--feedback", choices=("angle", "angle+root", "all"), default=None, help=_FEEDBACK_HELP)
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
    s.add_argument("--feedback", choices=("angle", "angle+root", "all"), default=None, help=_FEEDBACK_HELP)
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
    s.add_argument("--calibration", default=None, metavar="FILE",
                   help="arm with this calibration file (default: the newest valid one for the rig and backend)")
    s.add_argument("--allow-unstable", action="store_true",
                   help="arm even if the design model closed with these gains is unstable (experiments; "
                        "the limit_cycle interlock stops a run held on the voltage clamp)")
    s.add_argument("--bias-removal", action=argparse.BooleanOptionalAction, default=True,
                   help="measure the strain gauges' zero offsets at rest before arming and remove them "
                        "(default: on; the rig file's bias_removal: bounds refuse a moving beam)")
    s.add_argument("--overrun-limit", type=int, default=None, metavar="N",
                   help="also trip the loop watchdog after N consecutive overruns (default: off; the "
                        "watchdog always bounds the time between two commands, the rig file's "
                        "wiring.loop_watchdog)")
    s.add_argument("--rt", action="store_true", help="try real-time priority (SCHED_FIFO); never required")
    s.add_argument("--cpu", type=int, default=None, help="pin the loop to this CPU when the OS allows")
    s.add_argument("--spin", default=None, metavar="MS|full",
                   help="real time: 'full' (the default) never sleeps while armed (a busy core for the "
                        "run, fewest overruns); MS sleeps until MS milliseconds before each deadline, then spins")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--rerun", default=None, metavar="SINK",
                   help="live view: spawn (a viewer on 127.0.0.1; a --virtual run's is sent the recording "
                        "afterwards) | connect[=URL] | serve[=PORT] (127.0.0.1 only; prints the URL to open) | "
                        "save=FILE.rrd | off (default: off in CI or without a display, else spawn)")
    s.set_defaults(func=_cmd_slew)

    e = sub.add_parser("emulate", help="serve the simulated rig as a serial device on a new pty")
    e.add_argument("--rig", default="solar-panel", help="shipped rig name or path (default: solar-panel)")
    e.add_argument("--seed", type=int, default=None, help="simulated rig's random seed")
    e.add_argument("--spin", default=None, metavar="MS",
                   help="milliseconds the device spins before each sample instant, as slew's --spin "
                        "(default 0: it waits in select alone)")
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
        print(jsonout.dumps(rep))
    else:
        print(format_design(rep))
    return EXIT_OK


def _spin(value: str | None, command: str = "slew") -> float | None:
    """--spin: milliseconds of spin before each deadline, in s; 'full' (and no option) is None, the
    loop's whole-period spin (slew only: the device emulator has no whole-period spin)."""
    if value is None or (value == "full" and command == "slew"):
        return None
    try:
        ms = float(value)
    except ValueError:
        ms = math.nan
    if not (math.isfinite(ms) and ms >= 0.0):
        what = "milliseconds >= 0 or 'full'" if command == "slew" else "milliseconds >= 0"
        raise BadInput(f"labrig {command}: --spin must be {what}, got {value[:40]!r}")
    return ms * 1e-3


# The largest a slew's options may ask for: the loop reserves its per-tick columns for the whole
# run before arming (an hour at 1 kHz is ~0.3 GB), and the simulated rig samples at --rate.
MAX_RUN_S, MAX_RATE_HZ = 3600.0, 10_000.0


def _positive(name: str, value: float | None, most: float | None = None) -> None:
    if value is not None and not (np.isfinite(value) and value > 0):
        raise BadInput(f"labrig slew: {name} must be > 0, got {value}")
    if value is not None and most is not None and value > most:
        raise BadInput(f"labrig slew: {name} must be at most {most:g}, got {value:g}")


def _cmd_slew(args: argparse.Namespace) -> int:
    from labrig import config
    from labrig.rig import build_rig, check_port

    for name, value, most in (("--time", args.time, MAX_RUN_S), ("--duration", args.duration, MAX_RUN_S),
                              ("--rate", args.rate, MAX_RATE_HZ)):
        _positive(name, value, most)
    if args.overrun_limit is not None and args.overrun_limit < 1:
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
    _check_environment(args)             # the recording root, the live view's needs: before the rig is built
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


def _check_environment(args: argparse.Namespace) -> None:
    """What a slew needs of the machine besides the rig, refused with one line (exit 2) before
    anything is connected or armed: a recording root that can take a run directory, and what the
    --rerun sink needs (a display, a writable file, a free port)."""
    from labrig.live import check_sink
    from labrig.record import check_root

    if not args.no_record:
        check_root(args.record, what="labrig slew: --record")
    check_sink(args.rerun, who="labrig slew: --rerun")


def _slew_on(rig, cfg, args: argparse.Namespace) -> int:
    from pathlib import Path

    from labrig.calib_cmd import apply_calibration, slew_calibration
    from labrig.control import design
    from labrig.control.law import LawOptions
    from labrig.live import build_stream, sink_kind
    from labrig.loop import SlewLoop, SlewOptions
    from labrig.slew_report import format_slew, slew_json

    spin_s = _spin(args.spin)

    # --calibration FILE, or the newest valid one (the serial device asked first which rig it serves).
    cal, cal_warning = slew_calibration(rig, args.calibration, args.port)
    if cal is not None:
        apply_calibration(rig, cal)
    d = design(cfg, torque_shaping=args.torque_shaping and args.gains == "design",
               velocity_gains=args.velocity_gains)
    target = math.radians(args.deg) if args.deg is not None else cfg.controller.slew_angle
    opts = SlewOptions(target=target, duration=args.duration, rate_hz=args.rate, realtime=not args.virtual,
                       law=LawOptions(feedback=args.feedback or cfg.controller.feedback, gains=args.gains,
                                      time_varying=args.time_varying, torque_shaping=args.torque_shaping,
                                      velocity_gains=args.velocity_gains),
                       record_root=None if args.no_record else Path(args.record), rt_priority=args.rt,
                       overrun_limit=args.overrun_limit, calibration=cal,
                       calibration_note=cal_warning,     # the loop warns with it (text, --json, events)
                       cpu=args.cpu, spin_s=spin_s, bias_removal=args.bias_removal,
                       allow_unstable=args.allow_unstable)

    # A virtual run is over in moments: a spawned viewer gets it from its recording afterwards
    # (labrig view, in a process of its own), so the run never waits for a viewer to start.
    replay_later = args.virtual and not args.no_record and sink_kind(args.rerun) == "spawn"
    stream = None if replay_later else build_stream(args.rerun, cfg, rate_hz=args.rate,
                                                    torque_shaping=args.torque_shaping,
                                                    warn=lambda text: print(f"warning: {text}", file=sys.stderr))
    opts.stream = stream
    # Warnings are printed as they arise (before arming for those of the checks), once; on a
    # terminal, a live status line besides (labrig.status).
    shown: list[str] = []
    status = None
    if not args.json and _isatty(sys.stdout):
        from labrig.status import StatusLine

        status = StatusLine(sys.stdout)

    def on_event(ev: dict) -> None:
        if ev["name"] == "warning" and not args.json:
            shown.append(ev["text"])
            print(f"warning: {ev['text']}", file=sys.stderr, flush=True)
        if status is not None:
            status.event(ev)

    opts.on_event = on_event
    loop = SlewLoop(rig, d, opts)
    if status is not None:
        status.attach(loop)
    if stream is not None:
        stream.watch_events(loop.events)
    try:
        result = loop.run()
    finally:
        if status is not None:
            status.close()
        drops = stream.close() if stream is not None else 0
    result.summary["stream_drops"] = result.summary.get("stream_drops", 0) + drops
    if replay_later and result.record_dir is not None:
        from labrig.view_cmd import replay_detached

        replay_detached(result.record_dir)
        if not args.json:
            print(f"viewer: the run is replayed into a viewer (labrig view {result.record_dir})", file=sys.stderr)
    if args.json:
        print(jsonout.dumps(slew_json(result)))      # strict JSON: a metric that is NaN is null
    elif result.summary["loop"]["ticks"] == 0 and result.interlocks:
        # Stopped before the first tick (a device that is not what the rig file says, a port
        # that answers nothing): the slew's screen would be all dashes; the reason is one line.
        first = result.interlocks[0]
        where = f"; recording {result.record_dir}" if result.record_dir is not None else ""
        print(f"error: {first['interlock']}: {first.get('detail', '')} (never armed{where})", file=sys.stderr)
    else:
        for w in result.warnings:
            if w not in shown:
                print(f"warning: {w}", file=sys.stderr)
        print(format_slew(result))
    return result.exit_code


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class Terminated(KeyboardInterrupt):
    """SIGTERM outside the armed loop (which handles it itself): building, designing, reporting."""


# Besides SIGINT (KeyboardInterrupt): the signals that end the process, each an interruption (exit
# 130, the rig made safe on the way out). SIGHUP: the terminal or the SSH session closed;
# SIGQUIT: Ctrl-\\ (by default a core dump, which would skip the safe stop).
_ENDING_SIGNALS = ("SIGTERM", "SIGHUP", "SIGQUIT")


def _on_sigterm(signum, frame) -> None:
    raise Terminated()


def _cmd_emulate(args: argparse.Namespace) -> int:
    from labrig.sim import emulator

    spin = _spin(args.spin, "emulate")
    return emulator.serve_on_new_pty(args.rig, seed=args.seed, spin_s=emulator.SPIN_S if spin is None else spin)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # SIGTERM, SIGHUP and SIGQUIT are interruptions like Ctrl-C wherever they land (exit 130, the
    # rig made safe on the way out); the loop installs its own while armed and puts these back.
    saved = {}
    if threading.current_thread() is threading.main_thread():
        for name in _ENDING_SIGNALS:
            sig = getattr(signal, name, None)
            if sig is not None:
                saved[sig] = signal.signal(sig, _on_sigterm)
    try:
        return _main(argv)
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


def _main(argv: list[str]) -> int:
    try:
        args = _parser().parse_args(argv)
        if not getattr(args, "command", None):
            raise BadInput("labrig: a command is required (design, slew, calibrate, view, emulate); see labrig --help")
        return args.func(args)
    except BadInput as exc:
        _say(f"error: {exc}")
        return exc.exit_code
    except KeyboardInterrupt as exc:
        _say("terminated" if isinstance(exc, Terminated) else "interrupted")
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK
    except OSError as exc:
        if exc.errno == errno.EIO:       # the terminal is gone (SIGHUP's aftermath): nothing to print on
            return EXIT_INTERRUPTED
        _say(f"internal error: {exc.__class__.__name__}: {clip(str(exc), 300)} (please report it)")
        return EXIT_INTERNAL
    except Exception as exc:  # an internal error: say what it was, once, without a traceback wall
        _say(f"internal error: {exc.__class__.__name__}: {clip(str(exc), 300)} (please report it)")
        return EXIT_INTERNAL


def _say(line: str) -> None:
    """The one line of an error or a stop, on stderr; a terminal that is gone swallows it."""
    try:
        print(line, file=sys.stderr)
    except (OSError, ValueError):
        pass


if __name__ == "__main__":
    sys.exit(main())
