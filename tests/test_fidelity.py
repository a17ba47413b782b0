"""The paper-fidelity decisions (issue 17): the readings of the command scale κ
(labrig.reproduce.readings) and the figures each rests on, against the paper's own numbers.

Every figure is recomputed here from labrig's model (the design's plant closed with Table 3's gains,
the rigid-body loop's closed form) and compared with the paper's text or Tables 3–5 at a stated
tolerance; none is copied from the evidence text.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from labrig import config
from labrig.control import design, feedback_mask, match_modes, modal_table
from labrig.control.design import closed_loop_matrix
from labrig.reproduce.readings import READINGS, SHIPPED, apply, by_name, config_for, rigid_body

TABLE3 = {"steel-beam": [-14.82, 185.20, 44.99, -25.43],
          "solar-panel": [-43.48, 64.89, 117.70, 0.55],
          "critical": [-4.35, 27.22, 39.96, 8.06]}
# Tables 4–5, the paper's "Analysis" (frequency Hz, damping %), modes 1 and 2: the rows a reading
# of κ moves (the steel beam's angle-only rows are 0 % under any κ: decoupled).
TABLES45 = {("steel-beam", "all"): [(0.59, 6.40), (4.14, 5.89)],
            ("solar-panel", "angle"): [(0.33, 0.52), (2.10, 2.05)],
            ("solar-panel", "all"): [(0.30, 1.32), (2.05, 2.90)]}


def paper_gains_modes(cfg, feedback: str, gains) -> list:
    """Table 3's gains closed on the rig's design model (no rate gains), matched to Tables 4–5's
    first two rows by frequency."""
    d = design(cfg)
    g = np.concatenate([np.asarray(gains, float) * feedback_mask(feedback, d.n_e - 1),
                        np.zeros(d.n_e)])
    modes, _ = modal_table(closed_loop_matrix(d.A, d.B, d.C, g))
    ref = TABLES45[(cfg.name, feedback)]
    return match_modes(modes, [f for f, _ in ref])[:2]


def log_damping_errors(reading) -> list[float]:
    out = []
    for (rig, fb), ref in TABLES45.items():
        for m, (_, z) in zip(paper_gains_modes(config_for(rig, reading), fb, TABLE3[rig]), ref):
            out.append(math.log(m.damping_percent / z))
    return out


def test_the_readings_are_named_and_set_kappa_through_the_command_path_only():
    names = [r.name for r in READINGS]
    assert len(set(names)) == len(names) >= 3
    assert SHIPPED in names
    for r in READINGS:
        assert r.evidence.count("**For.**") == 1 and r.evidence.count("**Against.**") == 1
        assert set(r.overrides) <= {"signal_chain.machine_unit", "signal_chain.motor_gain"}
        for rig in config.shipped_rigs():
            base = config.load(rig).to_dict()
            got = config_for(rig, r)
            assert got.signal_chain.command_scale == pytest.approx(r.command_scale, rel=1e-12)
            changed = got.to_dict()
            for key, value in r.overrides.items():
                section, name = key.split(".")
                assert changed[section][name] == value
                base[section][name] = value
            assert changed == base            # nothing else of the rig file moved
    with pytest.raises(KeyError, match="kappa-27"):
        by_name("kappa-nonsense")


def test_apply_leaves_the_parsed_data_alone_and_creates_missing_sections():
    data = {"name": "x"}
    out = apply(data, by_name("kappa-95"))
    assert data == {"name": "x"}
    assert out["signal_chain"] == {"machine_unit": 10.0, "motor_gain": 9.5}


def test_the_shipped_rig_files_use_the_shipped_reading():
    kappa = by_name(SHIPPED).command_scale
    assert kappa == pytest.approx(27.0)
    for rig in config.shipped_rigs():
        chain = config.load(rig).signal_chain
        assert chain.command_scale == pytest.approx(kappa, rel=1e-12)


@pytest.mark.parametrize("rig", ["steel-beam", "solar-panel"])
def test_rigid_body_loop_is_the_closed_form_of_the_rig_files_constants(rig):
    cfg = config.load(rig)
    m, c = cfg.motor, cfg.beam
    # Independent: J = ρℓ³/3 + I_m N_g² (Eqs. 12, 17), D = (k_t k_b/R_a + c_v) N_g² (Eq. 19),
    # b = N_g k_t/R_a (Eq. 18), all from the rig file's numbers.
    J = c.rho * c.length**3 / 3 + m.I_m * m.N_g**2
    D = (m.k_t * m.k_b / m.R_a + m.c_v) * m.N_g**2
    b = m.N_g * m.k_t / m.R_a * 27.0 * 0.17
    g1 = TABLE3[rig][0]
    rb = rigid_body(cfg, g1)
    assert rb["J"] == pytest.approx(J, rel=1e-9)
    assert rb["D"] == pytest.approx(D, rel=1e-9)
    assert rb["k"] == pytest.approx(-g1 * b, rel=1e-9)
    poles = sorted(np.roots([J, D, -g1 * b]), key=lambda p: (p.real, p.imag))
    got = sorted((complex(re, im) for re, im in rb["poles"]), key=lambda p: (p.real, p.imag))
    np.testing.assert_allclose(got, poles, rtol=1e-9)
    assert rigid_body(cfg, rb["g1_critical"])["zeta"] == pytest.approx(1.0, rel=1e-9)


def test_only_kappa_27_makes_table_3s_critically_damped_gains_critically_damped():
    """The paper: "the control gains can be manipulated to approximate a critically damped
    system" (Fig. 6, g₁ = −4.35), while the 3.5-s gains (g₁ = −43.48) give "some overshoot" with
    angle feedback (Fig. 5), and the steel beam's 45° slew has "no overshoot"."""
    at = {r.name: config_for("solar-panel", r) for r in READINGS}
    steel = {r.name: config_for("steel-beam", r) for r in READINGS}
    crit = {n: rigid_body(c, TABLE3["critical"][0])["zeta"] for n, c in at.items()}
    case2 = {n: rigid_body(c, TABLE3["solar-panel"][0])["zeta"] for n, c in at.items()}
    case1 = {n: rigid_body(c, TABLE3["steel-beam"][0])["zeta"] for n, c in steel.items()}
    # Critically damped: ζ within 10 % of 1 (the gain within 10 % of the one critical gain).
    assert 0.9 < crit["kappa-27"] < 1.1 and abs(crit["kappa-27"] - 1.0) < 0.03
    assert crit["kappa-95"] < 0.6            # 13 % overshoot: not "critically damped"
    assert crit["kappa-2.7"] > 3.0           # a 15-s pole: no 4.5-s slew
    # Some overshoot on the 3.5-s gains: underdamped (ζ < 0.5), which only the κ = 2.7 reading
    # contradicts (it makes these the critically damped gains).
    assert case2["kappa-27"] < 0.5 and case2["kappa-95"] < 0.5
    assert abs(case2["kappa-2.7"] - 1.0) < 0.03
    # Steel beam: no overshoot (real poles, ζ > 1) under both κ = 27 and 95.
    assert case1["kappa-27"] > 1 and case1["kappa-95"] > 1
    # The fastest critically damped loop has both poles at −D/2J: Table 3's −4.35 is 0.95 of the
    # critical gain at κ = 27 (no faster slew stays critically damped).
    rb = rigid_body(at["kappa-27"], TABLE3["critical"][0])
    assert TABLE3["critical"][0] / rb["g1_critical"] == pytest.approx(0.953, abs=0.005)


