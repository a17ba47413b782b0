"""drivers/_sample.c's ``from_packed`` (Sample.from_packed's clean case, compiled) against the
Python ``from_packed`` it is the twin of, in the same process: on the clean case the same Sample
field for field and bit for bit (the very objects handed in stored in the same instance dict, in
the same order; ai a read-only float64 view of the caller's bytes; the same DeviceStatus member and
the same status cache after); off it the Python path's own result or exception, message and all.
And which path a process uses: the compiled one when it is built (checked at import), the Python
one with ``LABRIG_DRIVERS_KERNEL=python`` or without the extension.
"""

from __future__ import annotations

import dataclasses
import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from twin_helpers import compiled, outcome

import drivers.sample as ds
from drivers.sample import _STATUS, _STATUS_MAX, DeviceStatus, Sample, python_from_packed

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def kernel():
    """drivers._sample, set up as drivers.sample sets it up (also under the environment switch,
    which only keeps drivers.sample from installing it)."""
    k = compiled("drivers._sample")
    k.setup(Sample, python_from_packed, _STATUS, ds._status, np.frombuffer)
    return k


def _same(got, want):
    """Two outcomes: the same exception and message, or Samples equal field for field and bit
    for bit (the same types; for floats the same bits, signed zero and NaN included)."""
    assert got[0] == want[0]
    if got[0] != "ok":
        assert got == want
        return
    a, b = got[1], want[1]
    assert type(a) is type(b)
    da, db = a.__dict__, b.__dict__
    assert list(da) == list(db)
    for k in da:
        x, y = da[k], db[k]
        assert type(x) is type(y), k
        if isinstance(x, np.ndarray):
            assert x.tobytes() == y.tobytes() and x.dtype == y.dtype and x.shape == y.shape
            assert x.flags.writeable == y.flags.writeable
        elif isinstance(x, float):
            assert x.hex() == y.hex() if math.isfinite(x) else repr(x) == repr(y), k
        else:
            assert x == y, k


def _both(kernel, *args, **kw):
    """The compiled and the Python outcome of one call, each from the same status cache (a word
    first met is first met by both), and the cache after each."""
    before = dict(_STATUS)
    want = outcome(python_from_packed, *args, **kw)
    after_python = list(_STATUS.items())
    _STATUS.clear()
    _STATUS.update(before)
    got = outcome(kernel.from_packed, *args, **kw)
    assert list(_STATUS.items()) == after_python
    return got, want


def _raw(volts) -> bytes:
    return struct.pack(f"={len(volts)}d", *volts)


def _clean_cases(seed: int, n_cases: int):
    """(cls, t, seq, raw, di, status) of the clean case: 1 to 64 volts of every kind of double
    (signed zeros, denormals, the largest, NaN and inf too: the caller's guarantee, not checked),
    t of any finite double, seq/di/status of 0 to beyond 64 bits, status words cached and new."""
    rng = np.random.default_rng(seed)
    specials = [0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1.7976931348623157e308,
                -1.7976931348623157e308, math.nan, math.inf, -math.inf, 1.0, -1.0]
    for _ in range(n_cases):
        n = int(rng.integers(1, 65))
        volts = rng.standard_normal(n) * 10.0 ** rng.uniform(-6, 3, n)
        for k in rng.integers(0, n, int(rng.integers(0, 3))):
            volts[k] = specials[int(rng.integers(len(specials)))]
        kind = int(rng.integers(4))
        t = [float(rng.uniform(0, 1e4)), 0.0, -0.0, float(-rng.uniform(0, 1e-3))][kind]
        big = int(rng.integers(0, 2**62)) * 2**int(rng.integers(0, 40))
        seq = [int(rng.integers(0, 10**6)), 0, big, 2**63][kind]
        di = [int(rng.integers(0, 2**16)), 0, big, 1][int(rng.integers(4))]
        status = [0, 3, 0x204, int(rng.integers(0x100, 0x400)), 2**64 + int(rng.integers(9))][
            int(rng.integers(5))]
        yield (Sample, t, seq, _raw(volts.tolist()), di, status)


def test_the_clean_case_is_the_python_paths_sample_field_for_field(kernel):
    for args in _clean_cases(18, 3000):
        got, want = _both(kernel, *args)
        _same(got, want)
        s = got[1]
        d = s.__dict__
        # the objects handed in, stored as they came; a read-only view of the caller's bytes
        assert d["t"] is args[1] and d["seq"] is args[2] and d["di"] is args[4]
        assert d["ai"].base is args[3] and not d["ai"].flags.writeable
        assert d["status"] is want[1].status and type(d["status"]) is DeviceStatus


