"""Calibration procedures for c_p, c_s and zero offsets, and calibration files with provenance.

Layering (docs/architecture.md): this package imports only :mod:`drivers`, numpy and yaml. The
rig is reached through a *sample source* (``read() -> drivers.daq.Sample``, the caller keeps the
device watchdog fed) and a *point setter* (:class:`calibration.points.PointSetter`) that puts the
rig at each known point: an operator on hardware, a simulated fixture on the simulated rig.
"""

from calibration.points import Aborted, OperatorSetter, Point, PointSetter
from calibration.procedures import (
    AngleFit,
    BeamGeometry,
    CalibrationError,
    CalibrationRejected,
    Limits,
    StrainFit,
    ZeroResult,
    angle_points,
    calibrate_angle,
    calibrate_strain,
    strain_points,
    zero_bias,
)

__all__ = ["Aborted", "AngleFit", "CalibrationError", "CalibrationRejected", "Limits",
           "OperatorSetter", "Point", "PointSetter", "StrainFit", "ZeroResult", "angle_points",
           "calibrate_angle", "calibrate_strain", "strain_points", "zero_bias", "BeamGeometry"]
