"""``labrig calibrate``: run the calibration procedures on a rig and write the calibration file.

Who sets the points: the simulated rig's fixture (``labrig.sim.setter``: in this process, or an
emulated device's over its link), the operator on hardware (``calibration.OperatorSetter``) —
each prompt waits inside :func:`keep_safe` (0 V, amplifier disabled, the link fed). What a valid
file holds, where it goes, which one is in force and the procedures' run: ``labrig.calibrations``;
the table and the JSON object: ``labrig.report.calibration``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from drivers.faults import DAQFault, LinkProtocol
from labrig import backends
from labrig.calibrations import (
    CalOptions,
    NotACalibration,
    calibrate,
    check_destination,
    device_record,
    keep_elsewhere,
    load_calibration,
    newest_valid,
    out_path,
    write,
)
from labrig.errors import BadInput, ExitCode, clip
from labrig.formats import jsonout
from labrig.report.calibration import format_table, summary_json
from labrig.sim.setter import LinkFixtureSetter, SimFixtureSetter

NAME = "calibrate"
SENSORS = ("zero", "angle", "strain", "all")
log = logging.getLogger(__name__)


class CalibrationStopped(BadInput):
    """A calibration stopped by a fault of the device or its link (the rig left at 0 V): one line,
    exit 3 as an interlock stop of a slew (a BadInput only for the CLI's one-line reporting)."""

    exit_code = ExitCode.INTERLOCK


def keep_safe(rig: Any):
    """What a person is waited for inside (``OperatorSetter(hold=...)``, the confirmation prompt):
    the amplifier disabled and braked, then the DAQ's ``keep_safe`` (0 V and outputs low written
    from a thread well inside the device watchdog, the arriving samples dropped, fresh ones
    after)."""
    rig.safe()
    return rig.daq.keep_safe()


def _ask(text: str) -> str:
    """A prompt on stderr (stdout is the result's: --json), the answer from stdin."""
    sys.stderr.write(text)
    sys.stderr.flush()
    return input()


def add_parser(subparsers: Any, parents: dict[str, argparse.ArgumentParser]) -> None:
    shared = [parents[k] for k in ("rig", "backend", "seed", "json")]
    c = subparsers.add_parser(NAME, parents=shared, help="calibrate c_p, c_s and the zero "
                              "offsets; write a calibration file")
    c.add_argument("--sensor", choices=SENSORS, default="all",
                   help="which procedure(s) to run (default: all)")
    c.add_argument("--points", type=int, default=None, metavar="N",
                   help="known angles per sweep, at least 5 (default: the rig file's, or 7)")
    c.add_argument("--samples", type=int, default=None, metavar="N",
                   help="samples averaged per point")
    c.add_argument("--method", choices=("load", "deflection"), default="load",
                   help="strain the beam by known tip loads or known tip deflections "
                        "(default: load)")
    c.add_argument("--yes", action="store_true",
                   help="start without asking; on the simulated rig or an emulated device the "
                        "fixture sets each point (unattended), on hardware the operator still sets "
                        "each one when prompted")
    c.add_argument("--out", default=None, metavar="FILE", help="write the calibration here")
    c.add_argument("--dir", default=None, metavar="DIR",
                   help="calibration directory (default: write to the per-user data directory, "
                        "$LABRIG_DATA_DIR or ~/.local/share/labrig, calibrations/; search it and "
                        "the rig file's calibration.directory)")
    c.add_argument("--show", action="store_true", help="print the calibration in force and exit")
    c.add_argument("--file", default=None, metavar="FILE",
                   help="with --show: this calibration file")
    c.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from labrig import config
    from labrig.rig import build_rig

    cfg = config.load(args.rig)
    if args.show:
        return _show(cfg, args)
    if args.points is not None and args.points < 5:
        raise BadInput(f"labrig calibrate: --points must be >= 5 (the pot fit needs 5 angles), "
                       f"got {args.points}")
    if args.samples is not None and args.samples < 2:
        raise BadInput(f"labrig calibrate: --samples must be >= 2, got {args.samples}")
    options = backends.given(args)
    backends.check_options("labrig calibrate", args.backend, options)
    if backends.is_simulated(args.backend) and not args.yes and not sys.stdin.isatty():
        raise BadInput("labrig calibrate: the simulated fixture sets every point; pass --yes to "
                       "run unattended")
    # Where the result goes, before a point is set (an operator may set every one).
    check_destination(cfg, _options(args))
    rig = build_rig(cfg, args.backend, seed=args.seed, options=options,
                    realtime=not backends.in_process(args.backend), device_fixture=True)
    try:
        return _calibrate_on(rig, cfg, args)
    finally:
        rig.release()


def _show(cfg: Any, args: argparse.Namespace) -> int:
    """``--show``: the calibration in force (or ``--file``), as a table or ``--json``."""
    if args.file is not None:
        cal = load_calibration(args.file, cfg)
    else:
        # Shown also when it would not arm hardware (c_p or c_s nominal): what --show is for.
        cal, why = newest_valid(cfg, args.backend, args.dir, fitted=False)
        if cal is None:
            raise BadInput(f"labrig calibrate --show: {why.split(';')[0]}")
    print(jsonout.dumps(summary_json(cal, cal["file"])) if args.json else
          format_table(cal, cal["file"]))
    return ExitCode.OK


def _options(args: argparse.Namespace) -> CalOptions:
    return CalOptions(sensors=args.sensor, points=args.points, samples=args.samples,
                      method=args.method, directory=None if args.dir is None else Path(args.dir),
                      out=None if args.out is None else Path(args.out),
                      progress=lambda line: print(line, file=sys.stderr, flush=True))


def _calibrate_on(rig: Any, cfg: Any, args: argparse.Namespace) -> int:
    from calibration import Aborted, CalibrationError
    from labrig.safety import interlock_for

    opts = _options(args)
    try:
        doc, setter = _procedures(rig, cfg, args, opts)
    except NotACalibration as exc:
        # Every point was set: keep what was measured (not in force) for the one who must look.
        kept = keep_elsewhere(exc.doc, out_path(cfg, exc.doc, opts))
        where = (f"the result is kept in {kept} (not in force)" if kept is not None else
                 "nothing written")
        what = str(exc).removeprefix("<new calibration>: ")
        raise BadInput(clip(f"labrig calibrate: {what}; {where}", 600)) from None
    except Aborted as exc:
        text = str(exc) if str(exc).startswith("aborted") else f"aborted ({exc})"
        raise BadInput(f"labrig calibrate: {text}; nothing written") from None
    except CalibrationError as exc:
        raise BadInput(f"labrig calibrate: {exc}; nothing written") from None
    except LinkProtocol as exc:
        raise BadInput(f"labrig calibrate: link_protocol: {exc}; nothing written") from None
    except DAQFault as exc:
        raise CalibrationStopped(f"labrig calibrate: {interlock_for(exc)}: {exc}; the rig is at "
                                 "0 V, nothing written") from None
    if isinstance(setter, LinkFixtureSetter) and setter.release_error is not None:
        log.warning(f"the emulated fixture was not released: {setter.release_error}")
    path = _write(cfg, doc, opts)
    print(jsonout.dumps(summary_json(doc, path)) if args.json else format_table(doc, path))
    return ExitCode.OK


def _procedures(rig: Any, cfg: Any, args: argparse.Namespace, opts: CalOptions) -> tuple[dict, Any]:
    """Connect, confirm (unless ``--yes``), choose who sets the points and run the procedures:
    (the calibration's mapping, its setter)."""
    from calibration import OperatorSetter

    hold = lambda: keep_safe(rig)  # noqa: E731 - a factory: one hold per prompt
    where = args.port or args.backend
    with rig:          # a port where nothing answers: BadInput from Rig.open, one line
        device = device_record(getattr(rig.daq, "info", None))
        emulated = rig.sim is not None or bool(device and device["emulated"])
        if emulated and not args.yes and not sys.stdin.isatty():
            raise BadInput(f"labrig calibrate: the emulated device on {where} has a fixture that "
                           "sets every point; pass --yes to run unattended")
        with hold():   # the device kept safe and fed while the files are read and a person answers
            base = None
            if args.sensor != "all":
                base, _ = newest_valid(cfg, args.backend, args.dir, device=device, fitted=False)
            if not args.yes:
                _confirm(cfg, rig, where, emulated)
        if rig.sim is not None:
            setter: Any = SimFixtureSetter(rig)
        elif emulated:
            setter = LinkFixtureSetter(rig)
        else:
            setter = OperatorSetter(ask=_ask, out=sys.stderr, hold=hold)
        return calibrate(rig, setter, opts, base=base, backend=args.backend,
                         device=device), setter


def _confirm(cfg: Any, rig: Any, where: str, emulated: bool) -> None:
    if rig.sim is not None:
        on = "the simulated rig (the fixture sets each point)"
    elif emulated:
        on = f"the emulated device on {where} (its fixture sets each point)"
    else:
        on = f"the device on {where} (you set each point when prompted; the motor stays off)"
    try:
        answer = _ask(f"calibrate {cfg.name} on {on}? [y/N] ")
    except EOFError:
        answer = ""
    if answer.strip().lower() not in ("y", "yes"):
        raise BadInput("labrig calibrate: not confirmed; nothing written")


def _write(cfg: Any, doc: dict, opts: CalOptions) -> Path:
    """Write the result where it goes; if that fails now (checked before the procedure: the disk
    filled, the directory went), keep it elsewhere and say where (BadInput): an operator's points
    are never thrown away."""
    from calibration.results import CalibrationFileError

    path = out_path(cfg, doc, opts)
    try:
        return write(cfg, doc, opts)
    except (OSError, CalibrationFileError) as exc:
        why = ((exc.strerror or str(exc)) if isinstance(exc, OSError) else
               str(exc).removeprefix(f"{path}: "))
        kept = keep_elsewhere(doc, path)
        if kept is None:
            raise BadInput(clip(f"labrig calibrate: cannot write {path} ({why}), nor keep the "
                                "result in the user data or temporary directory; nothing written",
                                600)) from None
        raise BadInput(clip(f"labrig calibrate: cannot write {path} ({why}); the result is kept "
                            f"in {kept} (`labrig slew --calibration {kept}` uses it; move it into "
                            "place to keep it)", 600)) from None
