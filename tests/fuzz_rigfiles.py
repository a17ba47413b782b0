"""Fuzz harness for rig files: hypothesis strategies of mutated rig files, and the promise each is
held to.

The promise: ``labrig design --rig F --json`` and a short ``labrig slew --rig F --virtual --duration
0.2 --no-record --json`` (labrig.cli.main, in this process) each exit 0 with a valid result (the
slew may also stop on an interlock, exit 3, its summary printed), or print one line and exit 2 —
never exit 1, a traceback, a floating-point warning on stderr, or more than ``HANG_S``. Some files
must be refused whatever labrig's bounds say, judged here independently (:func:`must_refuse`): a
key given twice, an alias bomb, nesting deeper than any rig file's, an integer of more digits than
any count, a number that is not finite, text where a number goes, a size or count beyond a million,
an empty or control-character name, a required section dropped.

Used by tests/test_rigfile_fuzz.py (a small deterministic budget) and benchmarks/fuzz.py (a large
one, with counts per outcome). A mutation is a plain tuple, so a failure prints what was done:

* ``("set", path, value)`` / ``("scale", path, factor)`` / ``("drop", path)`` /
  ``("swap", path, kind)`` — a value at ``path`` (a tuple of keys and indices; keys the file
  leaves at their defaults too) replaced by an extreme, scaled, removed, or its type changed;
* ``("nest", section, into)`` — a whole section moved inside another (``into`` None: inside
  itself);
* ``("dup", path, same)`` — the key at ``path`` given twice, with the same value or another;
* ``("raw", path, text)`` — the value written as YAML text: ``1:30``, ``1e-3``, ``yes``, ``010``, a
  tag, ...;
* ``("bomb", path, levels)`` — the value an alias of a billion-laughs tree ``levels`` deep;
* ``("deep", path, depth)`` — the value a list nested ``depth`` deep;
* ``("bigint", path, digits)`` — the value an integer of ``digits`` digits;
* ``("perturb", ((path, factor), ...))`` — up to four physical numbers each scaled by 10^±3 at most.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import io
import json
import math
import time
import types
import typing
import warnings
from collections import Counter
from pathlib import Path
from typing import Any

import yaml
from hypothesis import strategies as st

from fuzz_guard import hang_guard as _hang_guard

HANG_S = 30.0        # a design and a 0.2-s virtual slew take a fraction of a second: only a hang
                     # gets near this
RIGS = ("steel-beam", "solar-panel")
DESIGN = ["design", "--json"]
SLEW = ["slew", "--virtual", "--duration", "0.2", "--no-record", "--rerun", "off", "--json"]
MAX_LINE = 600       # one error line, bounded (labrig's own bounds give ~400 at most)
SECTIONS = ("beam", "model", "motor", "signal_chain", "controller", "limits", "wiring", "paper",
            "calibration", "bias_removal", "sim")
REQUIRED = ("name", "beam", "motor", "signal_chain", "controller", "limits")


def hang_guard(seconds: float = HANG_S):
    """The shared guard (tests/fuzz_guard.py) at this harness's bound."""
    return _hang_guard(seconds)


# ---- the files mutated ---------------------------------------------------------------------------

def base(rig: str) -> dict:
    """The shipped rig file's document (read with PyYAML itself: the harness does not trust labrig's
    parser to build its inputs)."""
    from labrig import config

    return yaml.safe_load((config.RIGS_DIR / f"{rig}.yaml").read_text(encoding="utf-8"))


def _schema_paths() -> list[tuple]:
    """Every leaf key the schema knows (the rig file's and the sim: section's), with its Python type
    name: also the keys a shipped file leaves at their defaults."""
    from labrig import config
    from labrig.config.sim import SimConfig

    out: list[tuple] = []

    def walk(cls, prefix):
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if not f.init or f.name == "source":
                continue
            tp = hints[f.name]
            if typing.get_origin(tp) in (typing.Union, types.UnionType):
                tp = [a for a in typing.get_args(tp) if a is not type(None)][0]
            path = prefix + (f.name,)
            if isinstance(tp, type) and dataclasses.is_dataclass(tp):
                walk(tp, path)
            elif f.name == "sim":
                walk(SimConfig, path)
            else:
                out.append((path, getattr(tp, "__name__", str(tp))))

    walk(config.RigConfig, ())
    return out


