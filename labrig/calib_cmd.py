"""``labrig calibrate``: run the calibration procedures on a rig and write the calibration file.

* Who sets the points: :class:`SimFixtureSetter` on the in-process simulated rig
  (``rig.sim.fixture.set_point``), :class:`LinkFixtureSetter` on an emulated device over its link
  (FIXTURE frames, the same ``set_point`` in the emulator), ``calibration.OperatorSetter`` on
  hardware — each prompt waits inside :func:`keep_safe` (0 V, amplifier disabled, the link fed).
* What a valid file holds, which one is in force and how a rig takes it: ``labrig.calib_file``
  (:func:`load_calibration`, :func:`newest_valid`, :func:`unusable`, :func:`slew_calibration`,
  :func:`apply_calibration`, re-exported here).
* Where: ``labrig calibrate`` writes to the per-user data directory (:func:`user_calibration_dir`:
  ``$LABRIG_DATA_DIR``, else ``$XDG_DATA_HOME/labrig``, else ``~/.local/share/labrig``, then
  ``calibrations/``) unless ``--dir``/``--out`` say otherwise, under a file name built from the
  rig's name escaped (``calibration.results.safe_stem``: never a path, never a pattern). Only a
  regular file is written: the destination is checked before the procedure runs
  (:func:`check_destination`: not a device, FIFO, directory or link; a file can be created in its
  directory, probed for real), and a write that still fails at the end keeps the result in
  :func:`keep_elsewhere` and says where (exit 2), so an operator's points are never lost.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from drivers.faults import DAQFault, LinkProtocol
from labrig import __version__, jsonout, safe_yaml
from labrig.calib_file import (FITTED, apply_calibration, calibration_dirs, check, device_record,  # noqa: F401
                               fix_command, load_calibration, newest_valid, slew_calibration, unusable,
                               user_calibration_dir, user_data_dir)
from labrig.errors import BadInput, clip
from labrig.rig import SIMULATED, check_port   # SIMULATED: the simulated rig, in this process or as a device

SENSORS = ("zero", "angle", "strain", "all")


class CalibrationStopped(BadInput):
    """A calibration stopped by a fault of the device or its link (the rig left at 0 V): one line,
    exit 3 as an interlock stop of a slew (a BadInput only for the CLI's one-line reporting)."""

    exit_code = 3


class NotACalibration(BadInput):
    """A finished procedure whose result a calibration file of this rig cannot hold (its check,
    labrig.calib_file: e.g. a c_p far from the rig file's nominal). ``doc``: the result, kept by
    the command so that the operator's points are not lost."""

    def __init__(self, message: str, doc: dict) -> None:
        super().__init__(message)
        self.doc = doc


# ---- who sets the points -------------------------------------------------------------------------

class SimFixtureSetter:
    """Sets each known point on the in-process simulated rig with ``rig.sim.fixture.set_point``
    (unattended ``--yes``; see there for how angles are set through the gear backlash).
    ``wrong``: {point index: angle error, rad} — an operator who set those points wrongly (tests).
    """

    def __init__(self, rig: Any, wrong: dict[int, float] | None = None) -> None:
        self.fx = rig.sim.fixture
        self.wrong = dict(wrong or {})
        self.count = 0

    def set(self, point: Any) -> None:
        err = self.wrong.get(self.count, 0.0)
        self.count += 1
        if point.kind in ("rest", "angle"):
            value = (0.0 if point.kind == "rest" else point.value) + err
        else:
            value = point.value
        self.fx.set_point(point.kind, value, point.direction)

    def review(self, point: Any, volts: list[float]) -> bool:
        return True

    def finish(self) -> None:
        self.fx.release()


class LinkFixtureSetter:
    """Sets each known point on an emulated device over its link (``SerialDAQ.fixture``: a FIXTURE
    frame, applied by the emulator with the same ``Fixture.set_point``), unattended: ``--backend
    emulator``, or ``--backend serial`` on a device whose INFO says it is emulated. Only such a
    device accepts FIXTURE; a real one has no fixture (the operator sets its points)."""

    def __init__(self, rig: Any) -> None:
        info = getattr(rig.daq, "info", None)
        if info is None or not info.emulated:
            raise BadInput(f"labrig calibrate: the device on {getattr(rig.daq, 'port_name', rig.backend)} is not "
                           "an emulator: it has no fixture (the operator sets each point)")
        self.daq = rig.daq
        self.release_error: DAQFault | None = None

    def set(self, point: Any) -> None:
        self.daq.fixture(point.kind, point.value, point.direction)

    def review(self, point: Any, volts: list[float]) -> bool:
        return True

    def finish(self) -> None:
        # Called on every way out of the procedures (also after a fault of the link): a release that
        # cannot reach the device must not hide the fault that ended the run.
        if not self.daq.is_open:
            return
        try:
            self.daq.fixture("release")
        except DAQFault as exc:
            self.release_error = exc


def keep_safe(rig: Any):
    """What a person is waited for inside (``OperatorSetter(hold=...)``, the confirmation prompt):
    the amplifier disabled and braked, then the DAQ's ``keep_safe`` (0 V and outputs low written
    from a thread well inside the device watchdog, the arriving samples dropped, fresh ones after)."""
    rig.safe()
    return rig.daq.keep_safe()


def _ask(text: str) -> str:
    """A prompt on stderr (stdout is the result's: --json), the answer from stdin."""
    sys.stderr.write(text)
    sys.stderr.flush()
    return input()


# ---- running a calibration -----------------------------------------------------------------------

@dataclass
class CalOptions:
    sensors: str = "all"
    points: int | None = None          # angles per sweep
    samples: int | None = None
    method: str = "load"               # "load" | "deflection"
    directory: Path | None = None
    out: Path | None = None
    progress: Callable[[str], None] | None = None


def _limits(cfg: Any):
    from calibration import Limits

    c = cfg.calibration
    return Limits(max_residual_rad=math.radians(c.max_residual_deg),
                  max_nonlinearity_percent=c.max_nonlinearity_percent,
                  max_strain_residual_percent=c.max_strain_residual_percent,
                  hysteresis_detect_rad=math.radians(c.hysteresis_detect_deg))


def _angles(cfg: Any, n: int | None) -> tuple[list[float] | None, float, float, int]:
    c = cfg.calibration
    if c.angles_deg and n is None:
        return [math.radians(a) for a in c.angles_deg], 0.0, 0.0, len(c.angles_deg)
    lo, hi = cfg.limits.soft_angle
    margin = 0.05 * (hi - lo)
    return None, lo + margin, hi - margin, 7 if n is None else n


def strain_values(cfg: Any, method: str) -> list[float]:
    """Known tip loads (N) or deflections (m) whose root strain steps up to calibration.max_strain,
    alternating in sign."""
    b, c = cfg.beam, cfg.calibration
    x0 = min(b.gauge_x)
    if method == "load":
        top = c.max_strain * b.EI / (b.h * (b.length - x0))
    else:
        top = c.max_strain * b.length**3 / (3.0 * b.h * (b.length - x0))
    out = []
    for k in range(1, c.strain_steps + 1):
        v = top * k / c.strain_steps
        out += [v, -v]
    return out


def calibrate(rig: Any, setter: Any, opts: CalOptions, base: dict | None = None,
              backend: str = "sim", device: dict | None = None) -> dict:
    """Run the chosen procedures on an open rig and return the calibration file's mapping (not
    written). ``backend``: what the file records it was made on (the link: sim, emulator, serial);
    ``device``: the device's INFO (:func:`device_record`) on a link backend. Raises
    CalibrationRejected / Aborted from the procedures, the DAQ's faults."""
    import calibration as C
    from calibration.procedures import BeamGeometry

    cfg = rig.cfg
    cc, chain = cfg.calibration, cfg.signal_chain
    n = opts.samples or cc.samples
    limits = _limits(cfg)
    sensors = ("zero", "angle", "strain") if opts.sensors == "all" else (opts.sensors,)

    def read():
        rig.safe()             # the write keeps the device watchdog fed; the amplifier stays off
        return rig.read()

    def progress(stage, i, total, point, w):
        if opts.progress:
            vals = " ".join(f"{v:+.4f}" for v in w.mean)
            opts.progress(f"{stage:6s} {i:2d}/{total:<2d} {point.describe():52s} {vals} V")

    now = _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0)
    doc: dict = {"format": 1, "rig": cfg.name, "date": now.date().isoformat(), "created": now.isoformat(),
                 "backend": backend, **({"device": device} if device is not None else {}),
                 "software": {"labrig": __version__, "calibration": "1", "numpy": np.__version__,
                              "python": sys.version.split()[0]},
                 "method": {}}
    n_g = cfg.n_gauges
    if base is not None:
        b = base["result"]
        res = {k: (list(v) if isinstance(v, list) else v) for k, v in b.items()}
        src = f"{base.get('file', 'previous calibration')}"
        res["sources"] = {k: (v if v != "this run" else src) for k, v in dict(b.get("sources", {})).items()}
    else:
        res = {"c_p": chain.c_p, "c_p_se": 0.0, "pot_e0_v": 0.0, "c_s": list(chain.c_s), "c_s_se": [0.0] * n_g,
               "offsets_v": [0.0] * (1 + n_g), "offsets_se_v": [0.0] * (1 + n_g), "noise_v": [0.0] * (1 + n_g),
               "sources": {"c_p": "nominal", "c_s": "nominal", "offsets_v": "nominal"}}
    try:
        if "zero" in sensors:
            z = C.zero_bias(read, rig.pot, rig.gauges, setter, n=cc.zero_samples, discard=cc.settle_samples,
                            progress=progress)
            doc["method"]["zero"] = (f"beam at rest, hub at the pot zero; mean and σ of {z.n} samples per "
                                     "channel (V at the converter)")
            doc["zero"] = z.to_dict()
            res.update(offsets_v=z.offsets_v, offsets_se_v=z.offsets_se_v, noise_v=z.noise_v)
            res["sources"]["offsets_v"] = "this run"
        if "angle" in sensors:
            fixed, lo, hi, k = _angles(cfg, opts.points)
            pts = ([C.Point("angle", t, +1) for t in fixed] + [C.Point("angle", t, -1) for t in fixed[::-1]]
                   if fixed else C.angle_points(lo, hi, k))
            a = C.calibrate_angle(read, rig.pot, setter, pts, n=n, discard=cc.settle_samples, limits=limits,
                                  progress=progress)
            doc["method"]["angle"] = (f"hub set at {k} known angles, approached from below then from above; "
                                      f"{n} samples per point; least squares e_p = c_p θ + e_0 + (d/2) h "
                                      "(Eq. 21; h = hysteresis)")
            doc["angle"] = a.to_dict()
            mu = chain.machine_unit
            res.update(c_p=a.c_p_v_per_rad / mu, c_p_se=a.c_p_se / mu, pot_e0_v=a.e0_v)
            res["sources"]["c_p"] = "this run"
        if "strain" in sensors:
            b = cfg.beam
            geo = BeamGeometry(length=b.length, EI=b.EI, h=b.h, gauge_x=b.gauge_x)
            pts = C.strain_points(strain_values(cfg, opts.method), opts.method)
            fits = C.calibrate_strain(read, rig.gauges, setter, geo, pts, spec_c_s=chain.c_s_spec, n=n,
                                      discard=cc.settle_samples, limits=limits, progress=progress)
            formula = "h F (ℓ − x)/EI" if opts.method == "load" else "3 h δ (ℓ − x)/ℓ³"
            doc["method"]["strain"] = (f"hub clamped; known tip {opts.method}s of both signs, each between two "
                                       f"unloaded readings; ε(x) = {formula}; per gauge least squares "
                                       f"ΔV = gain·c_s·ε + b (Eq. 24), compared with G e_i/4")
            doc["strain"] = [f.to_dict() for f in fits]
            res.update(c_s=[f.c_s for f in fits], c_s_se=[f.c_s_se for f in fits])
            res["sources"]["c_s"] = "this run"
    finally:
        setter.finish()
    doc["result"] = res
    try:
        check(doc, "<new calibration>", cfg)
    except BadInput as exc:
        raise NotACalibration(str(exc), doc) from None
    return doc