def test_defaulted_di_and_status_are_the_python_paths_zero(kernel):
    raw = _raw([0.5, -0.25])
    for args in ((Sample, 1.0, 3, raw), (Sample, 1.0, 3, raw, 7)):
        got, want = _both(kernel, *args)
        _same(got, want)
        assert got[1].__dict__["status"] is DeviceStatus.OK
    assert kernel.from_packed(Sample, 1.0, 3, raw).di is python_from_packed(Sample, 1.0, 3, raw).di


def test_a_status_word_beyond_the_full_cache_is_built_and_not_kept(kernel):
    saved = dict(_STATUS)
    try:
        k = 0
        while len(_STATUS) < _STATUS_MAX:
            _STATUS[2**70 + k] = DeviceStatus(0x100)   # filler the device never sends
            k += 1
        word = 2**80 + 5
        got, want = _both(kernel, Sample, 1.0, 0, _raw([1.0]), 0, word)
        _same(got, want)
        assert word not in _STATUS and int(got[1].status) == word
    finally:
        _STATUS.clear()
        _STATUS.update(saved)


class Plain(Sample):
    """Not exactly a Sample: built by its own constructor."""


@dataclasses.dataclass(frozen=True)
class Tagged(Sample):
    tag: str = "x"


class Fl(float):
    pass


class In(int):
    pass


class By(bytes):
    pass


_GOOD = _raw([0.5, 0.25])

# Off the clean case: each argument of the wrong type or value, one at a time, and the call's own
# form (keywords, too few or too many arguments).
_OFF = [
    (Plain, 1.0, 0, _GOOD, 0, 0),
    (Tagged, 1.0, 0, _GOOD, 0, 0),
    (object, 1.0, 0, _GOOD, 0, 0),
    (Sample, math.nan, 0, _GOOD, 0, 0),
    (Sample, math.inf, 0, _GOOD, 0, 0),
    (Sample, -math.inf, 0, _GOOD, 0, 0),
    (Sample, np.float64(1.0), 0, _GOOD, 0, 0),
    (Sample, 1, 0, _GOOD, 0, 0),
    (Sample, True, 0, _GOOD, 0, 0),
    (Sample, Fl(1.0), 0, _GOOD, 0, 0),
    (Sample, "1.0", 0, _GOOD, 0, 0),
    (Sample, None, 0, _GOOD, 0, 0),
    (Sample, 1.0, -1, _GOOD, 0, 0),
    (Sample, 1.0, -(2**70), _GOOD, 0, 0),
    (Sample, 1.0, True, _GOOD, 0, 0),
    (Sample, 1.0, np.int64(3), _GOOD, 0, 0),
    (Sample, 1.0, In(3), _GOOD, 0, 0),
    (Sample, 1.0, 3.0, _GOOD, 0, 0),
    (Sample, 1.0, 0, _GOOD, -1, 0),
    (Sample, 1.0, 0, _GOOD, -(2**64), 0),
    (Sample, 1.0, 0, _GOOD, False, 0),
    (Sample, 1.0, 0, _GOOD, np.uint8(3), 0),
    (Sample, 1.0, 0, _GOOD, 0, -1),
    (Sample, 1.0, 0, _GOOD, 0, -(2**70)),
    (Sample, 1.0, 0, _GOOD, 0, DeviceStatus.AMP_FAULT),
    (Sample, 1.0, 0, _GOOD, 0, np.uint16(2)),
    (Sample, 1.0, 0, _GOOD, 0, True),
    (Sample, 1.0, 0, b"", 0, 0),
    (Sample, 1.0, 0, b"\x00" * 7, 0, 0),
    (Sample, 1.0, 0, b"\x00" * 9, 0, 0),
    (Sample, 1.0, 0, b"\x00" * 516, 0, 0),
    (Sample, 1.0, 0, _raw([1.0] * 65), 0, 0),
    (Sample, 1.0, 0, _raw([math.nan] * 65), 0, 0),
    (Sample, 1.0, 0, bytearray(_GOOD), 0, 0),
    (Sample, 1.0, 0, bytearray(_raw([math.nan])), 0, 0),
    (Sample, 1.0, 0, memoryview(_GOOD), 0, 0),
    (Sample, 1.0, 0, By(_GOOD), 0, 0),
    (Sample, 1.0, 0, np.frombuffer(_GOOD), 0, 0),
    (Sample, 1.0, 0, "abcdefgh", 0, 0),
    (Sample, 1.0, 0, None, 0, 0),
    (Sample, 1.0, 0, [0.5, 0.25], 0, 0),
    (Sample, 1.0, 0),
    (Sample,),
    (Sample, 1.0, 0, _GOOD, 0, 0, 0),
]


@pytest.mark.parametrize("args", _OFF, ids=range(len(_OFF)))
def test_off_the_clean_case_it_is_the_python_path(kernel, args):
    _same(*_both(kernel, *args))


