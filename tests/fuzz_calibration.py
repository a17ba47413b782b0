"""Fuzz harness for calibration files: hypothesis strategies of mutated calibration files and the
promise each is held to.

The promise: ``labrig calibrate --show --file F`` and a short ``labrig slew --virtual --calibration
F`` (labrig.cli.main, in this process) each exit 0 with a valid result, or print one line and exit
2 — never exit 1, a traceback, or a hang — and a file that should not be used never arms the rig.
"Should not" is judged here, independently of labrig's own bounds (labrig.calibrations), against
the simulated rig's true constants and what no calibration can be: a file of another rig, of an
unknown or missing backend, of hardware (for the simulated slew), a future or inconsistent date, a
format other than 1, c_p or a c_s more than a factor 2 from the truth (a slew that lands at double
or half its angle), an offset or e_0 beyond half the converter's range, a non-finite constant, a
key given twice, an alias bomb, nesting beyond any calibration's — each must be refused (exit 2),
and the motor never enabled. Any other file may be refused or used; used, its constants must be
the ones shown and the run ``ok``.

Used by tests/test_calibration_fuzz.py (a small deterministic budget) and benchmarks/fuzz.py (a
large one, with counts per outcome). A mutation is a plain tuple, so a failure prints what was
done to the file:

* ``("set", path, value)`` / ``("scale", path, factor)`` / ``("drop", path)`` /
  ``("swap", path, kind)``
    — a value at ``path`` (a tuple of keys and indices) replaced, scaled, removed, or its type
  changed;
* ``("backend", value)`` / ``("rig", value)`` (None: the key removed), ``("dates", days, shift)`` —
    ``created`` moved ``days`` from now and ``date`` ``shift`` days from its day,
  ``("device", value)``;
* ``("duplicate", line, same)`` — a line ``key: value`` given twice (with the same value or
  another);
* ``("bomb", levels)`` — a billion-laughs alias tree in ``software:``; ``("nest", depth)`` — a list
    nested ``depth`` deep in ``software:``; ``("bigint", digits)`` — c_p written with ``digits``
  digits;
* ``("truncate", at)`` / ``("flip", [(offset, xor), ...])`` — the text cut or its bytes flipped.
"""

from __future__ import annotations

import contextlib
import copy
import datetime as dt
import io
import json
import math
import time
from collections import Counter
from pathlib import Path
from typing import Any

import yaml
from hypothesis import strategies as st

from fuzz_guard import hang_guard as _hang_guard

# a show takes milliseconds and a 0.2-s virtual slew well under a second: a hang only
HANG_S = 30.0
RIG = "steel-beam"
SLEW = ["slew", "--rig", RIG, "--virtual", "--duration", "0.2", "--no-record", "--rerun", "off",
        "--json",
        "--no-bias-removal"]
SHOW = ["calibrate", "--rig", RIG, "--show", "--json"]
# one error line, bounded (labrig's own bound is lower; this one says "bounded")
MAX_LINE = 1200


def hang_guard(seconds: float = HANG_S):
    """The shared guard (tests/fuzz_guard.py) at this harness's bound."""
    return _hang_guard(seconds)


# ---- the file mutated --------------------------------------------------------------------------

def make_base() -> dict:
    """A calibration of the simulated steel beam as ``labrig calibrate --yes`` makes it (fewest
    points), made a day ago."""
    from labrig import calibrations as cc
    from labrig import config
    from labrig.rig import build_rig
    from labrig.sim.setter import SimFixtureSetter

    cfg = config.load(RIG)
    rig = build_rig(cfg)
    with rig:
        doc = cc.calibrate(rig, SimFixtureSetter(rig), cc.CalOptions(points=5, samples=50))
    when = dt.datetime.now(dt.timezone.utc).replace(microsecond=0) - dt.timedelta(days=1)
    doc.update(created=when.isoformat(), date=when.date().isoformat())
    return doc


