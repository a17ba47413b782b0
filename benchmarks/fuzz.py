"""The fuzz harnesses with a large example budget, counting outcomes per harness.

    python -P benchmarks/fuzz.py [--examples N] [--seed S] [--harness NAME ...] [--json]

The test suite runs each harness with a small deterministic budget; this runs the same strategies
and promises with many more examples and prints how many ended in each outcome. ``HARNESSES`` maps a
name to ``(strategies, check)``: hypothesis strategies for the keyword arguments of ``check``, which
asserts the promise and returns the example's outcome (a short label). Harnesses of other files are
merged in when those files are there (tests/fuzz_calibration.py's ``HARNESS``;
benchmarks/fuzz_records.py's recordings, view, frames, serial); add a file's harnesses to
``HARNESSES`` the same way.

    rigfiles     labrig design and a 0.2-s virtual labrig slew of a mutated rig file
                 (tests/fuzz_rigfiles.py): exit 0 with a valid result (the slew also 3, an
                 interlock stop) or one line and exit 2
    calibration  labrig calibrate --show and a virtual slew of a mutated calibration file
                 (tests/fuzz_calibration.py)
    calibration  labrig calibrate --show --file and a 0.2-s virtual labrig slew --calibration of
                 a mutated calibration file (tests/fuzz_calibration.py): exit 0 with a valid
                 result or one line and exit 2, and a file that should not be used never arms;
                 the lookup never chooses it

A broken promise ends its harness with the example and the error, and the exit status is 1.
"""

from __future__ import annotations

import argparse
import atexit
import collections
import json
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tests" / "drivers"), str(ROOT / "benchmarks")]

from hypothesis import HealthCheck, Phase, given, seed, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import fuzz_calibration as fc  # noqa: E402
import fuzz_rigfiles as fr  # noqa: E402

_WORK = Path(tempfile.mkdtemp(prefix="labrig-fuzz-"))
atexit.register(shutil.rmtree, _WORK, ignore_errors=True)
# A mutated file that escaped every bound could ask for gigabytes: this process stops at 4 GiB of
# address space (a MemoryError, which the harness reports as the broken promise it is).
MEMORY_BYTES = 4 << 30


def _rigfile(rig, muts):
    return fr.check(rig, muts, _WORK)


HARNESSES: dict = {
    "rigfiles": ({"rig": st.sampled_from(fr.RIGS), "muts": fr.mutations()}, _rigfile),
    "calibration": fc.HARNESS,
}
try:        # the calibration files' harness (tests/fuzz_calibration.py), where that file is
    import fuzz_calibration  # noqa: E402

    HARNESSES["calibration"] = fuzz_calibration.HARNESS
except ImportError:     # pragma: no cover - a checkout without it
    pass
try:        # the recordings' and the wire's harnesses, where that file is
    import fuzz_records  # noqa: E402

    HARNESSES.update(fuzz_records.HARNESSES)
except ImportError:     # pragma: no cover - a checkout without them
    pass


def run(name: str, examples: int, seed_: int) -> dict:
    """Run one harness; the counts are of generated examples (no shrinking, so that every example
    counted is one the strategy drew). A violated promise ends the harness: its example and error
    are in ``failure`` (the test suite's harness shrinks it)."""
    strategies, check = HARNESSES[name]
    counts: collections.Counter = collections.Counter()
    failing: list = []

    @seed(seed_)
    @settings(max_examples=examples, database=None, deadline=None, derandomize=False,
              report_multiple_bugs=False, phases=[Phase.explicit, Phase.generate],
              suppress_health_check=list(HealthCheck))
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
        failure = {"example": {k: repr(v)[:600] for k, v in kw.items()},
                   "error": f"{type(exc).__name__}: {str(exc)[:600]}" if exc is not None else "?"}
    return {"harness": name, "examples": sum(counts.values()),
            "seconds": round(time.perf_counter() - t0, 1),
            "outcomes": dict(sorted(counts.items())), "failure": failure}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--examples", type=int, default=2000,
                    help="examples per harness (default 2000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--harness", action="append", choices=sorted(HARNESSES),
                    help="only these (repeatable)")
    ap.add_argument("--json", action="store_true", help="one JSON object per harness")
    args = ap.parse_args(argv)
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    if hard == resource.RLIM_INFINITY or hard > MEMORY_BYTES:
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY_BYTES, hard))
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
