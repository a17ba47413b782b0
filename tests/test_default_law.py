"""The shipped default law of each rig (issue 17): strain feedback must lower the residual vibration
on the simulated rig by a clear factor, as the paper's Figs. 4–5 show; Table 2's design stays one
flag away (``--gains table2``) and unchanged; Table 3's critically damped gains are selectable
(``--gains paper-critical``) where the rig file has them, refused in one line where it does not.

The slews are ``labrig slew --virtual --json`` runs (the user's path), deterministic by seed.
"""

from __future__ import annotations

import json

import control
import numpy as np
import pytest

from labrig import config
from labrig.cli import main
from labrig.control import design
from labrig.control.law import ControlLaw, LawOptions
from labrig.model.plant import build_plant

# Table 2 and the inferred weight scale, typed from the paper and docs/reproduction.md (not read
# from the rig files, whose default law no longer uses them).
TABLE2 = {"steel-beam": ([1e8, 1e2, 1, 1, 1, 1, 1, 1], 2.718e3, 77.26),
          "solar-panel": ([1e7, 1e6, 1, 1, 1, 1, 1, 1], 34.7, 80.99)}
CRITICAL = [-4.35, 27.22, 39.96, 8.06]       # Table 3, solar panel (critically damped)


def _slew(capsys, *args: str) -> dict:
    code = main(["slew", "--virtual", "--json", "--no-record", "--rerun", "off", *args])
    out = capsys.readouterr().out
    assert code == 0, out
    return json.loads(out)


@pytest.mark.parametrize("seed", [None, "5"])
@pytest.mark.parametrize("rig", ["steel-beam", "solar-panel"])
def test_strain_feedback_lowers_the_residual_vibration_by_a_clear_factor(capsys, rig, seed):
    """The paper's main result with the rig's default law (``--gains design``): all strains leave
    at most a third of the residual root strain the angle alone leaves (measured: steel beam
    212 → 37 µε, solar panel 23 → 5.0 µε at the rig files' seeds), and both slews end near the
    target."""
    extra = [] if seed is None else ["--seed", seed]
    angle = _slew(capsys, "--rig", rig, "--feedback", "angle", *extra)
    full = _slew(capsys, "--rig", rig, "--feedback", "all", *extra)
    assert full["residual_rms_root_strain"] < angle["residual_rms_root_strain"] / 3
    for s in (angle, full):
        assert abs(s["final_error_deg"]) < 0.25 and s["exit_status"] == "ok"
    # The first mode the run identifies (ERA, after t_f) is damped by the strain feedback.
    z_angle = angle["modes"]["identified"][0]["damping_percent"]
    z_full = max(m["damping_percent"] for m in full["modes"]["identified"]
                 if m["predicted_frequency_hz"] is not None)
    assert z_full > 1.5 * z_angle


def test_the_quick_start_slew_ends_near_30_degrees(capsys):
    s = _slew(capsys, "--deg", "30")            # the solar panel, its default law
    assert s["target_deg"] == pytest.approx(30.0, abs=1e-4)
    assert abs(s["final_angle_deg"] - 30.0) < 0.25


@pytest.mark.parametrize("rig", ["steel-beam", "solar-panel"])
def test_table2_is_labrigs_eq43_design_with_table_2s_weights(rig):
    """--gains table2 runs the LQR output gains of Eq. 42 for Table 2's weights (× the inferred
    s²): computed here independently with python-control's lqr on the rig's model."""
    cfg = config.load(rig)
    q, r, s = TABLE2[rig]
    plant = build_plant(cfg)
    B = plant.B * 27.0                                   # κ = 10 V/MU × 2.7
    Qy = np.diag(np.asarray(q) * 1e-6) * s**2
    K, _, _ = control.lqr(plant.A, B, plant.C.T @ Qy @ plant.C, np.array([[r]]))
    g_expected = -(K @ np.linalg.inv(plant.C))[0]
    assert g_expected[0] == pytest.approx(-s * np.sqrt(q[0] * 1e-6 / r), rel=1e-6)

    t2 = config.with_gains(cfg, "table2")
    d = design(t2)
    np.testing.assert_allclose(d.g_ss, g_expected, rtol=1e-6, atol=1e-9 * np.abs(g_expected).max())
    law = ControlLaw(d, 1e-3, LawOptions(feedback="all", gains="table2"))
    np.testing.assert_allclose(law.g, d.g_ss * d.mask, rtol=0, atol=0)
    # The default law is another design: its strain gains are not Table 2's.
    default = design(cfg)
    assert default.g_ss[0] == pytest.approx(g_expected[0], rel=1e-6)      # same angle gain
    assert np.abs(default.g_ss[1] - g_expected[1]) > 100.0
    # A law called table2 refuses a design made with other weights (it would mislabel its run).
    with pytest.raises(ValueError, match="Table 2's weights"):
        ControlLaw(default, 1e-3, LawOptions(feedback="all", gains="table2"))


def test_table2_slew_is_recorded_as_such_with_table_2s_gains(capsys, tmp_path):
    code = main(["slew", "--rig", "steel-beam", "--gains", "table2", "--virtual", "--json",
                 "--record", str(tmp_path), "--rerun", "off", "--duration", "2"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    from labrig.record import load

    meta = load(out["record_dir"]).meta
    assert meta["gains"]["source"] == "table2"
    expected = design(config.with_gains(config.load("steel-beam"), "table2")).g_ss
    np.testing.assert_allclose(meta["gains"]["g_ss"], expected, rtol=1e-9)
    assert meta["rig"]["controller"]["Q"] == meta["rig"]["paper"]["weights"]["Q"]


def test_paper_critical_runs_table_3s_critically_damped_gains_at_their_slew_time(capsys,
                                                                                 tmp_path):
    cfg = config.load("solar-panel")
    law = ControlLaw(design(cfg), 1e-3, LawOptions(feedback="all", gains="paper-critical"))
    np.testing.assert_allclose(law.g, CRITICAL + [0.0] * 4, rtol=0, atol=0)
    law = ControlLaw(design(cfg), 1e-3, LawOptions(feedback="angle", gains="paper-critical"))
    np.testing.assert_allclose(law.g, [CRITICAL[0]] + [0.0] * 7, rtol=0, atol=0)
    assert config.with_gains(cfg, "paper-critical").controller.slew_time == 4.5   # Fig. 6
    code = main(["slew", "--gains", "paper-critical", "--virtual", "--json",
                 "--record", str(tmp_path), "--rerun", "off", "--duration", "2"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    from labrig.record import load

    meta = load(out["record_dir"]).meta
    assert meta["gains"]["source"] == "paper-critical"
    np.testing.assert_allclose(meta["gains"]["g"][:4], CRITICAL, rtol=0, atol=0)


@pytest.mark.parametrize("gains, key", [("paper-critical", "paper.critically_damped.gains")])
def test_gains_a_rig_file_lacks_are_refused_in_one_line(capsys, gains, key):
    code = main(["slew", "--rig", "steel-beam", "--gains", gains, "--virtual", "--no-record",
                 "--rerun", "off"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and key in err and "Traceback" not in err