def write(cfg: Any, doc: dict, opts: CalOptions) -> Path:
    """Write ``doc`` to ``opts.out``, or ``<stem>-<date>.yaml`` in ``opts.directory`` (default:
    :func:`user_calibration_dir`), atomically, as a regular file only (``results.write_atomic``:
    CalibrationFileError for anything else; OSError from the filesystem)."""
    from calibration import results

    return results.write_atomic(Path(out_path(cfg, doc, opts)), doc, safe_yaml.dump)


def out_path(cfg: Any, doc: dict, opts: CalOptions) -> Path:
    """Where ``doc`` goes: ``opts.out``, or a file named from the rig's escaped name and the date
    inside the directory (never outside it, whatever the rig's name holds)."""
    from calibration import results

    if opts.out is not None:
        return Path(opts.out)
    if opts.directory is not None:
        d = Path(opts.directory)
    else:
        try:
            d = user_calibration_dir()
        except RuntimeError:          # Path.home(): no home directory to be found
            raise BadInput("labrig calibrate: no per-user data directory (no home directory, LABRIG_DATA_DIR "
                           "unset): pass --dir or --out") from None
    path = d / results.file_name(cfg.name, _dt.date.fromisoformat(doc["date"]))
    if path.parent != d:      # file_name has no separator: a bug, not an input
        raise AssertionError(f"calibration file name {path.name!r} leaves its directory")
    return path