PATHS = _schema_paths()
NUMERIC = {p for p, t in PATHS if t in ("float", "int")}
COUNTS = {p for p, t in PATHS if t == "int"}
EXTREMES = (0, -0.0, 1, -1, 2, 3, 0.5, 100, 2000, 10**6, 10**7, 2**30, 2**31, 2**63, 10**30,
            1e-300, -1e-300, 5e-324, 1e-12, 1e12, 1e300, 1e308, -1e308,
            math.nan, math.inf, -math.inf,
            "", " ", "x", "nan", "1:30", "yes", "/etc/passwd", "a\x01b", "rig\nname", "x" * 5000,
            True, False, None, [], {}, [1.0, 2.0], [0.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.0] * 1000,
            [[1.0, 0.0, 0.0, 0.0]], [[1, 0, 0, 0], [2, 0, 0, 0]])
FACTORS = (0.0, 1e-9, 1e-3, 0.5, 0.99, 1.01, 2.0, 1e3, 1e9, -1.0)
RAW = ("1:30", "1:30:00", "1e-3", "1E3", "2.5e+2", "0x10", "0o17", "010", "1_000",
       ".inf", "-.inf", ".nan", "~", "yes", "off", "2024-01-01",
       "!!binary aGVsbG8=", "!!python/object/apply:os.system ['true']", "!foo 1",
       "*undefined", '"a\\x01"', "&x 1", "[1, 2", "{a: 1}", "- 1")
FAULTS = ([{"kind": "stuck", "channel": 1}], [{"kind": "disconnect", "at": 0.1}],
          [{"kind": "drop", "count": 10**6}], [{"kind": "drop", "count": 10_000}],
          [{"kind": "late", "count": 3, "delay": 1e9}], [{"kind": "stuck", "channel": 10**6}],
          [{"kind": "noise_burst", "sigma": 1e300}], [{"kind": "amp_fault", "at": 0.05}] * 100)


PHYSICAL = (
    [("beam", k) for k in ("length", "EI", "rho", "h")]
    + [("motor", k) for k in ("k_t", "k_b", "R_a", "L_a", "I_m", "N_g", "c_v")]
    + [("signal_chain", k) for k in ("c_p", "c_s", "gauge_factor", "bridge_excitation",
                                     "motor_gain", "machine_unit")]
    + [("controller", k) for k in ("Q", "R", "weight_scale", "slew_time", "rate_cutoff_hz")]
    + [("limits", "motor_voltage"), ("sim", "modal_damping"), ("sim", "drag", "Cd"),
       ("sim", "friction", "torque"), ("sim", "backlash", "gap"), ("sim", "true_c_s")])


@st.composite
def _path(draw, numeric: bool = False):
    pool = sorted(NUMERIC) if numeric else [p for p, _ in PATHS]
    return draw(st.sampled_from(pool))


