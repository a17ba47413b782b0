"""Rig files: the shipped ones load; each class of bad file gives one clean line (and exit 2 from
the CLI)."""

import math
import re
import subprocess
import sys

import pytest
import yaml

from labrig import config
from labrig.cli import main
from labrig.errors import ConfigError

SHIPPED = config.RIGS_DIR


def _write(tmp_path, mutate, name="steel-beam"):
    data = yaml.safe_load((SHIPPED / f"{name}.yaml").read_text())
    mutate(data)
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_shipped_rigs_load_by_name_and_by_path():
    assert config.shipped_rigs() == ["solar-panel", "steel-beam"]
    for name in config.shipped_rigs():
        by_name = config.load(name)
        by_path = config.load(SHIPPED / f"{name}.yaml")
        assert by_name.to_dict() == by_path.to_dict()
        assert by_name.beam.gauges == [0.0, 0.22, 0.5]


def test_units_are_si_with_the_documented_conversions():
    steel = config.load("steel-beam")
    assert steel.beam.length == pytest.approx(39.5 * 0.0254, rel=1e-4)
    assert steel.beam.EI == pytest.approx(246.0 * 0.0254**2 * 4.4482216, rel=1e-3)
    assert steel.beam.h == pytest.approx(0.016 * 0.0254, rel=1e-3)
    assert steel.motor.k_t == pytest.approx(0.205 * 0.112984829, rel=1e-4)
    assert steel.motor.I_m == pytest.approx(3.56e-5 * 0.112984829, rel=1e-4)
    assert steel.controller.slew_angle == pytest.approx(math.radians(45), rel=1e-6)
    panel = config.load("solar-panel")
    assert panel.beam.length == pytest.approx(12.8 * 0.3048, rel=1e-4)
    assert panel.beam.rho == pytest.approx(0.173 * 4.4482216 / 0.0254 / 9.80665, rel=1e-4)
    assert panel.controller.slew_angle == pytest.approx(math.radians(30), rel=1e-6)
    assert steel.signal_chain.c_s_spec == pytest.approx(2.115 * 5.0 / 4, rel=1e-12)


BAD = [
    (lambda d: d["motor"].__setitem__("R_a", -3.7),
     "steel-beam.yaml: motor.R_a must be > 0, got -3.7"),
    (lambda d: d["motor"].__setitem__("k_b", "fast"), "motor.k_b must be a number, got 'fast'"),
    (lambda d: d["motor"].__setitem__("N_g", float("nan")), "motor.N_g must be finite, got nan"),
    (lambda d: d["beam"].pop("EI"), "beam.EI is missing"),
    (lambda d: d["beam"].__setitem__("colour", "blue"), "beam.colour is not a known key"),
    (lambda d: d.__setitem__("extra", 1), "extra is not a known key"),
    (lambda d: d["beam"].__setitem__("gauges", [0.0, 0.22, 1.4]),
     "beam.gauges[2] must be within [0, 1], got 1.4"),
    (lambda d: d["beam"].__setitem__("gauges", [0.0, 0.22, 1.0]),
     "beam.gauges[2] must lie on the beam"),
    (lambda d: d["model"].__setitem__("n_modes", 0), "model.n_modes must be > 0, got 0"),
    (lambda d: d["model"].__setitem__("n_modes", 2.5), "model.n_modes must be an integer, got 2.5"),
    (lambda d: d["model"].__setitem__("coupling", "loose"),
     "model.coupling must be one of coupled, decoupled"),
    (lambda d: d["controller"].__setitem__("Q", [1.0] * 6), "controller.Q must have 8 entries"),
    (lambda d: d["controller"].__setitem__("slew_angle", 2.0),
     "controller.slew_angle must lie within limits.soft_angle"),
    (lambda d: d["signal_chain"].__setitem__("c_s", [2.64, 2.64]),
     "signal_chain.c_s must have one entry per gauge"),
    (lambda d: d["limits"].__setitem__("soft_angle", [1.0, 0.0]),
     "limits.soft_angle must be [min, max]"),
    (lambda d: d["controller"].__setitem__("H", [[1, 0]]),
     "controller.H must be 'identity', 'angle' or rows of 4 numbers"),
    (lambda d: d["model"].__setitem__("armature_current", "yes"),
     "model.armature_current must be true or false"),
]