def check_destination(cfg: Any, opts: CalOptions, today: _dt.date | None = None) -> Path:
    """Before any point is set: the file the result will be written to (today's name) must be a
    regular file or not exist yet, and its directory must take a new file (created if needed and
    probed for real: ``results.probe_dir``). BadInput (one line, exit 2) otherwise."""
    from calibration import results

    today = today or _dt.datetime.now(_dt.timezone.utc).date()
    path = out_path(cfg, {"date": today.isoformat()}, opts)
    why = results.not_regular(path)
    if why is not None:
        raise BadInput(clip(f"labrig calibrate: {path} {why} (a calibration is written only as a regular "
                            "file); nothing written", 600))
    try:
        results.probe_dir(path.parent)
    except OSError as exc:
        raise BadInput(clip(f"labrig calibrate: cannot write {path} ({exc.strerror or exc}); "
                            "nothing written", 600)) from None
    return path


def keep_elsewhere(doc: dict, failed: Path) -> Path | None:
    """Keep a result whose destination failed at the end: in a new directory under the per-user
    data directory's ``unsaved/`` (not searched by the lookup: it is not in force until moved
    into place), else under the system's temporary directory. The path, or None if neither works."""
    import tempfile

    from calibration import results

    bases: list[Path] = []
    try:
        bases.append(user_data_dir() / "unsaved")
    except RuntimeError:
        pass
    bases.append(Path(tempfile.gettempdir()))
    for base in bases:
        try:
            if base.resolve() == failed.parent.resolve():
                continue
            base.mkdir(parents=True, exist_ok=True)
            d = Path(tempfile.mkdtemp(prefix="labrig-calibration-", dir=base))
            return results.write_atomic(d / failed.name, doc, safe_yaml.dump)
        except (OSError, results.CalibrationFileError):
            continue
    return None