def test_kappa_95_moves_tables_4_5s_damping_onto_the_papers_and_27_does_not():
    """The issue's figures: under κ = 27 the paper's gains on labrig's model miss Tables 4–5's
    damping by a factor of ~3.5 (rms of the log ratio), under 95 V/MU within ~1.4."""
    e27, e95 = log_damping_errors(by_name("kappa-27")), log_damping_errors(by_name("kappa-95"))
    rms = {k: float(np.sqrt(np.mean(np.square(e)))) for k, e in (("27", e27), ("95", e95))}
    assert rms["27"] > 1.0
    assert rms["95"] < 0.4
    assert max(abs(x) for x in e95) < math.log(2.0)       # every figure within a factor 2
    assert max(abs(x) for x in e27) > math.log(5.0)       # the panel's first mode: 6.7×


def test_kappa_27_keeps_the_panels_first_frequency_and_95_loses_it():
    """Table 5's first closed-loop frequencies (0.33 Hz angle, 0.30 Hz all) chose the panel's
    EI = 328.3 N·m²: within 4 % (angle) and 10 % (all) under κ = 27, 10 % and 16 % high under 95."""
    f = {}
    for reading in ("kappa-27", "kappa-95"):
        cfg = config_for("solar-panel", reading)
        f[reading] = [paper_gains_modes(cfg, fb, TABLE3["solar-panel"])[0].frequency_hz / ref - 1
                      for fb, ref in (("angle", 0.33), ("all", 0.30))]
    assert abs(f["kappa-27"][0]) < 0.04 and abs(f["kappa-27"][1]) < 0.10
    assert f["kappa-95"][0] > 0.08 and f["kappa-95"][1] > 0.14