@pytest.mark.parametrize("mutate,message", BAD, ids=[m for _, m in BAD])
def test_each_bad_rig_file_gives_one_clear_line(tmp_path, mutate, message, capsys):
    path = _write(tmp_path, mutate)
    with pytest.raises(ConfigError) as err:
        config.load(path)
    assert message.split(": ", 1)[-1] in str(err.value)
    assert "\n" not in str(err.value)
    assert main(["design", "--rig", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and "Traceback" not in captured.err
    assert message.split(": ", 1)[-1] in captured.err


def test_not_yaml_empty_and_missing_files(tmp_path):
    bad = tmp_path / "broken.yaml"
    bad.write_text("beam: [1, 2\n")
    with pytest.raises(ConfigError, match=r"broken.yaml: line \d+ is not valid YAML"):
        config.load(bad)
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    with pytest.raises(ConfigError, match="empty.yaml: is empty"):
        config.load(empty)
    with pytest.raises(ConfigError, match="no such rig file"):
        config.load(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="no such rig .shipped rigs: solar-panel, steel-beam"):
        config.load("nope")


def test_cli_bad_rig_exits_2_without_traceback_in_a_real_process(tmp_path):
    path = _write(tmp_path, lambda d: d["motor"].__setitem__("R_a", -3.7))
    r = subprocess.run([sys.executable, "-m", "labrig.cli", "design", "--rig", str(path)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().endswith("motor.R_a must be > 0, got -3.7")
    assert "Traceback" not in r.stderr and r.stdout == ""


def test_a_bad_sim_section_fails_at_load(tmp_path):
    path = _write(tmp_path, lambda d: d["sim"]["backlash"].__setitem__("gap", -0.1))
    with pytest.raises(ConfigError,
                       match=r"steel-beam.yaml: sim.backlash.gap must be > 0, got -0.1"):
        config.load(path)


# ---- issue 14: every rig-file value that crashed, hung or exhausted memory is one line (exit 2)

def _raw(name: str) -> dict:
    return yaml.safe_load((SHIPPED / f"{name}.yaml").read_text(encoding="utf-8"))


def _leaves(node, prefix=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, prefix + (k,))
    else:
        yield prefix, node


@pytest.mark.parametrize("name", config.shipped_rigs())
def test_the_shipped_rigs_load_to_the_values_their_files_hold(name):
    """The strict parser and the bounds change nothing for a valid rig: every value of the shipped
    file (read by PyYAML itself) is the loaded config's, and the defaults are the schema's."""
    loaded = config.load(name).to_dict()
    n = 0
    for path, value in _leaves(_raw(name)):
        got = loaded
        for k in path:
            got = got[k]
        assert got == value and type(got) in (type(value), float), (path, got, value)
        n += 1
    assert n > 60


def _bad(tmp_path, mutate, name="steel-beam"):
    data = _raw(name)
    mutate(data)
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(data), encoding="utf-8")
    return p


def _set(path, value):
    def mutate(d):
        node = d
        for k in path[:-1]:
            node = node.setdefault(k, {})
        node[path[-1]] = value
    return mutate


# (mutation, the line's text after "<file>: "): each once gave exit 1, a hang or a MemoryError.
ISSUE_14 = [
    (_set(("signal_chain", "adc_bits"), 1),
     "signal_chain.adc_bits must be within [2, 32] (the converters the drivers model), got 1"),
    (_set(("signal_chain", "adc_bits"), 2000), "signal_chain.adc_bits must be within [2, 32]"),
    (_set(("wiring", "enable_bit"), 100), "wiring.enable_bit must be <= 31, got 100"),
    (_set(("beam", "length"), 1e308), "beam.length must be within [0.01, 100], got 1e+308"),
    (_set(("beam", "EI"), 1e-308), "beam.EI must be within [0.0001, 1e+08], got 1e-308"),
    (_set(("controller", "R"), 1e-300), "controller.R must be within [1e-12, 1e+12], got 1e-300"),
    (_set(("controller", "Q"), [0.0] * 8), "controller.Q[0] must be > 0 (the weight on the angle"),
    (_set(("beam", "gauges"), [0.5, 0.5, 0.5]), "beam.gauges[1] must differ from gauges[0]"),
    (_set(("controller", "settle_time"), 1e7), "controller.settle_time must be <= 600"),
    (_set(("controller", "slew_time"), 1e7), "controller.slew_time must be <= 60"),
    (_set(("sim", "drag", "points"), 10**7), "sim.drag.points must be <= 256, got 10000000"),
    (_set(("model", "n_modes"), 2000), "model.n_modes must be within [1, 12], got 2000"),
    (_set(("sim", "truth_modes"), 100_000),
     "sim.truth_modes must be <= 24 (the simulator's cost per sample), got 100000"),
    (_set(("wiring", "pot_channel"), 10**6), "wiring.pot_channel must be <= 15, got 1000000"),
    (_set(("wiring", "strain_channels"), [1, 2, 10**6]), "wiring.strain_channels[2] must be <= 15"),
    (_set(("sim", "substeps"), 2**30), "sim.substeps must be <= 64, got 1073741824"),
    (_set(("limits", "limit_cycle_window"), 1e7), "limits.limit_cycle_window must be <= 60"),
    (_set(("wiring", "watchdog"), 1e308), "wiring.watchdog must be within [0.001, 10]"),
    (_set(("bias_removal", "samples"), 10**6), "bias_removal.samples must be <= 10000"),
    (_set(("sim", "faults"), [{"kind": "drop", "count": 10**6}]),
     "sim.faults[0].count must be <= 10000"),
    (_set(("beam", "gauges"), [0.1] * 1000), "beam.gauges must have at most 15 entries (1000)"),
    (_set(("paper", "gains"), [1.0]), "paper.gains must be empty or have 4 entries"),
    (_set(("controller", "H"), [[1, 0, 0, 0], [2, 0, 0, 0]]),
     "controller.H must have independent rows (rank 1 of 2)"),
    (_set(("name",), ""), "name must be letters, digits, spaces and ._+- only"),
    (_set(("name",), "steel\x01beam"),
     "name must be printable text (it holds the control character '\\x01')"),
    (_set(("name",), "/etc/passwd"), "name must be letters, digits, spaces and ._+- only"),
    (_set(("name",), "x" * 65), "name must be at most 64 characters long (65)"),
    (_set(("beam", "gauge_names"), ["root", "", "mid"]), "beam.gauge_names[1] must not be empty"),
    (_set(("description",), "x" * 5000), "description must be at most 4096 characters long (5000)"),
]


@pytest.mark.parametrize("mutate, message", ISSUE_14,
                         ids=[m.split(" must")[0] for _, m in ISSUE_14])
def test_each_value_that_crashed_or_hung_is_one_line_naming_key_and_value(tmp_path, mutate,
                                                                          message, capsys):
    path = _bad(tmp_path, mutate)
    with pytest.raises(ConfigError) as err:
        config.load(path)
    assert str(err.value).startswith(f"{path}: {message}"), str(err.value)
    for argv in (["design"],
                 ["slew", "--virtual", "--duration", "0.2", "--no-record", "--rerun", "off"]):
        assert main([argv[0], "--rig", str(path), *argv[1:]]) == 2
        cap = capsys.readouterr()
        assert (cap.out == "" and cap.err.count("\n") == 1 and message in cap.err
                and "Traceback" not in cap.err)


def test_a_huge_integer_and_deep_nesting_are_refused_by_the_parser(tmp_path):
    text = (SHIPPED / "steel-beam.yaml").read_text(encoding="utf-8")
    big = tmp_path / "big.yaml"
    big.write_text(text.replace("  n_modes: 3 ", "  n_modes: " + "1" * 4300 + " "),
                   encoding="utf-8")
    with pytest.raises(ConfigError,
                       match=r"big\.yaml: line \d+ an integer of 4300 digits is too long"):
        config.load(big)
    deep = tmp_path / "deep.yaml"
    deep.write_text(text.replace("  gauges: [0.0, 0.22, 0.5]",
                                 "  gauges: " + "[" * 20000 + "]" * 20000),
                    encoding="utf-8")
    with pytest.raises(ConfigError, match=r"deep\.yaml: line \d+ "
                                          r"(nests deeper than 32 levels|is not valid YAML)"):
        config.load(deep)


def test_numbers_are_read_as_written_and_base_60_is_refused_with_the_reason(tmp_path):
    text = (SHIPPED / "steel-beam.yaml").read_text(encoding="utf-8")
    # YAML 1.1 (safe_load) reads 4e-4 as the string '4e-4'
    exp = tmp_path / "exp.yaml"
    exp.write_text(text + "calibration:\n  max_strain: 4e-4\n  max_age_days: 3E1\n",
                   encoding="utf-8")
    cal = config.load(exp).calibration
    assert cal.max_strain == 4e-4 and cal.max_age_days == 30.0
    sexa = tmp_path / "sexa.yaml"
    sexa.write_text(text.replace("  slew_time: 1.5", "  slew_time: 1:30"), encoding="utf-8")
    with pytest.raises(ConfigError,
                       match=r"controller\.slew_time must be a number \(base-60 times such as "
                             r"1:30 are not read: write the plain number\), got '1:30'"):
        config.load(sexa)


def test_a_multiline_description_and_plain_names_are_accepted(tmp_path):
    p = _bad(tmp_path, lambda d: d.update(name="Steel beam v2.1_lab+3",
                                          description="line one\nline two\twith a tab"))
    cfg = config.load(p)
    assert cfg.name == "Steel beam v2.1_lab+3" and cfg.description.count("\n") == 1


@pytest.mark.parametrize("bad", [{"k_b": 100.0}, {"c_v": 100.0}])
def test_a_degenerate_design_inside_the_bounds_is_one_line(tmp_path, bad, capsys):
    """A motor whose back-EMF or drag swamps the undamped beam leaves Eq. 31 without a usable
    solution (scipy raised LinAlgError: exit 1): DegenerateDesign, a ConfigError naming the
    weights."""
    from labrig.control import design
    from labrig.control.wellposed import DegenerateDesign

    # Table 2's weights (the strains weigh 1e-6 of the angle): the beam is all but unweighted.
    path = _bad(tmp_path, lambda d: (d["motor"].update(bad),
                                     d["controller"].update(Q=d["paper"]["weights"]["Q"])))
    with pytest.raises(DegenerateDesign,
                       match=r"controller gives no design: the Riccati equation \(Eq\. 31\)"):
        design(config.load(path))
    assert main(["design", "--rig", str(path)]) == 2
    cap = capsys.readouterr()
    assert cap.err.count("\n") == 1 and "controller.Q, R and weight_scale" in cap.err


def test_gauges_that_cannot_tell_the_modes_apart_name_the_gauges(tmp_path):
    from labrig.control import design
    from labrig.control.wellposed import DegenerateDesign

    # Distinct but 1e-13 ℓ apart: two rows of Ĉ agree to 13 digits (condition ~3e13).
    path = _bad(tmp_path, _set(("beam", "gauges"), [0.0, 0.5, 0.5 + 1e-13]))
    with pytest.raises(DegenerateDesign, match=r"beam\.gauges cannot tell the 3 modes apart: "
                                               r"Ĉ \(Eq\. 26\) is singular"):
        design(config.load(path))


def test_a_schedule_too_fast_for_its_step_names_the_pole(tmp_path, capsys):
    # A motor pole of ~2e6 1/s: exp(-Ā·1 ms) overflows in Van Loan's block (Eqs. 40-41).
    path = _bad(tmp_path, lambda d: d["motor"].update(k_b=84.9, R_a=0.00158), name="solar-panel")
    assert main(["design", "--rig", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "controller gives no time-varying schedule" in err
    assert re.search(r"fastest pole, [0-9.e+]+ 1/s, is too fast for steps of 0\.001 s", err), err
