"""Bias removal before arming: the gauges' zero offsets at rest, the at-rest check, the record,
the figures."""

import json
import math

import numpy as np
import pytest

from drivers.chain import AnalogChannel
from drivers.daq import Sample
from drivers.sensors import StrainBridge
from labrig import config
from labrig.calibrations import apply_calibration, load_calibration
from labrig.cli import main
from labrig.control import design
from labrig.control.law import LawOptions
from labrig.errors import BadInput
from labrig.loop import SlewLoop, SlewOptions
from labrig.loop.bias import BiasWindow
from labrig.record import load
from labrig.rig import build_rig

PANEL = config.load("solar-panel")


def _gauges(n=2, c_s=2.64, gain=100.0):
    return [StrainBridge(channel=AnalogChannel(name=f"g{k}", range_v=10.0, gain=gain,
                                               index=k + 1), c_s=c_s)
            for k in range(n)]


def _samples(volts):                       # rows of gauge volts → Samples (channel 0 is the pot's)
    return [Sample(t=i * 1e-3, seq=i, ai=np.concatenate([[0.0], row]), di=0)
            for i, row in enumerate(volts)]


# ---- the measurement ---------------------------------------------------------------------------

def test_window_mean_noise_and_drift_against_closed_forms():
    n, blocks = 1000, 5
    gauges = _gauges()
    scale = 100.0 * 2.64                                # V per strain at the converter
    rng = np.random.default_rng(3)
    offset = np.array([0.024, -0.015])
    sigma = 0.0005
    slope = np.array([0.0, 2e-5])                       # V per sample on gauge 2: a drift
    k = np.arange(n)
    volts = offset + sigma * rng.standard_normal((n, 2)) + np.outer(k, slope)
    w = BiasWindow(gauges, n, blocks)
    for s in _samples(volts):
        w.add(s)
    m = w.measure()
    np.testing.assert_allclose(m.offsets_v, volts.mean(axis=0), rtol=0, atol=1e-15)
    assert m.previous_offsets_v == [0.0, 0.0]
    np.testing.assert_allclose(m.removed_strain, volts.mean(axis=0) / scale, rtol=1e-12)
    # σ: gauge 1 is white noise of σ; a ramp adds its own σ, slope·n/√12.
    assert m.noise_strain[0] == pytest.approx(sigma / scale, rel=0.1)
    assert m.noise_strain[1] == pytest.approx(
        math.hypot(sigma, slope[1] * n / math.sqrt(12)) / scale, rel=0.1)
    # drift: block means of a ramp are (blocks − 1)·(n / blocks) samples apart, end to end.
    assert m.drift_strain[1] == pytest.approx(slope[1] * (blocks - 1) * (n / blocks) / scale,
                                              rel=0.02)
    assert m.drift_strain[0] < 5 * sigma / math.sqrt(n / blocks) / scale
    zeroed = w.zeroed()
    assert [g.offset_v for g in zeroed] == m.offsets_v
    assert zeroed[0].strain(0.024) == pytest.approx((0.024 - m.offsets_v[0]) / scale)


def test_the_window_keeps_exactly_its_samples_and_refuses_too_few():
    w = BiasWindow(_gauges(1), 10, 5)
    for s in _samples(np.arange(15.0)[:, None] * 1e-3):
        w.add(s)
    assert w.measure().offsets_v == [pytest.approx(4.5e-3)]       # the first 10 samples
    with pytest.raises(ValueError):
        BiasWindow(_gauges(1), 10, 5).measure()                   # not full
    with pytest.raises(ValueError):
        BiasWindow(_gauges(1), 9, 5)


@pytest.mark.parametrize("key,value", [("samples", 9), ("blocks", 1), ("max_noise", 0.0),
                                       ("max_drift", -1e-6)])
def test_rig_file_bias_settings_are_checked(key, value):
    text = config.resolve("solar-panel").read_text()
    lines = [f"  {key}: {value}" if line.startswith(f"  {key}:") else line
             for line in text.splitlines()]
    if not any(line.startswith(f"  {key}:") for line in text.splitlines()):
        lines = [x for line in lines
                 for x in ([line, f"  {key}: {value}"] if line == "bias_removal:" or
                           line.startswith("bias_removal:") else [line])]
    with pytest.raises(BadInput, match="bias_removal"):
        config.loads("\n".join(lines), "rig.yaml")


# ---- on the simulated rig ----------------------------------------------------------------------

def _loop(cfg=PANEL, rig=None, **kw):
    rig = rig or build_rig(cfg)
    opts = dict(target=math.radians(30.0), realtime=False, record_root=None, install_signals=False,
                law=LawOptions(feedback=cfg.controller.feedback))
    opts.update(kw)
    return SlewLoop(rig, design(cfg), SlewOptions(**opts)), rig