def summary_json(doc: dict, path: Path | str | None) -> dict:
    r = doc["result"]
    a = doc.get("angle") or {}
    return {"rig": doc["rig"], "file": None if path is None else str(path), "date": doc["date"],
            "created": doc["created"], "c_p": r["c_p"], "c_p_se": r.get("c_p_se"), "c_s": r["c_s"],
            "c_s_se": r.get("c_s_se"), "offsets_v": r["offsets_v"], "offsets_se_v": r.get("offsets_se_v"),
            "noise_v": r.get("noise_v"), "pot_e0_v": r.get("pot_e0_v"),
            "hysteresis_deg": math.degrees(a["hysteresis_rad"]) if a else None,
            "hysteresis_detected": a.get("hysteresis_detected") if a else None,
            "nonlinearity_percent": a.get("nonlinearity_percent") if a else None,
            "spec_diff_percent": [s["spec_diff_percent"] for s in doc["strain"]] if doc.get("strain") else None,
            "sources": r.get("sources", {})}


def format_table(doc: dict, path: Path | str | None) -> str:
    r = doc["result"]
    src = r.get("sources", {})
    lines = [f"calibration of {doc['rig']} ({doc['backend']}), {doc['created']}" +
             (f" → {path}" if path else "")]
    lines.append(f"  {'quantity':24s} {'value':>14s} {'std err':>11s}  source")
    lines.append(f"  {'c_p [MU/rad]':24s} {r['c_p']:14.6f} {r.get('c_p_se', 0):11.2e}  {src.get('c_p', '')}")
    se = r.get("c_s_se") or [0.0] * len(r["c_s"])
    strain = doc.get("strain") or [None] * len(r["c_s"])
    for k, (c, s, f) in enumerate(zip(r["c_s"], se, strain)):
        extra = f"  ({f['spec_diff_percent']:+.2f}% vs spec G·e_i/4)" if f else ""
        lines.append(f"  {f'c_s[{k + 1}] [V/strain]':24s} {c:14.5f} {s:11.2e}  {src.get('c_s', '')}{extra}")
    ose = r.get("offsets_se_v") or [0.0] * len(r["offsets_v"])
    noise = r.get("noise_v") or [0.0] * len(r["offsets_v"])
    for k, (o, s, nz) in enumerate(zip(r["offsets_v"], ose, noise)):
        name = "pot" if k == 0 else f"gauge {k}"
        lines.append(f"  {f'offset {name} [V]':24s} {o:+14.5f} {s:11.2e}  {src.get('offsets_v', '')}"
                     f"  (noise σ {nz * 1e3:.3f} mV)")
    a = doc.get("angle")
    if a:
        flag = "DETECTED" if a["hysteresis_detected"] else "none detected"
        lines.append(f"  pot fit: max residual {math.degrees(a['max_residual_rad']):.4f}°, nonlinearity "
                     f"{a['nonlinearity_percent']:.4f}% of span, hysteresis {math.degrees(a['hysteresis_rad']):.4f}°"
                     f" ({flag})")
    return "\n".join(lines)


