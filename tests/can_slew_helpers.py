"""What the CAN tests that slew the emulated node share: the loosened solar panel calibrated on its
simulated rig, one slew's JSON, and the check that a calibration found the simulated rig's true
constants (the tolerances of the simulated rig's own calibration, tests/test_calibration.py)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from labrig.cli import main

from rig_helpers import loose_rig_file

SEED = 7


def calibrated_panel(d: Path) -> tuple[Path, Path]:
    """The solar panel's rig file with its watchdogs loosened, and a calibration of its simulated
    rig (seed SEED), both under ``d``."""
    rig = loose_rig_file(d, "solar-panel")
    cal = d / "sim-cal.yaml"
    assert main(["calibrate", "--rig", str(rig), "--yes", "--seed", str(SEED), "--out", str(cal),
                 "--json"]) == 0
    return rig, cal


def slew_json(capsys: Any, rig: Path, cal: Path, *backend: str) -> dict:
    """A 30° slew of 6 s with seed SEED and the calibration ``cal`` on ``backend``: its JSON."""
    code = main(["slew", "--rig", str(rig), *backend, "--seed", str(SEED), "--deg", "30",
                 "--duration", "6", "--calibration", str(cal), "--no-record", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0, out["exit_status"]
    return out


def assert_recovers_true_constants(result: dict, sim: dict) -> None:
    """A calibration's c_p and c_s against the simulated rig's true ones."""
    assert abs(result["c_p"] / sim["true_c_p"] - 1) < 0.005
    for got, true in zip(result["c_s"], sim["true_c_s"], strict=True):
        assert abs(got / true - 1) < 0.01
