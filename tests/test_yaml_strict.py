"""labrig.formats.safe_yaml: safe_load's plain data, YAML 1.2 core numbers, and one clear line
(ConfigError, exit 2) for what a hostile or unlucky file can do: duplicate keys, alias bombs,
recursive aliases, deep nesting, giant integers, foreign tags, special or huge files."""

from __future__ import annotations

import os
import re

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from labrig import config
from labrig.cli import main
from labrig.errors import KEY_CHARS, SOURCE_CHARS, VALUE_CHARS, ConfigError
from labrig.formats import safe_yaml

SHIPPED = config.RIGS_DIR
# One error line at most: the file, the key and the value bounded, plus the problem text.
LINE_MAX = SOURCE_CHARS + KEY_CHARS + VALUE_CHARS + 200


@pytest.fixture(params=["libyaml", "python"])
def parser(request, monkeypatch):
    """Every behaviour holds on both parsers: libyaml's (the default) and PyYAML's own (the
    fallback)."""
    if request.param == "libyaml":
        if safe_yaml._FastParser is None:
            pytest.skip("PyYAML without libyaml")
        monkeypatch.setattr(safe_yaml, "_Loader", safe_yaml._make_loader(safe_yaml._FastParser))
    else:
        monkeypatch.setattr(safe_yaml, "_Loader", safe_yaml._make_loader(safe_yaml._PyParser))
    return safe_yaml.parse


def _refused(parse, text: str, pattern: str) -> str:
    with pytest.raises(ConfigError) as err:
        parse(text, "f.yaml")
    msg = str(err.value)
    assert re.search(pattern, msg), msg
    assert "\n" not in msg and len(msg) <= LINE_MAX, msg
    return msg


@pytest.mark.parametrize("name", config.shipped_rigs())
def test_shipped_rig_files_parse_to_what_safe_load_gives(parser, name):
    text = (SHIPPED / f"{name}.yaml").read_text(encoding="utf-8")
    assert parser(text, name) == yaml.safe_load(text)


def test_numbers_as_people_write_them_and_nothing_yaml_1_1_reads_into_them(parser):
    data = parser("a: 1e-3\nb: 1.0e-3\nc: 1:30\nd: yes\ne: 010\nf: 0x1F\ng: 0o17\n"
                  "h: .inf\ni: -.INF\nj: ~\nk: 1_000\nl: 2024-01-01\nm: '1'\nn: +1\n"
                  "o: .5\np: 1.\nq: null\nr: True\ns: off\nt: 2E+2\nu: -0\nv:\n", "f.yaml")
    assert data["a"] == data["b"] == 0.001 and type(data["a"]) is float
    assert data["c"] == "1:30"                      # YAML 1.1: the sexagesimal 90
    assert data["d"] == "yes" and data["s"] == "off"    # YAML 1.1: booleans
    assert data["e"] == 10                          # YAML 1.1: octal 8
    assert (data["f"], data["g"]) == (31, 15)
    assert data["h"] == float("inf") and data["i"] == float("-inf")
    assert data["j"] is None and data["q"] is None and data["v"] is None
    assert data["k"] == "1_000"                     # YAML 1.1: 1000
    assert data["l"] == "2024-01-01"                # YAML 1.1: a datetime.date
    assert data["m"] == "1" and data["n"] == 1 and data["o"] == 0.5 and data["p"] == 1.0
    assert data["r"] is True and data["t"] == 200.0 and data["u"] == 0
    nan = parser("x: .nan\n", "f.yaml")["x"]
    assert nan != nan


@pytest.mark.parametrize("text, pattern", [
    ("a: 1\na: 2\n", r"^f\.yaml: a is given twice \(lines 1 and 2\)"),
    ("beam:\n  EI: 0.7\n  rho: 0.5\n  EI: 1.0e-3\n",
     r"^f\.yaml: beam\.EI is given twice \(lines 2 and 4\)"),
    ("beam: {x: 1}\nother: 2\nbeam: {y: 2}\n", r"^f\.yaml: beam is given twice \(lines 1 and 3\)"),
    ("x:\n  - {a: 1}\n  - {a: 1, b: 2, a: 3}\n",
     r"^f\.yaml: x\[1\]\.a is given twice \(lines 3 and 3\)"),
    ("s:\n  t:\n    u:\n      v: 1\n      v: 2\n",
     r"^f\.yaml: s\.t\.u\.v is given twice \(lines 4 and 5\)"),
    ("1: a\n01: b\n", r"^f\.yaml: 01 is given twice \(lines 1 and 2\)"),     # the same integer key
])
def test_duplicate_keys_are_refused_at_any_depth_naming_the_key_and_both_lines(parser, text,
                                                                              pattern):
    _refused(parser, text, pattern)


