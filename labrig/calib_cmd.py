"""``labrig calibrate``: run the calibration procedures on a rig, write the calibration file, and
find and apply the calibration in force.

* :class:`SimFixtureSetter` sets each known point on the simulated rig through ``rig.sim.fixture``
  (the procedures in :mod:`calibration` never touch the simulated physics themselves).
* :func:`load_calibration` validates a file (labrig.schema) against the rig: BadInput, one line.
* :func:`newest_valid` is what ``labrig slew`` uses; :func:`apply_calibration` puts a calibration
  into a Rig's pot and gauges.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from labrig import __version__
from labrig.errors import BadInput
from labrig.rig import SIMULATED, check_port   # SIMULATED: the simulated rig, in this process or as a device
from labrig.schema import build, spec

SENSORS = ("zero", "angle", "strain", "all")
EXIT_ABORTED = 130


# ---- the calibration file's schema -------------------------------------------------------------

@dataclass(frozen=True, kw_only=True)
class CalResult:
    """The constants in force. c_p in machine units per rad (as ``signal_chain.c_p``), c_s in V per
    strain at the bridge, offsets in V at the converter (pot, then the gauges)."""

    c_p: float = spec(check="positive")
    c_p_se: float = spec(0.0, check="nonneg")
    pot_e0_v: float = spec(0.0, doc="pot-fit intercept: converter volts at θ = 0")
    c_s: list[float] = spec(check="positive", min_len=1)
    c_s_se: list[float] = spec([], check="nonneg")
    offsets_v: list[float] = spec(min_len=2)
    offsets_se_v: list[float] = spec([], check="nonneg")
    noise_v: list[float] = spec([], check="nonneg")
    sources: dict = spec({}, doc="where each constant came from: this run, an earlier file, nominal")


@dataclass(frozen=True, kw_only=True)
class CalFile:
    format: int = spec(1, check="positive")
    rig: str = spec()
    date: str = spec()
    created: str = spec()
    backend: str = spec("sim")
    software: dict = spec({})
    method: dict = spec({})
    result: CalResult = spec()
    zero: dict | None = spec(None)
    angle: dict | None = spec(None)
    # strain: a list of per-gauge mappings, checked by _check_file (the schema has no list[dict])

    def validate(self, src: str, prefix: str) -> None:
        from labrig.errors import ConfigError
        try:
            _dt.date.fromisoformat(self.date)
            _dt.datetime.fromisoformat(self.created)
        except ValueError:
            raise ConfigError(src, "date", "must be an ISO date (created: an ISO date and time)",
                              self.date) from None


def _check_file(data: dict, src: str, cfg: Any) -> dict:
    raw = dict(data)
    strain = raw.pop("strain", None)
    if strain is not None and not (isinstance(strain, list) and all(isinstance(s, dict) for s in strain)):
        raise BadInput(f"{src}: strain must be a list of per-gauge mappings")
    raw.pop("file", None)
    f = build(CalFile, raw, "", src)
    if f.rig != cfg.name:
        raise BadInput(f"{src}: is a calibration of rig {f.rig!r}, not of {cfg.name!r}")
    n_g = cfg.n_gauges
    r = f.result
    if len(r.c_s) != n_g:
        raise BadInput(f"{src}: result.c_s must have one entry per gauge ({n_g}), got {r.c_s}")
    if len(r.offsets_v) != 1 + n_g:
        raise BadInput(f"{src}: result.offsets_v must have {1 + n_g} entries (pot, then each gauge), "
                       f"got {r.offsets_v}")
    return data


def load_calibration(path: str | Path, cfg: Any) -> dict:
    """A calibration file, validated against the rig; BadInput (one line) if missing, corrupt or
    another rig's."""
    from calibration import results

    try:
        data = results.read(Path(path))
    except results.CalibrationFileError as exc:
        raise BadInput(str(exc)) from None
    _check_file(data, str(path), cfg)
    out = dict(data)
    out["file"] = str(path)
    return out


def _directory(cfg: Any, directory: str | Path | None) -> Path:
    return Path(directory) if directory is not None else Path(cfg.calibration.directory)


def _age_days(cal: dict, now: _dt.datetime) -> float:
    created = _dt.datetime.fromisoformat(cal["created"])
    if created.tzinfo is None:
        created = created.replace(tzinfo=_dt.timezone.utc)
    return (now - created).total_seconds() / 86400.0