@st.composite
def mutation(draw):
    kind = draw(st.sampled_from(("set", "set", "set", "set", "scale", "scale", "drop", "swap",
                                 "nest", "dup", "raw", "raw", "bomb", "deep", "bigint", "faults",
                                 "perturb", "perturb", "perturb")))
    if kind == "perturb":
        # Several physical numbers moved by up to three decades each: the combinations inside the
        # bounds, where a design may be degenerate although every number is plausible alone.
        picks = draw(st.lists(st.sampled_from(PHYSICAL), min_size=1, max_size=4, unique=True))
        return ("perturb", tuple((p, 10.0 ** draw(st.floats(-3.0, 3.0))) for p in picks))
    if kind == "set":
        return ("set", draw(_path()), draw(st.sampled_from(EXTREMES)))
    if kind == "scale":
        return ("scale", draw(_path(numeric=True)), draw(st.sampled_from(FACTORS)))
    if kind == "drop":
        paths = [p for p, _ in PATHS] + [(s,) for s in SECTIONS + ("name",)]
        return ("drop", draw(st.sampled_from(paths)))
    if kind == "swap":
        kinds = ("str", "list", "map", "null", "bool")
        return ("swap", draw(_path()), draw(st.sampled_from(kinds)))
    if kind == "nest":
        return ("nest", draw(st.sampled_from(SECTIONS)), draw(st.sampled_from(SECTIONS + (None,))))
    if kind == "dup":
        paths = [p for p, _ in PATHS] + [(s,) for s in SECTIONS]
        return ("dup", draw(st.sampled_from(paths)), draw(st.booleans()))
    if kind == "raw":
        return ("raw", draw(_path()), draw(st.sampled_from(RAW)))
    if kind == "bomb":
        paths = [("controller", "H"), ("beam", "gauges"), ("name",), ("sim",), ("description",)]
        return ("bomb", draw(st.sampled_from(paths + [p for p, _ in PATHS])),
                draw(st.sampled_from((3, 6, 9))))
    if kind == "deep":
        return ("deep", draw(_path()), draw(st.sampled_from((20, 40, 1000, 20_000))))
    if kind == "bigint":
        return ("bigint", draw(_path(numeric=True)),
                draw(st.sampled_from((20, 33, 400, 4300, 20_000))))
    return ("set", ("sim", "faults"), draw(st.sampled_from(FAULTS)))


def mutations():
    return st.lists(mutation(), min_size=1, max_size=3)


def _parent(doc: Any, path: tuple, create: bool) -> tuple[Any, Any] | None:
    """(container, last key) of ``path`` in ``doc`` (sections made on the way if ``create``), or
    None."""
    node = doc
    for key in path[:-1]:
        if isinstance(node, dict):
            if key not in node:
                if not create:
                    return None
                node[key] = {}
            node = node[key]
        elif isinstance(node, list) and isinstance(key, int) and key < len(node):
            node = node[key]
        else:
            return None
    if not isinstance(node, (dict, list)):
        return None
    return node, path[-1]


def _scaled(v: Any, factor: float) -> Any:
    """A number (or each number of a list) times ``factor``; anything else as it is."""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return v * factor
    if isinstance(v, list):
        return [_scaled(x, factor) if isinstance(x, (int, float)) else x for x in v]
    return v


def _swap(value: Any, kind: str) -> Any:
    return {"str": str(value)[:100], "list": [value], "map": {"v": value}, "null": None,
            "bool": True}[kind]


# How the oracle reads each RAW text, by the YAML 1.2 core schema (written out here, not taken from
# labrig's parser): a number, or text (a string where a number goes is refused), or not plain data.
RAW_NUMBERS = {"1e-3": 1e-3, "1E3": 1e3, "2.5e+2": 250.0, "0x10": 16, "0o17": 15, "010": 10,
               ".inf": math.inf, "-.inf": -math.inf, ".nan": math.nan, "~": None, "&x 1": 1}
RAW_NOT_DATA = ("!!binary aGVsbG8=", "!!python/object/apply:os.system ['true']", "!foo 1",
                "*undefined", "[1, 2", "- 1")
_RAW_TEXT = {"1:30": "1:30", "1:30:00": "1:30:00", "1_000": "1_000", "yes": "yes", "off": "off",
             "2024-01-01": "2024-01-01", '"a\\x01"': "a\x01", "{a: 1}": {"a": 1}}


