"""The fuzz harnesses of recordings and of the wire, with a large example budget, counting outcomes.

    python benchmarks/fuzz_records.py [--examples N] [--seed S] [--harness NAME ...] [--json]

Harnesses (the strategies and promises live in tests/fuzz_recordings.py and
tests/drivers/fuzz_wire.py; the test suite runs each with a small deterministic budget):

    recordings       labrig.record.load of a mutated run directory: a valid run or one
                     RecordingError
    view             labrig view --save of a mutated slew recording: exit 0, or 2 with one line
    frames           FrameParser on arbitrary bytes in any chunking
    frames_garbage   FrameParser on wire-like garbage (sync runs, cut and corrupted frames)
    frames_embedded  a valid frame inside garbage is found
    serial           SerialDAQ against a pty device sending garbage: LinkProtocol/ReadTimeout/
                     Disconnected, 0 V the last command

``HARNESSES`` maps each name to ``(strategies, check)``; benchmarks/fuzz.py runs them (this file's
main runs only these, through it). A broken promise is the example and error printed, and a
non-zero exit.
"""

from __future__ import annotations

import atexit
import io
import shutil
import sys
import tempfile
from pathlib import Path

from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tests" / "drivers")]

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
            assert main(["slew", "--rig", "steel-beam", "--virtual", "--duration", "0.2",
                         "--record", str(root), "--json"]) == 0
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
    "frames_embedded": ({"before": fw.garbage(), "frame_bytes": fw.valid_frames(),
                         "after": fw.garbage(), "cut_at": fw.cuts}, fw.check_embedded),
    "serial": ({"garbage_": fw.garbage(max_parts=6), "when": fw.when_,
                "valid_before": fw.valid_before_},
               lambda **kw: fw.check_serial(kw["garbage_"], kw["when"], kw["valid_before"])),
}


def main(argv=None) -> int:
    """These harnesses alone, through benchmarks/fuzz.py (one runner for every file's harnesses)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import fuzz  # here: fuzz imports this module for its HARNESSES

    argv = list(sys.argv[1:] if argv is None else argv)
    if "--harness" not in argv:
        for name in HARNESSES:
            argv += ["--harness", name]
    return fuzz.main(argv)


if __name__ == "__main__":
    sys.exit(main())
