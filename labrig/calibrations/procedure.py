"""Running the calibration procedures (``calibration``) on an open rig: the calibration file's
mapping, checked against the rig before it is written."""

from __future__ import annotations

import datetime as _dt
import math
import sys
from typing import Any

import numpy as np

from labrig import __version__
from labrig.calibrations.options import CalOptions
from labrig.calibrations.schema import check
from labrig.errors import BadInput


class NotACalibration(BadInput):
    """A finished procedure whose result a calibration file of this rig cannot hold (its check,
    ``labrig.calibrations.schema``: e.g. a c_p far from the rig file's nominal). ``doc``: the
    result, kept by the command so that the operator's points are not lost."""

    def __init__(self, message: str, doc: dict) -> None:
        super().__init__(message)
        self.doc = doc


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


def _provenance(cfg: Any, backend: str, device: dict | None) -> dict:
    """A new calibration's mapping before its results: what, when, on what, with what software."""
    now = _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0)
    return {"format": 1, "rig": cfg.name, "date": now.date().isoformat(),
            "created": now.isoformat(), "backend": backend,
            **({"device": device} if device is not None else {}),
            "software": {"labrig": __version__, "calibration": "1", "numpy": np.__version__,
                         "python": sys.version.split()[0]},
            "method": {}}


def _starting_result(cfg: Any, base: dict | None) -> dict:
    """The result a run starts from: an earlier calibration's (``base``: what this run does not
    measure is kept, its sources naming that file) or the rig file's nominal constants."""
    n_g = cfg.n_gauges
    if base is not None:
        b = base["result"]
        res = {k: (list(v) if isinstance(v, list) else v) for k, v in b.items()}
        src = f"{base.get('file', 'previous calibration')}"
        res["sources"] = {k: (v if v != "this run" else src)
                          for k, v in dict(b.get("sources", {})).items()}
        return res
    chain = cfg.signal_chain
    return {"c_p": chain.c_p, "c_p_se": 0.0, "pot_e0_v": 0.0, "c_s": list(chain.c_s),
            "c_s_se": [0.0] * n_g, "offsets_v": [0.0] * (1 + n_g),
            "offsets_se_v": [0.0] * (1 + n_g), "noise_v": [0.0] * (1 + n_g),
            "sources": {"c_p": "nominal", "c_s": "nominal", "offsets_v": "nominal"}}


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

    doc = _provenance(cfg, backend, device)
    res = _starting_result(cfg, base)
    method = doc["method"]
    try:
        if "zero" in sensors:
            z = C.zero_bias(read, rig.pot, rig.gauges, setter, n=cc.zero_samples,
                            discard=cc.settle_samples, progress=progress)
            method["zero"] = (f"beam at rest, hub at the pot zero; mean and σ of {z.n} samples per "
                              "channel (V at the converter)")
            doc["zero"] = z.to_dict()
            res.update(offsets_v=z.offsets_v, offsets_se_v=z.offsets_se_v, noise_v=z.noise_v)
            res["sources"]["offsets_v"] = "this run"
        if "angle" in sensors:
            fixed, lo, hi, k = _angles(cfg, opts.points)
            pts = ([C.Point("angle", t, +1) for t in fixed]
                   + [C.Point("angle", t, -1) for t in fixed[::-1]]
                   if fixed else C.angle_points(lo, hi, k))
            a = C.calibrate_angle(read, rig.pot, setter, pts, n=n, discard=cc.settle_samples,
                                  limits=limits, progress=progress)
            method["angle"] = (f"hub set at {k} known angles, approached from below then from "
                               f"above; {n} samples per point; least squares "
                               "e_p = c_p θ + e_0 + (d/2) h (Eq. 21; h = hysteresis)")
            doc["angle"] = a.to_dict()
            mu = chain.machine_unit
            res.update(c_p=a.c_p_v_per_rad / mu, c_p_se=a.c_p_se / mu, pot_e0_v=a.e0_v)
            res["sources"]["c_p"] = "this run"
        if "strain" in sensors:
            b = cfg.beam
            geo = BeamGeometry(length=b.length, EI=b.EI, h=b.h, gauge_x=b.gauge_x)
            pts = C.strain_points(strain_values(cfg, opts.method), opts.method)
            fits = C.calibrate_strain(read, rig.gauges, setter, geo, pts, spec_c_s=chain.c_s_spec,
                                      n=n, discard=cc.settle_samples, limits=limits,
                                      progress=progress)
            formula = "h F (ℓ − x)/EI" if opts.method == "load" else "3 h δ (ℓ − x)/ℓ³"
            method["strain"] = (f"hub clamped; known tip {opts.method}s of both signs, each "
                                f"between two unloaded readings; ε(x) = {formula}; per gauge "
                                "least squares ΔV = gain·c_s·ε + b (Eq. 24), compared with "
                                "G e_i/4")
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