def truth() -> dict:
    """The simulated rig's true constants and its converter's range (the oracle's reference)."""
    from labrig import config

    cfg = config.load(RIG)
    return {"c_p": cfg.sim["true_c_p"], "c_s": list(cfg.sim["true_c_s"]),
            "range_v": cfg.signal_chain.adc_range,
            "n_gauges": cfg.n_gauges}


NUMERIC_PATHS = ([("result", k) for k in ("c_p", "c_p_se", "pot_e0_v")]
                 + [("result", k, i) for k in ("c_s", "c_s_se") for i in range(3)]
                 + [("result", k, i) for k in ("offsets_v", "offsets_se_v", "noise_v")
                    for i in range(4)]
                 + [("format",), ("angle", "hysteresis_rad"), ("angle", "nonlinearity_percent"),
                    ("strain", 0, "spec_diff_percent")])
STRUCT_PATHS = [("result",), ("result", "c_s"), ("result", "offsets_v"), ("result", "sources"),
                ("result", "sources", "c_p"), ("angle",), ("strain",), ("zero",), ("software",),
                ("method",),
                ("date",), ("created",), ("rig",), ("backend",), ("result", "noise_v"), ("angle",
                                                                                         "points")]
EXTREMES = (0, -0.0, 1, -1, 1e-300, -1e-300, 1e300, 1e308, -1e308, math.nan, math.inf, -math.inf,
            2**63, 10**30,
            "", "x", "nan", "1:30", "yes", True, False, None, [], {}, [1.0, 2.0])
FACTORS = (1e-6, 0.3, 0.5, 0.79, 0.9, 1.1, 1.26, 2.0, 3.0, 100.0, -1.0)
BACKENDS = ("sim", "emulator", "serial", "can", "can-emulator", "usb", "", "SIM", None)
RIGS = (RIG, "solar-panel", "", "steel-beam ", "/etc/passwd", "STEEL-BEAM", None)


@st.composite
def mutation(draw):
    kind = draw(st.sampled_from(("set", "set", "scale", "scale", "drop", "swap", "backend", "rig",
                                 "dates",
                                 "dates", "device", "duplicate", "bomb", "nest", "bigint",
                                 "truncate", "flip")))
    if kind == "set":
        return ("set", draw(st.sampled_from(NUMERIC_PATHS)), draw(st.sampled_from(EXTREMES)))
    if kind == "scale":
        return ("scale", draw(st.sampled_from(NUMERIC_PATHS)), draw(st.sampled_from(FACTORS)))
    if kind == "drop":
        return ("drop", draw(st.sampled_from(NUMERIC_PATHS + STRUCT_PATHS)))
    if kind == "swap":
        return ("swap", draw(st.sampled_from(NUMERIC_PATHS + STRUCT_PATHS)),
                draw(st.sampled_from(("str", "list", "map", "null", "bool"))))
    if kind == "backend":
        return ("backend", draw(st.sampled_from(BACKENDS)))
    if kind == "rig":
        return ("rig", draw(st.sampled_from(RIGS)))
    if kind == "dates":
        return ("dates", draw(st.sampled_from((-400, -31, -29, -1, -0.01, 0.1, 2, 400))),
                draw(st.sampled_from(
            (0, 0, 1, -1, 365))))
    if kind == "device":
        return ("device", draw(st.sampled_from((
            None, {"name": "labrig emulator", "rig": RIG, "emulated": True, "protocol": 2},
            {"name": "µC", "rig": RIG, "emulated": False}, {"name": "x", "rig": "solar-panel",
                                                            "emulated": True},
            {"name": "x", "rig": RIG, "emulated": "yes"}, {"rig": RIG}, "hardware"))))
    if kind == "duplicate":
        return ("duplicate", draw(st.integers(0, 400)), draw(st.booleans()))
    if kind == "bomb":
        return ("bomb", draw(st.sampled_from((6, 9))))
    if kind == "nest":
        return ("nest", draw(st.sampled_from((40, 200, 5000, 50_000))))
    if kind == "bigint":
        return ("bigint", draw(st.sampled_from((40, 400, 4301, 20_000))))
    if kind == "truncate":
        return ("truncate", draw(st.integers(0, 1 << 16)))
    return ("flip", draw(st.lists(st.tuples(st.integers(0, 1 << 16), st.integers(1, 255)),
                                  min_size=1, max_size=4)))