def test_a_duplicate_in_a_rig_file_fails_its_load_and_the_cli_exits_2(tmp_path, capsys):
    text = (SHIPPED / "steel-beam.yaml").read_text(encoding="utf-8")
    first = next(i for i, line in enumerate(text.splitlines(), 1) if line.startswith("  EI:"))
    bad = text.replace("  rho:", "  EI: 1.0e-3\n  rho:", 1)
    p = tmp_path / "dup.yaml"
    p.write_text(bad, encoding="utf-8")
    pattern = rf"dup\.yaml: beam\.EI is given twice \(lines {first} and \d+\)"
    with pytest.raises(ConfigError, match=pattern):
        config.load(p)
    whole = text + "beam:\n  length: 2.0\n"
    p.write_text(whole, encoding="utf-8")
    assert main(["design", "--rig", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "beam is given twice (lines " in err and "Traceback" not in err


def _laughs(levels: int, fan: int = 10, key: str = "x") -> str:
    lines = ["l0: &l0 [" + ", ".join(["lol"] * fan) + "]"]
    for i in range(1, levels):
        lines.append(f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * fan) + "]")
    lines.append(f"{key}: *l{levels - 1}")
    return "\n".join(lines) + "\n"


def test_a_billion_laughs_is_refused_while_it_is_composed(parser):
    # Nine levels of ten: 10^9 strings if expanded. The count is kept as aliases are met, so the
    # refusal comes at the first level whose expansion passes the bound (line 5: 111 111 nodes).
    msg = _refused(parser, _laughs(9), r"^f\.yaml: line 5 expands to more than 100000 nodes")
    assert "lol" not in msg
    # A few aliases are fine: they are ordinary YAML.
    assert (parser("a: &a [1, 2]\nb: *a\nc: *a\n", "f.yaml")
            == {"a": [1, 2], "b": [1, 2], "c": [1, 2]})


@pytest.mark.parametrize("where", ["controller:\n  H: *l8\n", "name: *l8\n",
                                   "beam:\n  gauges: [*l8]\n"])
def test_an_alias_bomb_in_a_rig_file_is_one_short_line(tmp_path, capsys, where):
    bomb = _laughs(9).rsplit("\n", 2)[0] + "\n" + where
    p = tmp_path / "bomb.yaml"
    p.write_text(bomb, encoding="utf-8")
    assert main(["design", "--rig", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and len(err) <= LINE_MAX and "expands to more than" in err


def test_recursive_and_undefined_aliases_are_refused(parser):
    _refused(parser, "a: &a [1, *a]\n", r"line 1 alias \*a lies inside its own anchor")
    _refused(parser, "a: &m {b: *m}\n", r"alias \*m lies inside its own anchor")
    _refused(parser, "a: *nope\n", r"line 1 alias \*nope is not defined above")
    _refused(parser, "a: &x 1\nb: &x 2\n", r"line 2 anchor &x is defined twice \(first at line 1\)")


@pytest.mark.parametrize("text", [
    "[" * 20000 + "]" * 20000,
    "a: " + "{b: " * 5000 + "1" + "}" * 5000,
    "".join(" " * i + "- \n" for i in range(0, 400, 2)) + " " * 400 + "- 1\n",
])
def test_deep_nesting_is_refused_before_python_recurses(parser, text):
    _refused(parser, text,
             r"^f\.yaml: (line \d+ nests deeper than 32 levels|line \d+ is not valid YAML)")


def test_nesting_up_to_the_bound_is_accepted(parser):
    data = parser("[" * 31 + "1" + "]" * 31, "f.yaml")      # 31 lists and the scalar: 32 levels
    for _ in range(30):
        data = data[0]
    assert data == [1]
    _refused(parser, "[" * 32 + "1" + "]" * 32, r"line 1 nests deeper than 32 levels")


def test_integers_with_absurdly_many_digits_are_refused(parser):
    assert parser("seed: " + "9" * 32, "f.yaml")["seed"] == int("9" * 32)
    _refused(parser, "seed: " + "9" * 33,
             r"line 1 an integer of 33 digits is too long \(at most 32\)")
    msg = _refused(parser, "seed: " + "1" * 4300, r"an integer of 4300 digits is too long")
    assert "1111111111" not in msg
    _refused(parser, "x: 1." + "0" * 200, r"a number of 202 characters is too long")


@pytest.mark.parametrize("text, pattern", [
    ("a: !!binary aGVsbG8=\n", r"line 1 tag tag:yaml.org,2002:binary is not accepted"),
    ("a: !!timestamp 2024-01-01\n", r"tag tag:yaml.org,2002:timestamp is not accepted"),
    ("a: !!set {x, y}\n", r"tag tag:yaml.org,2002:set is not accepted"),
    ("a: !!python/object/apply:os.system [echo]\n",
     r"tag tag:yaml.org,2002:python/object/apply:o… is not accepted"),
    ("a: !foo x\n", r"tag !foo is not accepted"),
    ("a: !!int 1:30\n", r"line 1 '1:30' is not an integer"),
    ("a: !!float 1:30\n", r"line 1 '1:30' is not a number"),
    ("a: !!bool yes\n", r"line 1 'yes' is not true or false"),
    ("? [a, b]\n: 1\n", r"the top level has a key that is a list or a mapping"),
    ("a: 1\n---\nb: 2\n", r"line 2 is not valid YAML"),
    ("a: [1, 2\n", r"is not valid YAML"),
])
def test_what_is_not_plain_data_is_refused(parser, text, pattern):
    _refused(parser, text, pattern)


def test_core_tags_given_explicitly_still_work(parser):
    assert parser("a: !!str 1\nb: !!int '7'\nc: !!float '1e-3'\nd: !!bool 'true'\n", "f.yaml") == {
        "a": "1", "b": 7, "c": 0.001, "d": True}


def test_error_lines_are_bounded_whatever_the_file_holds(parser):
    long_key = "k" * 100_000          # an explicit key: an implicit one is at most 1024 characters
    msg = _refused(parser, f"? {long_key}\n: 1\n? {long_key}\n: 2\n",
                   r"is given twice \(lines 1 and 3\)")
    assert "…" in msg
    ctrl = _refused(parser, '"a\\x01\\nb": 1\n"a\\x01\\nb": 2\n', r"is given twice")
    assert "\x01" not in ctrl and "\\x01" in ctrl


def test_empty_and_comment_only_documents_are_none(parser):
    assert parser("", "f.yaml") is None and parser("# nothing\n", "f.yaml") is None


def test_read_text_takes_regular_bounded_utf8_files_only(tmp_path):
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)                            # opening it for reading would block: never opened
    with pytest.raises(ConfigError, match=r"fifo\.yaml: is not a regular file"):
        safe_yaml.read_text(fifo, str(fifo))
    dev = tmp_path / "zero.yaml"
    dev.symlink_to("/dev/zero")
    with pytest.raises(ConfigError, match=r"zero\.yaml: is not a regular file"):
        config.load(dev)
    big = tmp_path / "big.yaml"
    big.write_bytes(b"# " + b"x" * safe_yaml.MAX_BYTES + b"\n")
    with pytest.raises(ConfigError, match=r"big\.yaml: is larger than 1024 KiB"):
        config.load(big)
    latin = tmp_path / "latin.yaml"
    latin.write_bytes(b"name: caf\xe9\n")
    with pytest.raises(ConfigError, match=r"latin\.yaml: is not UTF-8 text \(byte 9\)"):
        config.load(latin)
    (tmp_path / "dir.yaml").mkdir()
    with pytest.raises(ConfigError, match=r"dir\.yaml: is not a regular file"):
        config.load(tmp_path / "dir.yaml")


def test_a_rig_name_too_long_for_the_file_system_is_one_line(capsys):
    assert main(["design", "--rig", "a" * 5000]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and len(err) <= LINE_MAX and "Traceback" not in err


_plain = st.recursive(
    st.none() | st.booleans() | st.integers(-10**20, 10**20) | st.floats(allow_nan=False)
    | st.text(st.characters(blacklist_categories=("Cs",)), max_size=12)
    | st.sampled_from(["1e3", "0o17", "0x1F", "True", "yes", "1:30", "~", "", "null", ".inf", "010",
                       "1_000"]),
    lambda inner: (st.lists(inner, max_size=4)
                   | st.dictionaries(st.text(max_size=6), inner, max_size=4)),
    max_leaves=20)


@settings(max_examples=150, derandomize=True, database=None, deadline=None)
@given(data=_plain)
def test_dump_writes_what_parse_reads_back(data):
    assert safe_yaml.parse(safe_yaml.dump(data), "f.yaml") == data


def test_safe_dump_alone_would_not_round_trip_what_looks_like_a_core_number():
    # Why dump exists: PyYAML's dumper quotes by YAML 1.1, which reads these as strings.
    for text in ("1e3", "0o17"):
        assert safe_yaml.parse(yaml.safe_dump({"name": text}), "f.yaml")["name"] != text
        assert safe_yaml.parse(safe_yaml.dump({"name": text}), "f.yaml")["name"] == text


def test_a_rig_named_like_a_number_survives_every_round_trip_through_yaml(tmp_path):
    # The emulator (its rig snapshot), labrig view (the recording's) and the calibration file
    # (its rig:) each write a rig's data as YAML and read it back strictly: a name such as 1e3 must
    # come back the string it was (PyYAML's safe_dump leaves it bare, a number to the core schema).
    from calibration import results
    from labrig import config
    from labrig.formats import safe_yaml
    from labrig.sim.emulator import _build_sim

    text = (config.RIGS_DIR / "steel-beam.yaml").read_text()
    text = text.replace("name: steel-beam", "name: '1e3'", 1)
    cfg = config.loads(text, "x.yaml")
    assert cfg.name == "1e3"
    assert config.loads(safe_yaml.dump(cfg.to_dict()), "snapshot").name == "1e3"
    assert _build_sim({"rig": cfg.to_dict()}).cfg.name == "1e3"
    path = results.write_atomic(tmp_path / "c.yaml", {"rig": "1e3", "x": "0o17"}, safe_yaml.dump)
    assert safe_yaml.parse(path.read_text(), str(path)) == {"rig": "1e3", "x": "0o17"}