def apply(muts: list[tuple], doc0: dict) -> tuple[str, dict, set[str]]:
    """The mutated file's text, the document the oracle judges (what the text means by YAML 1.2),
    and the flags that make it refused whatever labrig's bounds are ("dup", "bomb", ...: text-level
    mutations the document cannot show), counted only where their mark survives in the text."""
    doc = copy.deepcopy(doc0)
    marks: dict[str, tuple[str, Any, str | None]] = {}  # mark -> (YAML text, oracle's value, flag)
    prefix = ""
    for m in muts:
        kind = m[0]
        if kind == "perturb":
            for path, factor in m[1]:
                at = _parent(doc, path, create=False)
                if at is not None and isinstance(at[0], dict) and path[-1] in at[0]:
                    at[0][path[-1]] = _scaled(at[0][path[-1]], factor)
            continue
        if kind == "nest":
            section, into = m[1], m[2]
            if section in doc:
                value = doc.pop(section)
                if into is None or into == section:
                    doc[section] = {section: value}
                elif isinstance(doc.get(into), dict):
                    doc[into][section] = value
                else:
                    doc[into] = {section: value}
            continue
        at = _parent(doc, m[1], create=kind not in ("drop", "scale", "swap"))
        if at is None:
            continue
        node, key = at
        if isinstance(node, list) and not (isinstance(key, int) and key < len(node)):
            continue
        present = key in node if isinstance(node, dict) else True
        if kind == "set":
            node[key] = copy.deepcopy(m[2])
        elif kind == "scale" and present:
            node[key] = _scaled(node[key], m[2])
        elif kind == "drop" and present:
            del node[key]
        elif kind == "swap" and present:
            node[key] = _swap(node[key], m[2])
        elif kind == "dup" and isinstance(node, dict):
            value = node.get(key, 1.0)
            other = copy.deepcopy(value) if m[2] else ({} if isinstance(value, dict) else 7.0)
            mark = f"@@D{len(marks)}@@"
            marks[mark] = (str(key), None, "dup")
            items = list(node.items()) if key in node else [*node.items(), (key, value)]
            node.clear()
            for k, v in items:
                node[k] = v
                if k == key:
                    node[mark] = other
        elif kind in ("raw", "bomb", "deep", "bigint"):
            mark = f"@@V{len(marks)}@@"
            node[key] = mark
            if kind == "raw":
                text = m[2]
                if text in RAW_NOT_DATA:
                    marks[mark] = (text, None, "not plain data")
                else:
                    value = RAW_NUMBERS[text] if text in RAW_NUMBERS else _RAW_TEXT[text]
                    marks[mark] = (text, value, None)
            elif kind == "bomb":
                levels = m[2]
                tree = ["lol0: &lol0 [" + ", ".join(["lol"] * 10) + "]"]
                tree += [f"lol{k}: &lol{k} [" + ", ".join([f"*lol{k - 1}"] * 10) + "]"
                         for k in range(1, levels)]
                prefix = "\n".join(tree) + "\n"
                # 10^levels strings: a bomb from 6 levels on; a small tree is an unknown top-level
                # key.
                marks[mark] = (f"*lol{levels - 1}", None,
                               "bomb" if levels >= 6 else "unknown key lol0")
            elif kind == "deep":
                depth = m[2]
                marks[mark] = ("[" * depth + "1" + "]" * depth, None,
                               "deep" if depth >= 40 else None)
                if depth < 40:
                    nested: Any = 1
                    for _ in range(depth):
                        nested = [nested]
                    marks[mark] = (marks[mark][0], nested, None)
            else:
                digits = m[2]
                marks[mark] = ("1" * digits, None if digits >= 33 else int("1" * digits),
                               "bigint" if digits >= 33 else None)
    text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=False, width=4096,
                          allow_unicode=True)
    flags: set[str] = set()
    for mark, (yaml_text, _, flag) in marks.items():
        if mark in text:
            text = text.replace(f"'{mark}'", yaml_text).replace(mark, yaml_text)
            if flag:
                flags.add(flag)
    judged = _substitute(doc, {m: v for m, (_, v, _) in marks.items()})
    return prefix + text, judged, flags


def _substitute(node: Any, values: dict[str, Any]) -> Any:
    if isinstance(node, dict):
        return {k: _substitute(v, values) for k, v in node.items()
                if not (isinstance(k, str) and k in values)}
    if isinstance(node, list):
        return [_substitute(v, values) for v in node]
    if isinstance(node, str) and node in values:
        return copy.deepcopy(values[node])
    return node


# ---- the oracle ----------------------------------------------------------------------------------