def test_bias_removal_finds_the_simulated_gauges_true_offsets_and_leaves_the_pot(tmp_path):
    # No drift in this sim: the gauges' zero is exactly the rig file's sim.offsets (V at the ADC).
    sim = {**PANEL.sim, "drift": [0.0]}
    rig = build_rig(PANEL, sim_options=sim)
    pot_before = rig.pot
    loop, rig = _loop(rig=rig, duration=0.05, record_dir=tmp_path / "run")
    r = loop.run()
    assert r.exit_code == 0
    truth = PANEL.sim["offsets"][1:]
    n = PANEL.bias_removal.samples
    se = max(PANEL.sim["noise"][1:]) / math.sqrt(n)
    np.testing.assert_allclose([g.offset_v for g in rig.gauges], truth, rtol=0, atol=5 * se)
    assert rig.pot == pot_before                                  # the pot is not re-zeroed
    meta = load(tmp_path / "run").meta["bias_removal"]
    assert meta["enabled"] is True and meta["samples"] == n and len(meta["gauges"]) == 3
    assert meta["offsets_v"] == [g.offset_v for g in rig.gauges]
    assert meta["previous_offsets_v"] == [0.0] * 3
    scale = [g.c_s_adc for g in rig.gauges]
    np.testing.assert_allclose(meta["removed_strain"], np.array(truth) / scale,
                               atol=5 * se / min(scale))
    for noise, sigma, s in zip(meta["noise_strain"], PANEL.sim["noise"][1:], scale):
        # the sim's white noise (and 16-bit steps)
        assert noise == pytest.approx(sigma / s, rel=0.25)
    assert all(d < PANEL.bias_removal.max_drift / 2 for d in meta["drift_strain"])


def test_off_is_recorded_as_off_and_keeps_the_offsets(tmp_path):
    loop, rig = _loop(duration=0.05, record_dir=tmp_path / "run", bias_removal=False)
    assert loop.run().exit_code == 0
    assert [g.offset_v for g in rig.gauges] == [0.0] * 3
    assert load(tmp_path / "run").meta["bias_removal"] == {"enabled": False}


@pytest.mark.parametrize("q1", [1e-2, -5e-2])
def test_a_ringing_beam_is_refused_naming_the_gauge_and_nothing_is_armed(tmp_path, q1):
    rig = build_rig(PANEL)
    rig.sim.fixture.set_state(q=[q1])                            # the beam let go from a bent shape
    enabled = []
    rig.enable = lambda: enabled.append(True)
    loop, _ = _loop(rig=rig, record_dir=tmp_path / "run")
    with pytest.raises(BadInput) as exc:
        loop.run()
    msg = str(exc.value)
    assert "\n" not in msg and len(msg) < 300
    assert "not at rest" in msg and "--no-bias-removal" in msg
    assert "strain gauge" in msg and ("drift" in msg or "noise" in msg) and "µε" in msg
    assert not enabled and not rig.amplifier.enabled
    run = load(tmp_path / "run")
    assert run.meta["exit_status"] == "refused" and run.meta["exit_code"] == 2
    b = run.meta["bias_removal"]                                   # what refused it is recorded
    bad = [k for k, name in enumerate(b["gauges"]) if name in msg]
    assert len(bad) == 1
    k = bad[0]
    bounds = PANEL.bias_removal
    assert (b["drift_strain"][k] > bounds.max_drift or b["noise_strain"][k] > bounds.max_noise)


def test_cli_flag_turns_it_off_and_a_refusal_is_one_line_exit_2(tmp_path, capsys):
    code = main(["slew", "--virtual", "--duration", "0.5", "--no-bias-removal",
                 "--record", str(tmp_path), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and load(out["record_dir"]).meta["bias_removal"] == {"enabled": False}
    bad = tmp_path / "noisy.yaml"                      # a bound no gauge at rest can meet
    bad.write_text(config.resolve("solar-panel").read_text().replace("max_noise: 1.0e-5",
                                                                     "max_noise: 1.0e-7"))
    code = main(["slew", "--rig", str(bad), "--virtual", "--no-record"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err[-1].startswith(
        "error: bias removal: strain gauge 1 (root) is not at rest: noise")
    assert sum(line.startswith("error:") for line in err) == 1


# ---- the figures (issue 13, finding 4) -----------------------------------------------------------

@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    d = tmp_path_factory.mktemp("cal")
    assert main(["calibrate", "--rig", "solar-panel", "--yes", "--dir", str(d)]) == 0
    (path,) = d.glob("*.yaml")
    return load_calibration(path, PANEL)


def _residual(cal, bias):
    rig = build_rig(PANEL)
    if cal is not None:
        apply_calibration(rig, cal)
    loop, _ = _loop(rig=rig, calibration=cal, bias_removal=bias)
    r = loop.run()
    assert r.exit_code == 0, r.exit_status
    return r.summary["residual_rms_root_strain"]


def test_with_bias_removal_the_uncalibrated_panel_residual_is_the_calibrated_ones(calibration):
    calibrated = _residual(calibration, bias=False)
    uncal_removed = _residual(None, bias=True)
    uncal_raw = _residual(None, bias=False)
    assert abs(uncal_removed - calibrated) <= 0.2 * calibrated
    # Without it the root gauge's amplifier offset (sim.offsets, V at the ADC) is the "residual".
    offset = PANEL.sim["offsets"][1] / (PANEL.signal_chain.strain_gain * PANEL.signal_chain.c_s[0])
    assert uncal_raw > 3 * calibrated
    assert uncal_raw == pytest.approx(math.hypot(offset, calibrated), rel=0.2)
    # And on a calibrated rig the zeros it finds are the calibration's, within the noise and drift.
    assert abs(_residual(calibration, bias=True) - calibrated) <= 0.2 * calibrated
