"""The fuzz harnesses of recordings and of the wire, with a large example budget, counting outcomes.

    python benchmarks/fuzz_records.py [--examples N] [--seed S] [--harness NAME ...] [--json]

Harnesses (the strategies and promises live in tests/fuzz_recordings.py and
tests/drivers/fuzz_wire.py; the test suite runs each with a small deterministic budget):

    recordings       labrig.record.load of a mutated run directory: a valid run or one RecordingError
    view             labrig view --save of a mutated slew recording: exit 0, or 2 with one line
    frames           FrameParser on arbitrary bytes in any chunking
    frames_garbage   FrameParser on wire-like garbage (sync runs, cut and corrupted frames)
    frames_embedded  a valid frame inside garbage is found
    serial           SerialDAQ against a pty device sending garbage: LinkProtocol/ReadTimeout/
                     Disconnected, 0 V the last command

A failure is hypothesis's (shrunk) counterexample and a non-zero exit. ``HARNESSES`` maps each
name to ``(strategies, check)`` for a driver that runs several files' harnesses.
"""

from __future__ import annotations

import argparse
import atexit
import collections
import io
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tests" / "drivers")]

from hypothesis import HealthCheck, Phase, given, seed, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import fuzz_recordings as fz  # noqa: E402
import fuzz_wire as fw  # noqa: E402

_WORK = Path(tempfile.mkdtemp(prefix="labrig-fuzz-records-"))
atexit.register(shutil.rmtree, _WORK, ignore_errors=True)


class _Capture:
    """What check_view reads of capsys: stderr since the last call (sys.stderr is swapped)."""

    def __init__(self) -> None:
        self.buf = io.StringIO()

    def readouterr(self):
        text = self.buf.getvalue()
        self.buf.seek(0)
        self.buf.truncate()
        return type("Captured", (), {"out": "", "err": text})()


_state: dict = {}


def _bases():
    if "bases" not in _state:
        _state["bases"] = fz.make_bases(_WORK / "bases")
    return _state["bases"]


def _slew_run():
    if "slew" not in _state:
        from labrig.cli import main

        root = _WORK / "slew"
        old = sys.stdout
        sys.stdout = io.StringIO()
        try:
            assert main(["slew", "--rig", "steel-beam", "--virtual", "--duration", "0.2", "--record", str(root),
                         "--json"]) == 0
        finally:
            sys.stdout = old
        _state["slew"] = next(p for p in root.iterdir() if p.is_dir())
    return _state["slew"]


def _view(mutation):
    cap = _Capture()
    old = sys.stderr
    sys.stderr = cap.buf
    try:
        code = fz.check_view(mutation, _slew_run(), _WORK / "view-run", cap)
    finally:
        sys.stderr = old
    return f"exit {code}"


def _load(mutation, base):
    return f"{mutation[0]}: {fz.check_load(mutation, base, _bases(), _WORK / 'run')}"


HARNESSES = {
    "recordings": ({"mutation": fz.mutations(), "base": fz.bases}, _load),
    "view": ({"mutation": fz.mutations()}, _view),
    "frames": ({"data": st.binary(max_size=600), "cut_at": fw.cuts}, fw.check_parser),
    "frames_garbage": ({"data": fw.garbage(), "cut_at": fw.cuts}, fw.check_parser),
    "frames_embedded": ({"before": fw.garbage(), "frame_bytes": fw.valid_frames(), "after": fw.garbage(),
                         "cut_at": fw.cuts}, fw.check_embedded),
    "serial": ({"garbage_": fw.garbage(max_parts=6), "when": fw.when_, "valid_before": fw.valid_before_},
               lambda **kw: fw.check_serial(kw["garbage_"], kw["when"], kw["valid_before"])),
}


def run(name: str, examples: int, seed_: int) -> dict:
    """Run one harness; the counts are of generated examples (no shrinking, so that every example
    counted is one the strategy drew). A violated promise ends the harness: its example and error
    are in ``failure`` (rerun the test suite's harness for a shrunk one)."""
    strategies, check = HARNESSES[name]
    counts: collections.Counter = collections.Counter()
    failing: list = []

    @seed(seed_)
    @settings(max_examples=examples, database=None, deadline=None, derandomize=False, report_multiple_bugs=False,
              phases=[Phase.explicit, Phase.generate], suppress_health_check=list(HealthCheck))
    @given(**strategies)
    def harness(**kw):
        try:
            counts[check(**kw)] += 1
        except BaseException as exc:
            failing[:] = [kw, exc]
            raise

    t0 = time.perf_counter()
    failure = None
    try:
        harness()
    except Exception:
        kw, exc = failing or ({}, None)
        failure = {"example": {k: repr(v)[:400] for k, v in kw.items()},
                   "error": f"{type(exc).__name__}: {str(exc)[:400]}" if exc is not None else "?"}
    return {"harness": name, "examples": sum(counts.values()), "seconds": round(time.perf_counter() - t0, 1),
            "outcomes": dict(sorted(counts.items())), "failure": failure}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--examples", type=int, default=2000, help="examples per harness (default 2000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--harness", action="append", choices=sorted(HARNESSES), help="only these (repeatable)")
    ap.add_argument("--json", action="store_true", help="one JSON object per harness")
    args = ap.parse_args(argv)
    failed = 0
    for name in args.harness or list(HARNESSES):
        res = run(name, args.examples, args.seed)
        failed += res["failure"] is not None
        if args.json:
            print(json.dumps(res), flush=True)
            continue
        print(f"{name:16s} {res['examples']:6d} examples in {res['seconds']:7.1f} s: "
              + ", ".join(f"{k} {v}" for k, v in res["outcomes"].items()), flush=True)
        if res["failure"] is not None:
            print(f"{'':16s} PROMISE BROKEN after those: {res['failure']['error']}\n{'':16s} by "
                  + ", ".join(f"{k}={v}" for k, v in res["failure"]["example"].items()), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