def mutations():
    return st.lists(mutation(), min_size=1, max_size=3)


_TEXT_KINDS = ("duplicate", "bomb", "nest", "bigint", "truncate", "flip")


def _walk(doc: Any, path: tuple) -> tuple[Any, Any] | None:
    """(container, key) of ``path`` in ``doc``, or None if the path is not there."""
    node = doc
    for key in path[:-1]:
        try:
            node = node[key]
        except (KeyError, IndexError, TypeError):
            return None
    last = path[-1]
    if isinstance(node, dict) and last in node:
        return node, last
    if isinstance(node, list) and isinstance(last, int) and last < len(node):
        return node, last
    return None


def _swap(value: Any, kind: str) -> Any:
    return {"str": str(value), "list": [value], "map": {"v": value}, "null": None,
            "bool": True}[kind]


def apply(muts: list[tuple], base: dict) -> tuple[str, dict | None, set[str]]:
    """The mutated file's text, its document as this harness built it (None once the text itself
    was cut or flipped), and the text-level flags that make it unusable ("duplicate", "bomb",
    ...)."""
    doc = copy.deepcopy(base)
    for m in (m for m in muts if m[0] not in _TEXT_KINDS):
        kind = m[0]
        if kind in ("set", "scale", "drop", "swap"):
            at = _walk(doc, m[1])
            if at is None:
                continue
            node, key = at
            if kind == "set":
                node[key] = m[2]
            elif kind == "scale":
                v = node[key]
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    node[key] = v * m[2]
            elif kind == "drop":
                del node[key]
            else:
                node[key] = _swap(node[key], m[2])
        elif kind in ("backend", "rig", "device"):
            if m[1] is None:
                doc.pop(kind, None)
            else:
                doc[kind] = copy.deepcopy(m[1])
        elif kind == "dates":
            now = dt.datetime.now(dt.timezone.utc).replace(microsecond=0)
            created = now + dt.timedelta(days=m[1])
            doc["created"] = created.isoformat()
            doc["date"] = (created.date() + dt.timedelta(days=m[2])).isoformat()
    text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=110)
    flags: set[str] = set()
    for m in (m for m in muts if m[0] in _TEXT_KINDS):
        text, flag = _text_mutation(text, m)
        flags |= flag
    cut = any(m[0] in ("truncate", "flip") for m in muts)
    return text, (None if cut else doc), flags