def newest_valid(cfg: Any, backend: str, directory: str | Path | None = None,
                 now: _dt.datetime | None = None) -> tuple[dict | None, str | None]:
    """The newest valid, fresh calibration file of the rig, or (None, why not).

    Invalid files are skipped (the warning names them). A calibration older than
    ``calibration.max_age_days`` is stale: None with a warning (the loop then uses the nominal
    constants on the simulated rig and refuses to arm on hardware)."""
    from calibration import results

    d = _directory(cfg, directory)
    now = now or _dt.datetime.now(_dt.timezone.utc)
    skipped = []
    for p in results.candidates(d, cfg.name):
        try:
            cal = load_calibration(p, cfg)
        except BadInput as exc:
            skipped.append(str(exc))
            continue
        if not _serves(cal.get("backend"), backend):
            # A calibration of the simulated rig must never arm hardware (nor the other way round):
            # its constants are the simulation's, whatever the rig's name.
            skipped.append(f"{p} was made on {'the simulated rig' if cal.get('backend') in SIMULATED else 'hardware'} "
                           f"(backend {cal.get('backend')!r}), not {backend!r}")
            continue
        age = _age_days(cal, now)
        if age > cfg.calibration.max_age_days:
            return None, (f"calibration {p} is stale ({age:.1f} days old; calibration.max_age_days is "
                          f"{cfg.calibration.max_age_days:g})" + _nominal_note(backend))
        note = f"; skipped: {'; '.join(skipped)}" if skipped else ""
        return cal, (f"newer calibration files are invalid{note}" if skipped else None)
    why = f"no valid calibration of {cfg.name} in {d}/"
    if skipped:
        why += f" (skipped: {'; '.join(skipped)})"
    return None, why + _nominal_note(backend)


def _serves(made_on: Any, backend: str) -> bool:
    """Whether a calibration made on backend ``made_on`` may be used on ``backend``."""
    return (made_on in SIMULATED) == (backend in SIMULATED)


def _nominal_note(backend: str) -> str:
    return ("; using the rig file's nominal constants (simulated rig)" if backend in SIMULATED
            else "; run `labrig calibrate` before arming hardware")


def apply_calibration(rig: Any, cal: dict) -> None:
    """Put a calibration (a file's mapping, as :func:`load_calibration` returns) into the rig's pot
    and gauges: c_p and the pot's zero (the fit's e_0), c_s and the zero offset of each gauge."""
    r = cal["result"]
    chain = rig.cfg.signal_chain
    c_s, offsets = list(r["c_s"]), list(r["offsets_v"])
    if len(c_s) != len(rig.gauges) or len(offsets) != 1 + len(rig.gauges):
        raise BadInput(f"calibration {cal.get('file', '')}: does not match the rig's {len(rig.gauges)} gauges")
    from drivers.sensors import PotBridge

    pot = rig.pot
    pot_zero = float(r.get("pot_e0_v", offsets[0]))
    rig.pot = PotBridge.from_adc_cp(channel=dataclasses.replace(pot.channel, offset_v=pot_zero),
                                    c_p=float(r["c_p"]) * chain.machine_unit, theta_null=pot.theta_null,
                                    rail_fraction=pot.rail_fraction)
    rig.gauges = [dataclasses.replace(g, c_s=float(c), channel=dataclasses.replace(g.channel, offset_v=float(o)))
                  for g, c, o in zip(rig.gauges, c_s, offsets[1:])]


# ---- who sets the points -------------------------------------------------------------------------

class SimFixtureSetter:
    """Sets each known point on the simulated rig with ``rig.sim.fixture`` (unattended ``--yes``).

    Angles with backlash: the known angle is set on the drive side of the gear train (the motor is
    turned to the mark) and the hub, dragged through the dead zone from the approach direction,
    rests against the trailing tooth flank, half the gap behind — as on the real rig, where the
    same mark approached from below and from above gives two pot readings.
    ``wrong``: {point index: angle error, rad} — an operator who set those points wrongly (tests).
    """

    def __init__(self, rig: Any, wrong: dict[int, float] | None = None) -> None:
        self.fx = rig.sim.fixture
        self.model = rig.sim.model
        self.wrong = dict(wrong or {})
        self.count = 0

    def _half_gap(self) -> float:
        bl = self.model.sim.backlash
        return 0.5 * bl.gap if self.model.split else 0.0

    def set(self, point: Any) -> None:
        fx = self.fx
        err = self.wrong.get(self.count, 0.0)
        self.count += 1
        if point.kind in ("rest", "angle"):
            drive = (0.0 if point.kind == "rest" else point.value) + err
            hub = drive - point.direction * self._half_gap()
            fx.set_angle(hub)
            if fx.load != 0.0:
                fx.tip_load(0.0)
            if self.model.split:
                fx.set_state(theta_motor=drive)
        elif point.kind == "load":
            if not fx.clamped:
                fx.set_angle(0.0)
            fx.tip_load(point.value)
        elif point.kind == "deflection":
            if not fx.clamped:
                fx.set_angle(0.0)
            fx.tip_deflection(point.value)
        else:
            raise BadInput(f"sim fixture: cannot set a {point.kind!r} point")

    def review(self, point: Any, volts: list[float]) -> bool:
        return True

    def finish(self) -> None:
        self.fx.release()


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
              backend: str = "sim") -> dict:
    """Run the chosen procedures on an open rig and return the calibration file's mapping (not
    written). Raises CalibrationRejected / Aborted from the procedures."""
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
                 "backend": backend,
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
    _check_file(doc, "<new calibration>", cfg)
    return doc


