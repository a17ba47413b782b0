"""Calibration files in the application: what a valid one holds, where they live, which one is in
force, and putting it into a rig (the procedures themselves are the ``calibration`` package's,
which knows no rig file).

* ``schema``     the file's schema and the bounds of a calibration of a rig (:func:`check`)
* ``store``      where files live; reading, writing, the destination checked before a procedure
* ``lookup``     which one is in force (:func:`newest_valid`), which may arm what (:func:`unusable`)
* ``apply``      a calibration put into the rig's pot and gauges (:func:`apply_calibration`)
* ``options``    what a calibration is asked for (:class:`CalOptions`)
* ``procedure``  the procedures run on an open rig → the file's mapping (:func:`calibrate`)
"""

from __future__ import annotations

from labrig.calibrations.apply import apply_calibration
from labrig.calibrations.lookup import fix_command, newest_valid, slew_calibration, unusable
from labrig.calibrations.options import CalOptions
from labrig.calibrations.procedure import NotACalibration, calibrate, strain_values
from labrig.calibrations.schema import (
    FITTED,
    CalDevice,
    CalFile,
    CalResult,
    check,
    device_record,
    implausible,
)
from labrig.calibrations.store import (
    calibration_dirs,
    check_destination,
    keep_elsewhere,
    load_calibration,
    out_path,
    user_calibration_dir,
    user_data_dir,
    write,
)

__all__ = ["FITTED", "CalDevice", "CalFile", "CalOptions", "CalResult", "NotACalibration",
           "apply_calibration", "calibrate", "calibration_dirs", "check", "check_destination",
           "device_record", "fix_command", "implausible", "keep_elsewhere", "load_calibration",
           "newest_valid", "out_path", "slew_calibration", "strain_values", "unusable",
           "user_calibration_dir", "user_data_dir", "write"]
