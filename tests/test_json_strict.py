"""``--json`` is strict JSON (RFC 8259): no NaN or Infinity tokens, whatever the run did. A metric
that is not a number (a run that never armed, a settling time never reached) is null.

Every output is parsed with a parser that refuses NaN and ±Infinity (``parse_constant``)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from labrig import config
from labrig.cli import main
from labrig.config.sim import nominal_sensors
from labrig.control import design
from labrig.formats import jsonout
from labrig.loop import SlewLoop, SlewOptions
from labrig.report.slew import slew_json
from labrig.rig import build_rig
from labrig.sim import Fault


def _refuse(token):
    raise ValueError(f"not JSON: {token}")


def strict_loads(text: str):
    return json.loads(text, parse_constant=_refuse)


def test_strict_replaces_every_non_finite_number_by_null():
    obj = {"a": math.nan, "b": [math.inf, -math.inf, 1.5, np.float64("nan"), np.float32("inf")],
           "c": (np.array([1.0, np.nan]), {"d": np.int64(3), "e": True, "f": None, "g": "NaN"})}
    text = jsonout.dumps(obj)
    assert strict_loads(text) == {"a": None, "b": [None, None, 1.5, None, None],
                                  "c": [[1.0, None], {"d": 3, "e": True, "f": None, "g": "NaN"}]}
    with pytest.raises(TypeError):
        jsonout.dumps({"x": object()})                   # what JSON cannot hold is still an error


def test_plain_json_would_have_written_nan_tokens():
    # the test's parser does refuse what json.dumps writes by default
    with pytest.raises(ValueError, match="not JSON: NaN"):
        strict_loads(json.dumps({"a": math.nan}))


def test_slew_json_of_a_run_that_never_settles_is_strict(tmp_path, capsys):
    code = main(["slew", "--rig", "steel-beam", "--virtual", "--duration", "0.3", "--no-record",
                 "--json"])
    obj = strict_loads(capsys.readouterr().out)
    assert code == 0 and obj["settling_time_s"] is None        # 0.3 s: never inside the 2 % band


def test_slew_json_of_a_run_that_never_armed_is_strict():
    cfg = config.load("steel-beam")
    rig = build_rig(cfg, sim_options=nominal_sensors(cfg.sim))
    # preflight sees it: never armed
    rig.sim.inject(Fault(kind="open_bridge", at=0.0, channel=1))
    opts = SlewOptions(target=cfg.controller.slew_angle, realtime=False, record_dir=None,
                       record_root=None,
                       install_signals=False, bias_removal=False)
    r = SlewLoop(rig, design(cfg), opts).run()
    assert r.exit_code == 3 and r.summary["loop"]["ticks"] == 0
    raw = slew_json(r)
    nan_keys = [k for k, v in raw.items() if isinstance(v, float) and math.isnan(v)]
    assert nan_keys                                            # the case this test is about
    obj = strict_loads(jsonout.dumps(raw))                     # what `labrig slew --json` prints
    assert all(obj[k] is None for k in nan_keys)


@pytest.mark.parametrize("rig", ["steel-beam", "solar-panel"])
def test_design_json_is_strict(capsys, rig):
    assert main(["design", "--rig", rig, "--json"]) == 0
    obj = strict_loads(capsys.readouterr().out)
    assert obj["rig"] and obj["g_ss"]


def test_calibrate_json_is_strict_and_its_result_and_show_agree(tmp_path, capsys):
    # A zero-only calibration leaves the fits' figures (hysteresis, nonlinearity) unset: strict
    # JSON all the same, and --show of the file written prints the same constants.
    code = main(["calibrate", "--rig", "steel-beam", "--yes", "--sensor", "zero", "--dir",
                 str(tmp_path), "--json"])
    out = capsys.readouterr().out
    assert code == 0
    made = strict_loads(out)
    assert main(["calibrate", "--rig", "steel-beam", "--show", "--file", made["file"],
                 "--json"]) == 0
    shown = strict_loads(capsys.readouterr().out)
    assert shown["c_p"] == made["c_p"] and shown["offsets_v"] == made["offsets_v"]
    assert made["hysteresis_deg"] is None