def _text_mutation(text: str, m: tuple) -> tuple[str, set[str]]:
    kind = m[0]
    lines = text.splitlines()
    if kind == "duplicate":
        keyed = _whole_key_lines(lines)
        if not keyed:
            return text, set()
        i = keyed[m[1] % len(keyed)]
        line = lines[i]
        copy_line = line if m[2] else line.split(":")[0] + ": 17.0"
        lines.insert(i + 1, copy_line)
        return "\n".join(lines) + "\n", {"duplicate"}
    if kind == "bomb":
        tree = ["a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
        tree += [f"  a{k}: &a{k} [" + ", ".join([f"*a{k - 1}"] * 10) + "]" for k in range(1, m[1])]
        tree[0] = "  " + tree[0]
        return _replace_section(text, "software", "software:\n" + "\n".join(tree)), {"bomb"}
    if kind == "nest":
        return _replace_section(text, "software",
                                "software: {deep: " + "[" * m[1] + "]" * m[1] + "}"), {"nest"}
    if kind == "bigint":
        out = [f"  c_p: {'1' * m[1]}" if ln.startswith("  c_p:") else ln for ln in lines]
        return "\n".join(out) + "\n", {"bigint"}
    data = bytearray(text.encode("utf-8"))
    if kind == "truncate":
        return data[: m[1] % (len(data) + 1)].decode("utf-8", "replace"), set()
    for offset, xor in m[1]:
        if data:
            data[offset % len(data)] ^= xor
    return data.decode("utf-8", "replace"), set()


def _whole_key_lines(lines: list[str]) -> list[int]:
    """Indices of the lines that are one whole ``key: value`` entry of a block mapping (not inside
    a flow collection or string that spans lines, not a list item, not a section header)."""
    out, depth = [], 0
    for i, ln in enumerate(lines):
        opens = ln.count("[") + ln.count("{") - ln.count("]") - ln.count("}")
        whole = (depth == 0 and opens == 0 and ": " in ln and not ln.lstrip().startswith("-")
                 and not ln.rstrip().endswith((":", "\\")) and ln.count('"') % 2 == 0
                 and ln.count("'") % 2 == 0)
        if whole and (i + 1 == len(lines) or len(lines[i + 1]) - len(lines[i + 1].lstrip())
                      <= len(ln) - len(ln.lstrip()) or lines[i + 1].lstrip().startswith("- ")):
            out.append(i)
        depth = max(0, depth + opens)
    return out


def _replace_section(text: str, key: str, block: str) -> str:
    """``text`` with the top-level section ``key`` (its line and the indented lines under it)
    replaced."""
    out, skipping, done = [], False, False
    for ln in text.splitlines():
        if ln.startswith(f"{key}:"):
            out.append(block)
            skipping, done = True, True
            continue
        if skipping and (ln.startswith(" ") or ln.startswith("-")):
            continue
        skipping = False
        out.append(ln)
    if not done:
        out.append(block)
    return "\n".join(out) + "\n"


# ---- the oracle --------------------------------------------------------------------------------

def _real(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def must_refuse(doc: dict | None, flags: set[str], t: dict, now: dt.datetime) -> str | None:
    """Why a file must be refused by both commands (None: it may be valid), judged independently."""
    if flags:
        return sorted(flags)[0]
    if doc is None:
        return None
    if not isinstance(doc, dict):
        return "not a mapping"
    if doc.get("rig") != RIG:
        return "another rig"
    if doc.get("backend") not in ("sim", "emulator", "serial", "can", "can-emulator"):
        return "no known backend"
    if doc.get("format") != 1 or isinstance(doc.get("format"), bool):
        return "format"
    try:
        created = dt.datetime.fromisoformat(str(doc.get("created")))
        day = dt.date.fromisoformat(str(doc.get("date")))
    except ValueError:
        return "dates unreadable"
    created = created if created.tzinfo else created.replace(tzinfo=dt.timezone.utc)
    if created > now + dt.timedelta(days=1):
        return "created in the future"
    if created.date() != day:
        return "date is not created's day"
    dev = doc.get("device")
    if dev is not None and (not isinstance(dev, dict) or dev.get("rig") != RIG):
        return "device of another rig"
    r = doc.get("result")
    if not isinstance(r, dict):
        return "no result"
    c_p, c_s, offs = r.get("c_p"), r.get("c_s"), r.get("offsets_v")
    if not _real(c_p) or not t["c_p"] / 2 <= c_p <= 2 * t["c_p"]:
        return "c_p"
    if not (isinstance(c_s, list) and len(c_s) == t["n_gauges"] and all(_real(c) for c in c_s)
            and all(tc / 2 <= c <= 2 * tc for c, tc in zip(c_s, t["c_s"]))):
        return "c_s"
    if not (isinstance(offs, list) and len(offs) == 1 + t["n_gauges"]
            and all(_real(o) for o in offs)
            and all(abs(o) <= t["range_v"] / 2 for o in offs)):
        return "offsets"
    if "pot_e0_v" in r and not (_real(r["pot_e0_v"]) and abs(r["pot_e0_v"]) <= t["range_v"] / 2):
        return "pot_e0_v"
    for key in ("c_p_se",):
        if key in r and not (_real(r[key]) and r[key] >= 0):
            return key
    for key in ("c_s_se", "offsets_se_v", "noise_v"):
        if key in r and not (isinstance(r[key], list) and all(_real(v) and v >= 0 for v in r[key])):
            return key
    return None


def must_not_arm(doc: dict | None, flags: set[str], t: dict, now: dt.datetime,
                 max_age_days: float) -> str | None:
    """Why the simulated slew must refuse the file (None: it may arm with it)."""
    why = must_refuse(doc, flags, t, now)
    if why is not None or doc is None:
        return why
    if doc["backend"] not in ("sim", "emulator"):
        return "made on hardware"
    created = dt.datetime.fromisoformat(doc["created"])
    created = created if created.tzinfo else created.replace(tzinfo=dt.timezone.utc)
    if (now - created).total_seconds() > (max_age_days + 1) * 86400:
        return "stale"
    return None


def _sane(shown: dict, t: dict, now: dt.datetime, muts: list) -> None:
    """What a calibration that was shown (or used) must be, read from ``--show --json``."""
    assert shown["rig"] == RIG, muts
    assert len(shown["c_s"]) == t["n_gauges"] and len(shown["offsets_v"]) == 1 + t["n_gauges"], muts
    assert _real(shown["c_p"]) and t["c_p"] / 2 <= shown["c_p"] <= 2 * t["c_p"], (muts,
                                                                                  shown["c_p"])
    assert all(_real(c) and tc / 2 <= c <= 2 * tc
               for c, tc in zip(shown["c_s"], t["c_s"])), (muts, shown["c_s"])
    e0 = shown.get("pot_e0_v")
    volts = [*shown["offsets_v"]] + ([e0] if e0 is not None else [])
    assert all(_real(v) and abs(v) <= t["range_v"] / 2 for v in volts), (muts, volts)
    created = dt.datetime.fromisoformat(shown["created"])
    created = created if created.tzinfo else created.replace(tzinfo=dt.timezone.utc)
    assert created <= now + dt.timedelta(days=1), muts
    assert created.date().isoformat() == shown["date"], muts


# ---- the promise -------------------------------------------------------------------------------

def _call(argv: list[str]) -> tuple[int, str, str, float]:
    from labrig.cli import main

    out, err = io.StringIO(), io.StringIO()
    t0 = time.monotonic()
    with hang_guard(), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue(), time.monotonic() - t0


def _one_line(code: int, out: str, err: str, what: str) -> None:
    assert code == 2, (what, code, err[-2000:])
    assert out == "", (what, out[:500])
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), (what, err[-2000:])
    assert len(lines[0]) <= MAX_LINE and "Traceback" not in err, (what, len(lines[0]))


def check(muts: list[tuple], base: dict, t: dict, work: Path, stats: Counter | None = None) -> str:
    """Write the mutated file, run both commands, assert the promise; return the outcome
    ("shown+armed", "shown+refused", "refused+refused")."""
    from labrig import config
    from labrig.rig import Rig

    path = work / "cal.yaml"
    text, doc, flags = apply(muts, base)
    path.write_bytes(text.encode("utf-8", "surrogateescape"))
    now = dt.datetime.now(dt.timezone.utc)
    refuse = must_refuse(doc, flags, t, now)
    no_arm = must_not_arm(doc, flags, t, now, config.load(RIG).calibration.max_age_days)
    built = doc is not None      # else cut or flipped: what was used is judged from what was shown
    code, out, err, took = _call([*SHOW, "--file", str(path)])
    if stats is not None:
        stats["max_show_s"] = max(stats["max_show_s"], took)
    if code == 0:
        assert refuse is None, (muts, refuse, out[:300])
        shown = json.loads(out)
        _sane(shown, t, now, muts)
        if built:          # the constants shown are the file's
            assert shown["c_p"] == float(doc["result"]["c_p"]), muts
            assert shown["c_s"] == [float(c) for c in doc["result"]["c_s"]], muts
            assert shown["offsets_v"] == [float(o) for o in doc["result"]["offsets_v"]], muts
    else:
        _one_line(code, out, err, "show")
    enabled: list[int] = []
    real_enable = Rig.enable

    def enable(self):
        enabled.append(1)
        real_enable(self)

    Rig.enable = enable
    try:
        s_code, s_out, s_err, took = _call([*SLEW, "--calibration", str(path)])
    finally:
        Rig.enable = real_enable
    if stats is not None:
        stats["max_slew_s"] = max(stats["max_slew_s"], took)
    if s_code == 0:
        assert no_arm is None and refuse is None and code == 0, (muts, no_arm, refuse)
        summary = json.loads(s_out)
        assert summary["exit_status"] == "ok" and enabled == [1], summary["exit_status"]
        assert not any("nominal" in w for w in summary.get("warnings", [])), summary["warnings"]
        outcome = "shown+armed"
    else:
        _one_line(s_code, s_out, s_err, "slew")
        assert not enabled, muts                   # refused before the motor went live
        outcome = "shown+refused" if code == 0 else "refused+refused"
    _check_lookup(text, base, no_arm, work, muts)
    if stats is not None:
        stats[outcome] += 1
        if refuse or no_arm:
            stats[f"must refuse: {refuse or no_arm}"] += 1
    return outcome


def _check_lookup(text: str, base: dict, no_arm: str | None, work: Path, muts: list) -> None:
    """The lookup over a directory holding the mutated file (under a name that would win by name)
    and an older valid calibration: it always finds one, and never the mutated file when that must
    not arm."""
    from labrig import calibrations as cc
    from labrig import config

    d = work / "dir"
    d.mkdir(exist_ok=True)
    older = copy.deepcopy(base)
    when = dt.datetime.fromisoformat(base["created"]) - dt.timedelta(days=1)
    older.update(created=when.isoformat(), date=when.date().isoformat())
    (d / "older.yaml").write_text(yaml.safe_dump(older, sort_keys=False))
    (d / f"{RIG}-9999-12-31.yaml").write_bytes(text.encode("utf-8", "surrogateescape"))
    with hang_guard():
        got, note = cc.newest_valid(config.load(RIG), "sim", d)
    assert got is not None, (muts, note)
    if no_arm is not None:
        assert got["file"] == str(d / "older.yaml"), (muts, no_arm)
    if note is not None:
        assert "\n" not in note and len(note) <= MAX_LINE, (muts, note[:300])


def run(max_examples: int, work: Path) -> Counter:
    """The harness with a budget of ``max_examples`` (deterministic: derandomized, no database);
    the counts per outcome, of the reasons the oracle gave for a refusal, and the longest call."""
    from hypothesis import HealthCheck, given, settings

    base, t = make_base(), truth()
    stats: Counter = Counter(max_show_s=0.0, max_slew_s=0.0)
    work.mkdir(parents=True, exist_ok=True)

    @settings(max_examples=max_examples, derandomize=True, database=None, deadline=None,
              suppress_health_check=list(HealthCheck))
    @given(muts=mutations())
    def harness(muts):
        check(muts, base, t, work, stats)

    harness()
    stats["examples"] = sum(stats[k] for k in ("shown+armed", "shown+refused", "refused+refused"))
    return stats


# For a driver of several files' harnesses (benchmarks/fuzz.py): ``HARNESS`` is (strategies, check),
# the check making its base calibration and work directory once, on first use.
_state: dict = {}


def check_example(muts: list[tuple]) -> str:
    """:func:`check` of one example against a base made once per process; the outcome."""
    if not _state:
        import tempfile

        _state.update(base=make_base(), truth=truth(),
                      work=Path(tempfile.mkdtemp(prefix="labrig-calfuzz-")))
    return check(muts, _state["base"], _state["truth"], _state["work"])


HARNESS = ({"muts": mutations()}, check_example)