def test_the_clean_case_at_its_bounds(kernel):
    for n in (1, 63, 64):
        _same(*_both(kernel, Sample, 1.0, 0, _raw([float(k) for k in range(n)]), 0, 0))
    got, _ = _both(kernel, Sample, 1.0, 0, _raw([0.0] * 64), 0, 0)
    assert got[0] == "ok" and got[1].ai.shape == (64,)


def test_keywords_go_to_the_python_path(kernel):
    for kw in ({"t": 1.0, "seq": 0, "raw": _GOOD}, {"t": 1.0, "seq": 0, "raw": _GOOD, "di": 2},
               {"t": 1.0, "seq": 0, "raw": _GOOD, "status": -1}, {"bogus": 1}):
        _same(*_both(kernel, Sample, **kw))
    _same(*_both(kernel, Sample, 1.0, 0, _GOOD, status=3))
    _same(*_both(kernel, Sample, 1.0, 0, _GOOD, 0, seq=3))


def test_it_keeps_no_reference_it_should_not(kernel):
    """Every object handed in is held by the Sample and released with it (no leak, no early
    release): reference counts are back where they were once the Samples are gone."""
    t, seq, raw, di = 1.25, 10**20, _raw([0.5, 0.25, 1.0]), 2**40
    status = 0x204
    kernel.from_packed(Sample, t, seq, raw, di, status)           # the status word cached
    counts = [sys.getrefcount(x) for x in (t, seq, raw, di, Sample)]
    held = sys.getrefcount(raw)
    samples = [kernel.from_packed(Sample, t, seq, raw, di, status) for _ in range(1000)]
    assert sys.getrefcount(raw) == held + 1000                   # each view holds raw
    assert all(s.ai.tolist() == [0.5, 0.25, 1.0] for s in samples)
    del samples
    assert [sys.getrefcount(x) for x in (t, seq, raw, di, Sample)] == counts
    off = [kernel.from_packed(Sample, t, seq, bytearray(raw), di, status) for _ in range(100)]
    del off
    assert [sys.getrefcount(x) for x in (t, seq, raw, di, Sample)] == counts


# ---- which path runs ---------------------------------------------------------------------------

def _run(code: str, env: dict[str, str]) -> str:
    full = {k: v for k, v in os.environ.items() if k != ds.KERNEL_ENV}
    full.update(env)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=full, cwd=ROOT, timeout=120)
    return done.stdout + done.stderr


_WHICH = ("import drivers.sample as ds\n"
          "from drivers.sample import Sample\n"
          "print(ds.kernel_status())\n"
          "print(Sample.from_packed.__func__ is ds.python_from_packed)\n"
          "print(ds.compiled() is None)\n")


def test_the_process_uses_the_compiled_path_when_built(kernel):
    out = _run(_WHICH, {}).splitlines()
    assert out[0].startswith("compiled (_sample") and out[1:] == ["False", "False"]
    if ds.compiled() is not None:        # this process too (not under the switch)
        assert Sample.from_packed.__func__ is kernel.from_packed


def test_the_switch_forces_the_python_path():
    out = _run(_WHICH, {ds.KERNEL_ENV: " Python "}).splitlines()
    assert out == [f"python (the reference path: {ds.KERNEL_ENV}=python)", "True", "True"]


def test_without_the_extension_everything_is_the_python_path():
    code = "import sys\nsys.modules['drivers._sample'] = None\n" + _WHICH
    out = _run(code, {}).splitlines()
    assert out[0].startswith("python (drivers._sample is not built:") and out[1:] == ["True",
                                                                                      "True"]


def test_the_import_check_refuses_a_twin_that_differs(kernel):
    """drivers.sample's check at import against twins that are wrong in one respect each."""
    def seq_plus_one(cls, t, seq, raw, di=0, status=0):
        return python_from_packed(cls, t, seq + 1, raw, di, status)

    def writable(cls, t, seq, raw, di=0, status=0):
        return Sample(t, seq, np.frombuffer(raw).copy(), di, status)   # a copy, not the view

    def no_fallback(cls, t, seq, raw, di=0, status=0):
        s = Sample.__new__(Sample)
        s.__dict__.update(t=t, seq=seq, ai=np.frombuffer(bytes(raw)), di=di,
                          status=DeviceStatus(status))
        return s

    class Fake:
        def __init__(self, fn):
            self.from_packed = fn

    assert ds._kernel_check(kernel) is None
    assert ds._kernel_check(Fake(python_from_packed)) is None
    for fn in (seq_plus_one, writable, no_fallback):
        assert ds._kernel_check(Fake(fn)) is not None, fn.__name__