# ---- the command ---------------------------------------------------------------------------------

def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    c = subparsers.add_parser("calibrate", help="calibrate c_p, c_s and the zero offsets; write a calibration file")
    c.add_argument("--rig", default="solar-panel", help="shipped rig name or path (default: solar-panel)")
    c.add_argument("--backend", default="sim",
                   help="DAQ backend: sim (the simulated rig, the default), emulator (the simulated rig as a "
                        "device, over its link) or serial (a labrig I/O device, --port)")
    c.add_argument("--port", default=None, metavar="PATH", help="serial port of the serial backend")
    c.add_argument("--sensor", choices=SENSORS, default="all", help="which procedure(s) to run (default: all)")
    c.add_argument("--points", type=int, default=None, metavar="N",
                   help="known angles per sweep, at least 5 (default: the rig file's, or 7)")
    c.add_argument("--samples", type=int, default=None, metavar="N", help="samples averaged per point")
    c.add_argument("--method", choices=("load", "deflection"), default="load",
                   help="strain the beam by known tip loads or known tip deflections (default: load)")
    c.add_argument("--yes", action="store_true",
                   help="start without asking; on the simulated rig or an emulated device the fixture sets each "
                        "point (unattended), on hardware the operator still sets each one when prompted")
    c.add_argument("--out", default=None, metavar="FILE", help="write the calibration here")
    c.add_argument("--dir", default=None, metavar="DIR",
                   help="calibration directory (default: write to the per-user data directory, "
                        "$LABRIG_DATA_DIR or ~/.local/share/labrig, calibrations/; search it and the rig "
                        "file's calibration.directory)")
    c.add_argument("--show", action="store_true", help="print the calibration in force and exit")
    c.add_argument("--file", default=None, metavar="FILE", help="with --show: this calibration file")
    c.add_argument("--seed", type=int, default=None, help="simulated rig's random seed")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.set_defaults(func=run)
    return c


def run(args: argparse.Namespace) -> int:
    from labrig import config
    from labrig.rig import build_rig

    cfg = config.load(args.rig)
    if args.show:
        if args.file is not None:
            cal = load_calibration(args.file, cfg)
        else:
            # Shown also when it would not arm hardware (c_p or c_s nominal): that is what --show is for.
            cal, why = newest_valid(cfg, args.backend, args.dir, fitted=False)
            if cal is None:
                raise BadInput(f"labrig calibrate --show: {why.split(';')[0]}")
        print(jsonout.dumps(summary_json(cal, cal["file"])) if args.json else format_table(cal, cal["file"]))
        return 0
    if args.points is not None and args.points < 5:
        raise BadInput(f"labrig calibrate: --points must be >= 5 (the pot fit needs 5 angles), got {args.points}")
    if args.samples is not None and args.samples < 2:
        raise BadInput(f"labrig calibrate: --samples must be >= 2, got {args.samples}")
    check_port("labrig calibrate", args.backend, args.port)
    if args.backend in SIMULATED and not args.yes and not sys.stdin.isatty():
        raise BadInput("labrig calibrate: the simulated fixture sets every point; pass --yes to run unattended")
    # Where the result goes, before a point is set (an operator may set every one).
    check_destination(cfg, _options(args))
    rig = build_rig(cfg, args.backend, seed=args.seed, port=args.port, realtime=args.backend != "sim",
                    device_fixture=True)
    try:
        return _calibrate_on(rig, cfg, args)
    finally:
        rig.release()


