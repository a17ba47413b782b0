"""The procedures: zero/bias, c_p (Eq. 21) and c_s per gauge (Eqs. 22–24), each a least-squares fit
of averaged converter volts at known points.

Every procedure takes ``read`` (→ ``drivers.daq.Sample``; the caller keeps the device watchdog fed),
the sensors it calibrates (for their channel index and amplifier gain) and a
:class:`~calibration.points.PointSetter`. Fits whose residuals or nonlinearity exceed the rig
file's limits raise :class:`CalibrationRejected` — a wrongly set point must not be averaged away.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from calibration.points import Point, PointSetter
from calibration.sampling import Window, window
from drivers.daq import Sample
from drivers.sensors import PotBridge, StrainBridge

Progress = Callable[[str, int, int, Point, Window], None]


class CalibrationError(ValueError):
    """A calibration that cannot be accepted or a calibration file that cannot be used."""


class CalibrationRejected(CalibrationError):
    """A fit outside its limits (a badly set point, a nonlinear or broken sensor)."""

    def __init__(self, message: str, fit: object = None) -> None:
        super().__init__(message)
        self.fit = fit


@dataclass(frozen=True)
class Limits:
    """Acceptance limits (the rig file's ``calibration:`` section, in SI)."""

    max_residual_rad: float = math.radians(0.02)
    max_nonlinearity_percent: float = 0.1
    max_strain_residual_percent: float = 0.5
    hysteresis_detect_rad: float = math.radians(0.01)


@dataclass(frozen=True)
class BeamGeometry:
    """What the known strains need: ℓ (m), EI (N·m²), h (half-thickness, m), gauge positions
    x (m)."""

    length: float
    EI: float
    h: float
    gauge_x: Sequence[float]

    def strains(self, kind: str, value: float) -> np.ndarray:
        """Surface strain at each gauge: tip load F → h F (ℓ − x)/EI; tip deflection δ →
        3 h δ (ℓ − x)/ℓ³ (static cantilever, Eq. 22 with y'' of a tip-loaded beam)."""
        x = np.asarray(self.gauge_x, dtype=float)
        if kind == "load":
            return self.h * value * (self.length - x) / self.EI
        if kind == "deflection":
            return 3.0 * self.h * value * (self.length - x) / self.length**3
        raise ValueError(f"unknown strain point kind {kind!r}")


def _measure(point: Point, setter: PointSetter, read: Callable[[], Sample], channels: list[int],
             n: int, discard: int) -> Window:
    while True:
        setter.set(point)
        w = window(read, channels, n, discard)
        if setter.review(point, [float(v) for v in w.mean]):
            return w


def _lstsq(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Coefficients, their standard errors and the residuals of y ≈ X·b."""
    b, *_ = np.linalg.lstsq(X, y, rcond=None)
    r = y - X @ b
    dof = max(len(y) - X.shape[1], 1)
    s2 = float(r @ r) / dof
    cov = s2 * np.linalg.pinv(X.T @ X)
    return b, np.sqrt(np.clip(np.diag(cov), 0.0, None)), r


# ---- zero / bias ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class ZeroResult:
    """Converter volts of every channel at rest (pot first, then the gauges): the offsets and
    noise."""

    names: list[str]
    offsets_v: list[float]
    offsets_se_v: list[float]
    noise_v: list[float]
    n: int

    def to_dict(self) -> dict:
        return asdict(self)


def zero_bias(read: Callable[[], Sample], pot: PotBridge, gauges: Sequence[StrainBridge],
              setter: PointSetter, *, n: int = 1000, discard: int = 20,
              progress: Progress | None = None) -> ZeroResult:
    """Beam at rest, hub at the pot zero: mean (the offset) and σ (the noise) of every channel."""
    sensors = [pot, *gauges]
    point = Point("rest")
    w = _measure(point, setter, read, [s.channel.index for s in sensors], n, discard)
    if progress:
        progress("zero", 1, 1, point, w)
    return ZeroResult(names=[s.name for s in sensors], offsets_v=w.mean.tolist(),
                      offsets_se_v=w.se.tolist(), noise_v=w.sigma.tolist(), n=n)


# ---- c_p -----------------------------------------------------------------------------------------

def angle_points(lo: float, hi: float, n: int = 7) -> list[Point]:
    """``n`` angles over [lo, hi] rad, swept up (approached from below) then down (from above)."""
    if n < 5:
        raise CalibrationError(f"the pot calibration needs at least 5 angles, got {n}")
    if not lo < hi:
        raise CalibrationError(f"angle range must have lo < hi, got [{lo}, {hi}]")
    th = np.linspace(lo, hi, n)
    return ([Point("angle", float(t), +1) for t in th]
            + [Point("angle", float(t), -1) for t in th[::-1]])


@dataclass(frozen=True)
class AngleFit:
    """e_p = c_p θ + e_0 + (d/2)·h: c_p in V/rad at the converter, e_0 in V, h the hysteresis (the
    volts between approaches from below, d = +1, and from above, d = −1, at the same angle)."""

    c_p_v_per_rad: float
    c_p_se: float
    e0_v: float
    e0_se_v: float
    hysteresis_v: float
    hysteresis_se_v: float
    hysteresis_rad: float
    hysteresis_detected: bool
    residuals_v: list[float]
    max_residual_rad: float
    nonlinearity_percent: float
    span_v: float
    points: list[dict] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)


def fit_angle(thetas: Sequence[float], directions: Sequence[int], volts: Sequence[float],
              limits: Limits = Limits()) -> AngleFit:
    th = np.asarray(thetas, float)
    d = np.asarray(directions, float)
    v = np.asarray(volts, float)
    both = bool(np.any(d > 0) and np.any(d < 0))
    cols = [th, np.ones_like(th)] + ([d / 2.0] if both else [])
    b, se, r = _lstsq(np.column_stack(cols), v)
    c_p = float(b[0])
    h, h_se = (float(b[2]), float(se[2])) if both else (0.0, 0.0)
    span = float(np.ptp(v)) or 1.0
    h_rad = abs(h / c_p)
    pts = [{"theta_rad": float(a), "direction": int(k), "volts": float(x)}
           for a, k, x in zip(th, d, v)]
    return AngleFit(c_p_v_per_rad=c_p, c_p_se=float(se[0]), e0_v=float(b[1]), e0_se_v=float(se[1]),
                    hysteresis_v=abs(h), hysteresis_se_v=h_se, hysteresis_rad=h_rad,
                    hysteresis_detected=(both and h_rad > limits.hysteresis_detect_rad
                                         and abs(h) > 3 * h_se),
                    residuals_v=r.tolist(), max_residual_rad=float(np.max(np.abs(r)) / abs(c_p)),
                    nonlinearity_percent=float(np.max(np.abs(r)) / span * 100.0), span_v=span,
                    points=pts)


def calibrate_angle(read: Callable[[], Sample], pot: PotBridge, setter: PointSetter,
                    points: Sequence[Point], *, n: int = 200, discard: int = 20,
                    limits: Limits = Limits(), progress: Progress | None = None) -> AngleFit:
    """c_p by least squares over known hub angles (Eq. 21); refuses a fit outside ``limits``."""
    volts, sig = [], []
    for i, p in enumerate(points):
        w = _measure(p, setter, read, [pot.channel.index], n, discard)
        volts.append(float(w.mean[0]))
        sig.append(float(w.sigma[0]))
        if progress:
            progress("angle", i + 1, len(points), p, w)
    fit = fit_angle([p.value for p in points], [p.direction for p in points], volts, limits)
    for pt, s in zip(fit.points, sig):
        pt["sigma_v"] = s
        pt["n"] = n
    k = int(np.argmax(np.abs(fit.residuals_v)))
    bad = points[k].describe()
    if fit.max_residual_rad > limits.max_residual_rad:
        raise CalibrationRejected(
            f"pot fit rejected: residual {math.degrees(fit.max_residual_rad):.4f}° at the point "
            f"'{bad}' exceeds calibration.max_residual_deg "
            f"{math.degrees(limits.max_residual_rad):g}° (was it set right?)", fit)
    if fit.nonlinearity_percent > limits.max_nonlinearity_percent:
        raise CalibrationRejected(
            f"pot fit rejected: nonlinearity {fit.nonlinearity_percent:.3f}% of span (worst at "
            f"'{bad}') exceeds calibration.max_nonlinearity_percent "
            f"{limits.max_nonlinearity_percent:g}%", fit)
    return fit


# ---- c_s -----------------------------------------------------------------------------------------

def strain_points(values: Sequence[float], kind: str = "load") -> list[Point]:
    """Known loads (or deflections), each between two unloaded readings (return to zero: the
    slow amplifier drift cancels in the differences)."""
    vals = [float(v) for v in values]
    if len(vals) < 2 or not (any(v > 0 for v in vals) and any(v < 0 for v in vals)):
        raise CalibrationError(f"the gauge calibration needs several {kind}s of both signs, "
                               f"got {vals}")
    out = [Point(kind, 0.0)]
    for v in vals:
        out += [Point(kind, v), Point(kind, 0.0)]
    return out


@dataclass(frozen=True)
class StrainFit:
    """One gauge: ΔV = gain·c_s·ε + b over the known strains; c_s in V/strain at the bridge."""

    name: str
    c_s: float
    c_s_se: float
    intercept_v: float
    spec_c_s: float
    spec_diff_percent: float
    residuals_v: list[float]
    nonlinearity_percent: float
    points: list[dict] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)


def calibrate_strain(read: Callable[[], Sample], gauges: Sequence[StrainBridge],
                     setter: PointSetter, geometry: BeamGeometry, points: Sequence[Point], *,
                     spec_c_s: float, n: int = 200, discard: int = 20, limits: Limits = Limits(),
                     progress: Progress | None = None) -> list[StrainFit]:
    """c_s per gauge from known strains (``strain_points``), compared with the specification
    value G·e_i/4 (Eq. 24) as the paper does; refuses a fit outside ``limits``."""
    chans = [g.channel.index for g in gauges]
    rows = []
    for i, p in enumerate(points):
        w = _measure(p, setter, read, chans, n, discard)
        rows.append((p, w.mean.copy()))
        if progress:
            progress("strain", i + 1, len(points), p, w)
    loaded, dv = [], []
    for i, (p, v) in enumerate(rows):
        if p.value == 0.0:
            continue
        before = next(rows[j][1] for j in range(i - 1, -1, -1) if rows[j][0].value == 0.0)
        after = next((rows[j][1] for j in range(i + 1, len(rows)) if rows[j][0].value == 0.0),
                     before)
        loaded.append(p)
        dv.append(v - 0.5 * (before + after))
    if len(loaded) < 2:
        raise CalibrationError("the gauge calibration needs at least two loaded points")
    eps = np.array([geometry.strains(p.kind, p.value) for p in loaded])      # points × gauges
    dv_arr = np.array(dv)
    fits = []
    for k, g in enumerate(gauges):
        b, se, r = _lstsq(np.column_stack([eps[:, k], np.ones(len(loaded))]), dv_arr[:, k])
        gain = g.channel.gain
        c_s = float(b[0]) / gain
        span = float(np.ptp(dv_arr[:, k])) or 1.0
        pts = [{"kind": p.kind, "value": p.value, "strain": float(e), "delta_v": float(x)}
               for p, e, x in zip(loaded, eps[:, k], dv_arr[:, k])]
        fit = StrainFit(name=g.name, c_s=c_s, c_s_se=float(se[0]) / gain, intercept_v=float(b[1]),
                        spec_c_s=spec_c_s, spec_diff_percent=(c_s - spec_c_s) / spec_c_s * 100.0,
                        residuals_v=r.tolist(),
                        nonlinearity_percent=float(np.max(np.abs(r)) / span * 100.0), points=pts)
        if fit.nonlinearity_percent > limits.max_strain_residual_percent:
            j = int(np.argmax(np.abs(r)))
            raise CalibrationRejected(
                f"{g.name} fit rejected: residual {fit.nonlinearity_percent:.3f}% of span at the "
                f"point '{loaded[j].describe()}' exceeds calibration.max_strain_residual_percent "
                f"{limits.max_strain_residual_percent:g}% (was it set right?)", fit)
        fits.append(fit)
    return fits