def _real(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


OPTIONAL_NONE = ("width", "kc_coefficient", "true_c_p", "true_c_s", "duration", "channel", "volts",
                 "sigma", "delay", "torque_shaping_constant")


def must_refuse(doc: Any, flags: set[str]) -> str | None:
    """Why both commands must refuse the file (None: it may be valid), judged independently of
    labrig's bounds: what no rig file can hold."""
    if flags:
        return sorted(flags)[0]
    if not isinstance(doc, dict):
        return "not a mapping"
    for key in REQUIRED:
        if key not in doc:
            return f"{key} dropped"
    name = doc.get("name")
    if not isinstance(name, str) or not name.strip() or any(not c.isprintable() for c in name):
        return "name"
    for path in NUMERIC:
        at = _parent(doc, path, create=False)
        if at is None or not isinstance(at[0], dict) or path[-1] not in at[0]:
            continue
        v = at[0][path[-1]]
        if v is None and path[-1] in OPTIONAL_NONE:
            continue
        if not _real(v):
            return f"{'.'.join(path)} not a finite number"
        if path in COUNTS and abs(v) > 10**6 and path[-1] != "seed":
            return f"{'.'.join(path)} a count beyond a million"
    return None


# ---- the promise ---------------------------------------------------------------------------------

def _call(argv: list[str]) -> tuple[int, str, str, list]:
    from labrig.cli import main

    out, err = io.StringIO(), io.StringIO()
    t0 = time.monotonic()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with hang_guard(), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(argv)
    # The alarm may land where labrig catches exceptions (the loop's fault handling): the clock
    # says.
    took = time.monotonic() - t0
    assert took < HANG_S, (argv[0], f"ran {took:.1f} s (a hang)", err.getvalue()[-300:])
    # What a user's terminal would show of them (the default filters hide deprecations).
    shown = [w for w in caught if issubclass(w.category, (RuntimeWarning, UserWarning))]
    return code, out.getvalue(), err.getvalue(), shown


def _lines(err: str) -> list[str]:
    """stderr's lines that are not labrig's own warnings (``warning: ...``, allowed beside a
    result)."""
    return [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("warning: ")]


def _one_line(what: str, code: int, out: str, err: str) -> None:
    assert out == "", (what, out[:300])
    lines = _lines(err)
    assert len(lines) == 1 and lines[0].startswith("error: "), (what, err[-1500:])
    assert len(lines[0]) <= MAX_LINE and "Traceback" not in err, (what, len(lines[0]),
                                                                  lines[0][:300])


def check(rig: str, muts: list[tuple], work: Path, stats: Counter | None = None) -> str:
    """Write the mutated file, run both commands, assert the promise; return the outcome
    ("design 0, slew 0", "design 2", ...)."""
    text, judged, flags = apply(muts, base(rig))
    path = work / f"{rig}-fuzz.yaml"
    path.write_text(text, encoding="utf-8")
    refuse = must_refuse(judged, flags)
    what = (rig, muts)

    code, out, err, warned = _call([DESIGN[0], "--rig", str(path), *DESIGN[1:]])
    assert code in (0, 2), (what, "design", code, err[-1500:])
    assert not warned, (what, "design", [str(w.message)[:200] for w in warned])
    if code == 2:
        _one_line((what, "design"), code, out, err)
        outcome = "design 2"
    else:
        assert refuse is None, (what, f"design accepted a file that must be refused ({refuse})")
        assert not _lines(err), (what, "design", err[-1500:])
        rep = json.loads(out)                  # strict JSON (labrig prints it with allow_nan=False)
        gains = rep["g_ss"]
        assert gains and all(_real(g) for g in gains), (what, gains)
        code, out, err, warned = _call([SLEW[0], "--rig", str(path), *SLEW[1:]])
        assert code in (0, 2, 3), (what, "slew", code, err[-1500:])
        assert not warned, (what, "slew", [str(w.message)[:200] for w in warned])
        if code == 2:
            _one_line((what, "slew"), code, out, err)
        else:
            summary = json.loads(out)
            if code == 0:
                assert (summary["exit_status"] == "ok"
                        and summary["loop"]["ticks"] > 0), (what, summary)
            else:                              # an interlock stop: named, the run's summary printed
                assert summary["interlocks"] and summary["exit_status"] != "ok", (what, summary)
        outcome = f"design 0, slew {code}"
    if stats is not None:
        stats[outcome] += 1
        if refuse is not None:
            stats["refused as it must"] += 1
    return outcome
