"""What the commands print: one module per command's screen and JSON object.

* ``design``       ``labrig design``: gains as Table 3, predicted modes as Tables 4-5
* ``slew``         ``labrig slew``: the figures of merit, the loop's timing, the identified modes
* ``calibration``  ``labrig calibrate``: the calibration's table and JSON object

The design report's names load lazily (``labrig.report.design_report``), so a command that
prints a calibration never imports the controller design.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["design_report", "format_design"]


def __getattr__(name: str) -> Any:
    if name not in __all__:
        raise AttributeError(f"module 'labrig.report' has no attribute {name!r}")
    value = getattr(importlib.import_module("labrig.report.design"), name)
    globals()[name] = value
    return value
