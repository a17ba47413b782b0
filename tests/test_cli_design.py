"""`labrig design`: the screen and the JSON object (Tables 3–5 beside the paper)."""

import json

import numpy as np
import pytest

from labrig.cli import main

KEYS = {"rig", "A", "B", "C", "Q", "R", "P_ss", "K", "g_ss", "open_loop_modes", "closed_loop_modes",
        "paper"}


@pytest.mark.parametrize("rig", ["steel-beam", "solar-panel"])
def test_design_json_has_the_documented_keys_and_consistent_numbers(rig, capsys):
    assert main(["design", "--rig", rig, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert KEYS <= set(out)
    A, B, C, K, P = (np.array(out[k]) for k in ("A", "B", "C", "K", "P_ss"))
    R = np.array(out["R"])
    np.testing.assert_allclose(K, np.linalg.solve(R, B.T @ P), rtol=1e-10)
    np.testing.assert_allclose(-np.array(out["g_ss"]) @ C, K[0], rtol=1e-8, atol=1e-12)
    assert len(out["g_ss"]) == 8
    for m in out["closed_loop_modes"] + out["open_loop_modes"]:
        assert set(m) == {"frequency_hz", "damping_percent"}
    assert out["paper"]["gains"] and out["paper"]["analysis_all"]


def test_design_screen_and_options(capsys):
    assert main(["design", "--rig", "solar-panel", "--feedback", "angle", "--torque-shaping"]) == 0
    screen = capsys.readouterr().out
    assert "g_ss1" in screen and "-43.48" in screen and "Torque shaping" in screen
    assert "-6.500" in screen
    # The torque equation's weights and stiffness: R on u̇ (Table 2's), the weight on u placing
    # the pole, and the static gain g_y/6.5 — the angle's equal to the unshaped design's / 6.5.
    assert main(["design", "--rig", "solar-panel", "--torque-shaping", "--json"]) == 0
    ts = json.loads(capsys.readouterr().out)["torque_shaping"]
    assert ts["rate_weight"] == pytest.approx(34.7) and ts["command_weight"] > 0
    np.testing.assert_allclose(ts["dc_gain"], np.array(ts["g_y"]) / 6.5, rtol=1e-9)
    assert ts["dc_gain"][0] == pytest.approx(-43.48 / 6.5, rel=1e-3)
    assert main(["design", "--rig", "solar-panel", "--feedback", "angle", "--no-velocity-gains",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["feedback"] == "angle" and out["g_retained"][1:] == [0.0] * 7
    # The panel's rig file keeps the rate gains: angle feedback is then the angle and its rate.
    assert main(["design", "--rig", "solar-panel", "--feedback", "angle", "--json"]) == 0
    g = json.loads(capsys.readouterr().out)["g_retained"]
    assert (g[0] == pytest.approx(-43.48, abs=0.01) and g[4] < 0 and g[1:4] == [0.0] * 3
            and g[5:] == [0.0] * 3)


@pytest.mark.parametrize("argv,needle", [
    (["design", "--feedback", "strains"], "invalid choice: 'strains'"),
    (["design", "--schedule-rate", "-5"], "--schedule-rate must be > 0 Hz, got -5.0"),
    (["design", "--rig", "nope"], "no such rig"),
    (["design", "--bogus"], "unrecognized arguments: --bogus"),
    ([], "a command is required"),
])
def test_bad_arguments_exit_2_with_one_line(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1


def test_design_marks_the_unstable_mode_in_text_and_json(capsys):
    assert main(["design", "--rig", "solar-panel", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    # Independent truth: the eigenvalues of A + B·g·C with the angle + root-strain gains (and their
    # rates: the panel's rig file keeps them), straight from the JSON's own matrices.
    A, B, C, g = (np.array(out[k]) for k in ("A", "B", "C", "g_ss"))
    mask = np.array([1, 1, 0, 0, 1, 1, 0, 0], dtype=float)
    lam = np.linalg.eigvals(A + B @ (g * mask)[None, :] @ C)
    grow = [x for x in lam if x.real > 0 and x.imag > 0]
    assert len(grow) == 1
    f, z = abs(grow[0]) / (2 * np.pi), -100 * grow[0].real / abs(grow[0])
    assert out["unstable"] == [{"feedback": "angle+root", "gains": "labrig",
                                "frequency_hz": pytest.approx(f),
                                "damping_percent": pytest.approx(z)}]
    modes = out["comparison"]["angle+root"]["labrig"]
    assert ([m.get("stable", True) for m in modes] == [m["damping_percent"] >= 0 for m in modes]
            == [True, True, False])
    for fb in ("angle", "all"):                   # the stable loops keep exactly their old keys
        for m in out["comparison"][fb]["labrig"] + out["comparison"][fb]["paper_gains_on_model"]:
            assert set(m) == {"frequency_hz", "damping_percent"}
    assert main(["design", "--rig", "solar-panel"]) == 0
    screen = capsys.readouterr().out.splitlines()
    marked = [line for line in screen if line.rstrip().endswith("UNSTABLE (labrig design)")]
    assert len(marked) == 1 and f"{f:6.3f} Hz {z:5.2f} %" in marked[0]
    assert any("UNSTABLE closed loops" in line for line in screen)
    assert any(line.strip() == f"angle+root feedback with labrig's design gains: {f:.3f} Hz at "
                               f"{z:.2f} %"
               for line in screen)


def test_design_of_a_stable_rig_says_so_and_marks_nothing(capsys):
    assert main(["design", "--rig", "steel-beam", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["unstable"] == []
    assert main(["design", "--rig", "steel-beam"]) == 0
    screen = capsys.readouterr().out
    assert "UNSTABLE" not in screen and "every closed loop above is stable" in screen


def test_an_unstable_mode_beyond_the_matched_rows_gets_a_row_and_tiny_damping_is_not_printed_as_zero(  # noqa: E501
        capsys):
    # On the undamped steel-beam model (Table 2's weights), torque shaping with angle + root
    # feedback leaves the first mode with a damping of about −0.001 % (growth over hours, but
    # growth).
    assert main(["design", "--rig", "steel-beam", "--gains", "table2", "--torque-shaping",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    bad = [u for u in out["unstable"] if u["gains"] == "labrig"]
    assert [u["feedback"] for u in bad] == ["angle+root"] and -0.01 < bad[0]["damping_percent"] < 0
    assert main(["design", "--rig", "steel-beam", "--gains", "table2", "--torque-shaping"]) == 0
    screen = capsys.readouterr().out
    row = [line for line in screen.splitlines() if "UNSTABLE (labrig design)" in line]
    assert (len(row) == 1 and f"{bad[0]['damping_percent']:.2g} %" in row[0]
            and "-0.00 %" not in row[0])