def _options(args: argparse.Namespace) -> CalOptions:
    return CalOptions(sensors=args.sensor, points=args.points, samples=args.samples, method=args.method,
                      directory=None if args.dir is None else Path(args.dir),
                      out=None if args.out is None else Path(args.out),
                      progress=lambda line: print(line, file=sys.stderr, flush=True))


def _calibrate_on(rig: Any, cfg: Any, args: argparse.Namespace) -> int:
    from calibration import Aborted, CalibrationError, OperatorSetter
    from labrig.safety import interlock_for

    opts = _options(args)
    hold = lambda: keep_safe(rig)  # noqa: E731 - a factory: one hold per prompt
    where = args.port or args.backend
    try:
        with rig:          # a port where nothing answers: BadInput from Rig.open, one line
            device = device_record(getattr(rig.daq, "info", None))
            emulated = rig.sim is not None or bool(device and device["emulated"])
            if emulated and not args.yes and not sys.stdin.isatty():
                raise BadInput(f"labrig calibrate: the emulated device on {where} has a fixture that sets every "
                               "point; pass --yes to run unattended")
            with hold():   # the device kept safe and fed while the files are read and the person answers
                base = None
                if args.sensor != "all":
                    base, _ = newest_valid(cfg, args.backend, args.dir, device=device, fitted=False)
                if not args.yes:
                    on = ("the simulated rig (the fixture sets each point)" if rig.sim is not None else
                          f"the emulated device on {where} (its fixture sets each point)" if emulated else
                          f"the device on {where} (you set each point when prompted; the motor stays off)")
                    try:
                        answer = _ask(f"calibrate {cfg.name} on {on}? [y/N] ")
                    except EOFError:
                        answer = ""
                    if answer.strip().lower() not in ("y", "yes"):
                        raise BadInput("labrig calibrate: not confirmed; nothing written")
            if rig.sim is not None:
                setter: Any = SimFixtureSetter(rig)
            elif emulated:
                setter = LinkFixtureSetter(rig)
            else:
                setter = OperatorSetter(ask=_ask, out=sys.stderr, hold=hold)
            doc = calibrate(rig, setter, opts, base=base, backend=args.backend, device=device)
    except NotACalibration as exc:
        # Every point was set: keep what was measured (not in force) for the one who must look at it.
        kept = keep_elsewhere(exc.doc, out_path(cfg, exc.doc, opts))
        where = f"the result is kept in {kept} (not in force)" if kept is not None else "nothing written"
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
        raise CalibrationStopped(f"labrig calibrate: {interlock_for(exc)}: {exc}; the rig is at 0 V, "
                                 "nothing written") from None
    if isinstance(setter, LinkFixtureSetter) and setter.release_error is not None:
        print(f"warning: the emulated fixture was not released: {setter.release_error}", file=sys.stderr)
    from calibration.results import CalibrationFileError

    path = out_path(cfg, doc, opts)
    try:
        path = write(cfg, doc, opts)
    except (OSError, CalibrationFileError) as exc:
        # Checked before the procedure, failed after it (the disk filled, the directory went): the
        # operator's points are not thrown away.
        why = (exc.strerror or str(exc)) if isinstance(exc, OSError) else str(exc).removeprefix(f"{path}: ")
        kept = keep_elsewhere(doc, path)
        if kept is None:
            raise BadInput(clip(f"labrig calibrate: cannot write {path} ({why}), nor keep the result in the user "
                                "data or temporary directory; nothing written", 600)) from None
        raise BadInput(clip(f"labrig calibrate: cannot write {path} ({why}); the result is kept in {kept} "
                            f"(`labrig slew --calibration {kept}` uses it; move it into place to keep it)",
                            600)) from None
    print(jsonout.dumps(summary_json(doc, path)) if args.json else format_table(doc, path))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``labrig calibrate`` on its own (the same parser, exit codes and error handling as ``labrig``)."""
    from labrig.cli import main as labrig_main

    return labrig_main(["calibrate", *(argv or [])])