def write(cfg: Any, doc: dict, opts: CalOptions) -> Path:
    from calibration import results

    path = opts.out or (_directory(cfg, opts.directory) / results.file_name(cfg.name,
                                                                             _dt.date.fromisoformat(doc["date"])))
    return results.write_atomic(Path(path), doc)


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
    c.add_argument("--backend", default="sim", help="DAQ backend: sim (the simulated rig, the default) or serial")
    c.add_argument("--port", default=None, metavar="PATH", help="serial port of the serial backend")
    c.add_argument("--sensor", choices=SENSORS, default="all", help="which procedure(s) to run (default: all)")
    c.add_argument("--points", type=int, default=None, metavar="N",
                   help="known angles per sweep, at least 5 (default: the rig file's, or 7)")
    c.add_argument("--samples", type=int, default=None, metavar="N", help="samples averaged per point")
    c.add_argument("--method", choices=("load", "deflection"), default="load",
                   help="strain the beam by known tip loads or known tip deflections (default: load)")
    c.add_argument("--yes", action="store_true", help="run unattended (simulated rig: the fixture sets each point)")
    c.add_argument("--out", default=None, metavar="FILE", help="write the calibration here")
    c.add_argument("--dir", default=None, metavar="DIR",
                   help="calibration directory (default: the rig file's calibration.directory, calibrations/)")
    c.add_argument("--show", action="store_true", help="print the calibration in force and exit")
    c.add_argument("--file", default=None, metavar="FILE", help="with --show: this calibration file")
    c.add_argument("--seed", type=int, default=None, help="simulated rig's random seed")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.set_defaults(func=run)
    return c


def run(args: argparse.Namespace) -> int:
    from calibration import Aborted, CalibrationError, OperatorSetter
    from labrig import config
    from labrig.rig import build_rig

    cfg = config.load(args.rig)
    if args.show:
        if args.file is not None:
            cal = load_calibration(args.file, cfg)
        else:
            cal, why = newest_valid(cfg, args.backend, args.dir)
            if cal is None:
                raise BadInput(f"labrig calibrate --show: {why.split(';')[0]}")
        print(json.dumps(summary_json(cal, cal["file"])) if args.json else format_table(cal, cal["file"]))
        return 0
    if args.points is not None and args.points < 5:
        raise BadInput(f"labrig calibrate: --points must be >= 5 (the pot fit needs 5 angles), got {args.points}")
    if args.samples is not None and args.samples < 2:
        raise BadInput(f"labrig calibrate: --samples must be >= 2, got {args.samples}")
    if args.backend == "emulator":
        raise BadInput("labrig calibrate: the emulator's fixture is in its own process; calibrate the "
                       "simulated rig with --backend sim (its calibration serves the emulator too)")
    check_port("labrig calibrate", args.backend, args.port)
    rig = build_rig(cfg, args.backend, seed=args.seed, port=args.port, realtime=args.backend != "sim")
    if rig.sim is not None:
        if not args.yes:
            if not sys.stdin.isatty():
                raise BadInput("labrig calibrate: the simulated fixture sets every point; pass --yes to run "
                               "unattended")
            if input(f"calibrate {cfg.name} on the simulated rig (the fixture sets each point)? [y/N] ") \
                    .strip().lower() not in ("y", "yes"):
                print("calibration aborted; nothing written", file=sys.stderr)
                return EXIT_ABORTED
        setter: Any = SimFixtureSetter(rig)
    else:
        setter = OperatorSetter(out=sys.stderr)
    base, _ = newest_valid(cfg, args.backend, args.dir) if args.sensor != "all" else (None, None)
    opts = CalOptions(sensors=args.sensor, points=args.points, samples=args.samples, method=args.method,
                      directory=None if args.dir is None else Path(args.dir),
                      out=None if args.out is None else Path(args.out),
                      progress=lambda line: print(line, file=sys.stderr, flush=True))
    try:
        with rig:
            doc = calibrate(rig, setter, opts, base=base, backend=args.backend)
    except Aborted as exc:
        print(f"calibration aborted ({exc}); nothing written", file=sys.stderr)
        return EXIT_ABORTED
    except CalibrationError as exc:
        raise BadInput(f"labrig calibrate: {exc}; nothing written") from None
    path = write(cfg, doc, opts)
    print(json.dumps(summary_json(doc, path)) if args.json else format_table(doc, path))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``labrig calibrate`` on its own (the same parser, exit codes and error handling as ``labrig``)."""
    from labrig.cli import main as labrig_main

    return labrig_main(["calibrate", *(argv or [])])
