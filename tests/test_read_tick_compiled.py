"""drivers/_sample.c's ``Converter`` (Rig.read_tick's conversion, compiled) against the generated
converter it is the twin of (``labrig.rig._converter``), in the same process: on seeded sensors
(quantized or not, any offsets, rail fractions, signs and channel orders) and seeded volts — the
rails and the code limits exactly and one double either side of each among them — the same
(θ, [strains]) bit for bit, or None, wherever the generated code gives it; for what it does not
read itself (not a 1-d float64 ndarray, too few volts) the generated code's own result or
exception. Then Rig.read_tick on both shipped rigs with either converter: the same readings, the
same faults. And which converter a process uses.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from twin_helpers import compiled, outcome

import drivers.sample as ds
import labrig.rig as lr
from drivers.chain import AnalogChannel
from drivers.daq import Sample
from drivers.sensors import PotBridge, StrainBridge
from labrig import config
from labrig.rig import _converter, _tick_converter, build_rig

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def kernel():
    k = compiled("drivers._sample")
    # the layout check labrig.rig makes before it uses the Converter (also under the switch)
    probes = [np.frombuffer(np.arange(5.0).tobytes()), np.arange(3.0), np.zeros(1)]
    assert k.layout(np.ndarray, np.dtype(np.float64), probes) is True
    return k


def _same(got, want) -> None:
    """The same exception and message, or None both, or (θ, [strains]) bit for bit."""
    assert got[0] == want[0]
    if got[0] != "ok":
        assert got == want
        return
    a, b = got[1], want[1]
    if b is None:
        assert a is None
        return
    assert type(a) is tuple and len(a) == 2 and type(a[0]) is float and type(a[1]) is list
    assert all(type(x) is float for x in a[1]) and len(a[1]) == len(b[1])
    assert [x.hex() for x in (a[0], *a[1])] == [x.hex() for x in (b[0], *b[1])]


def _sensors(rng):
    """A pot and 0–5 gauges on channels of any resolution, range, offset and order."""
    n = int(rng.integers(1, 7))
    n_ai = n + int(rng.integers(0, 3))
    order = rng.permutation(n_ai)[:n]
    chans = []
    for j in range(n):
        bits = [None, 8, 12, 16][int(rng.integers(4))]
        range_v = float(rng.uniform(1.0, 10.0))
        chans.append(AnalogChannel(name=f"ch{j}", range_v=range_v, bits=bits,
                                   gain=float(rng.uniform(1.0, 100.0)),
                                   offset_v=float(rng.uniform(-0.2, 0.2) * range_v),
                                   index=int(order[j])))
    sign = lambda: float(rng.choice([-1.0, 1.0]))  # noqa: E731
    pot = PotBridge(channel=chans[0], c_p_raw=sign() * float(rng.uniform(0.01, 1.0)),
                    theta_null=float(rng.uniform(-1.0, 1.0)),
                    rail_fraction=float(rng.uniform(0.5, 1.0)))
    gauges = [StrainBridge(channel=c, c_s=sign() * float(rng.uniform(1e-3, 5.0)),
                           rail_fraction=float(rng.uniform(0.5, 1.0))) for c in chans[1:]]
    return pot, gauges, n_ai


def _reading(rng, sensor) -> float:
    """One converter reading: anywhere in ±1.2 range, or at an edge the fast path judges (a rail,
    a code limit) or one double either side of it."""
    ch = sensor.channel
    edges = [sensor.rail_v, -sensor.rail_v]
    if ch.bits is not None:
        edges += [(ch.min_count + 0.5) * ch.lsb_v, (ch.max_count - 0.5) * ch.lsb_v]
    kind = int(rng.integers(5))
    if kind < 2:
        return float(rng.uniform(-1.2, 1.2) * ch.range_v)
    if kind == 2:
        return float(rng.uniform(-0.5, 0.5) * sensor.rail_v)
    v = edges[int(rng.integers(len(edges)))]
    return [v, math.nextafter(v, math.inf), math.nextafter(v, -math.inf)][int(rng.integers(3))]


def test_the_converter_is_the_generated_code_bit_for_bit(kernel):
    rng = np.random.default_rng(21)
    seen = {"reading": 0, "rail": 0}
    for _ in range(150):
        pot, gauges, n_ai = _sensors(rng)
        twin = _converter(pot, gauges)
        compiled = kernel.Converter(twin, twin.consts)
        assert compiled.twin is twin and compiled.min_len == 1 + max(
            s.channel.index for s in (pot, *gauges))
        for k in range(120):
            ai = rng.uniform(-1.0, 1.0, n_ai + int(rng.integers(0, 2)))
            for s in (pot, *gauges):
                ai[s.channel.index] = _reading(rng, s)
            ai = np.frombuffer(ai.tobytes()) if k % 2 else ai      # read-only, or writable
            got, want = outcome(compiled, ai), outcome(twin, ai)
            _same(got, want)
            seen["rail" if want[1] is None else "reading"] += 1
    assert min(seen.values()) > 2000, seen         # both outcomes, many times


def test_what_the_converter_does_not_read_itself_is_the_generated_codes(kernel):
    rng = np.random.default_rng(5)
    pot, gauges, n_ai = _sensors(rng)
    while len(gauges) < 2:
        pot, gauges, n_ai = _sensors(rng)
    twin = _converter(pot, gauges)
    compiled = kernel.Converter(twin, twin.consts)
    good = np.zeros(n_ai + 3)

    class Sub(np.ndarray):
        pass

    odd = [good[:n_ai - 1], good[:0], good[::2], good.astype(np.float32), good.astype(np.int64),
           good.astype(">f8"), good.reshape(1, -1), good.view(Sub), np.float64(0.0),
           good.tolist(), None, "abc", good[1:]]
    for ai in odd:
        _same(outcome(compiled, ai), outcome(twin, ai))
    # volts no Sample holds (it refuses them), as the generated code judges them: at a rail
    for bad in (math.nan, -math.nan, math.inf, -math.inf):
        for s in (pot, *gauges):
            ai = np.zeros(n_ai)
            ai[s.channel.index] = bad
            assert twin(ai) is None
            _same(outcome(compiled, ai), outcome(twin, ai))
    _same(outcome(compiled), outcome(twin))
    _same(outcome(compiled, good, good), outcome(twin, good, good))
    _same(outcome(compiled, a=good), outcome(twin, a=good))
    # a misaligned float64 view: handed over, and read the same
    buf = np.zeros(8 * (n_ai + 2) + 1, dtype=np.uint8)
    mis = buf[1:].view(np.float64)
    assert not mis.flags.aligned
    _same(outcome(compiled, mis), outcome(twin, mis))


def test_constants_plain_c_would_not_compute_as_python_keep_the_generated_code(kernel):
    def consts(**change):
        pot = dict(index=0, rail=9.5, lsb=0.005, q_lo=-2047.5, q_hi=2046.5, offset=0.0, null=0.0,
                   c_p=1.7)
        pot.update(change)
        return tuple(pot.values())

    class Sensor:
        def __init__(self, k):
            self._read_consts = k

    for bad in (consts(lsb=0.0), consts(c_p=0.0), consts(index=-1), consts(rail=9)):
        with pytest.raises(ValueError):
            kernel.Converter(None, (bad,))
    with pytest.raises(ValueError):
        kernel.Converter(None, ())
    with pytest.raises(ValueError):
        kernel.Converter(None, (consts()[:7],))
    with pytest.raises(ValueError):
        kernel.Converter(None, (consts(), consts()))          # a gauge has 7 constants
    with pytest.raises(TypeError):
        kernel.Converter(None, [consts()])
    # read_tick's choice: the generated code where the Converter refuses (a zero lsb: Python
    # raises ZeroDivisionError there, C would divide), the Converter elsewhere
    for bad in (consts(lsb=0.0), consts(c_p=-0.0)):
        twin = _tick_converter(Sensor(bad), [])
        assert twin is not None and not isinstance(twin, kernel.Converter)
        with pytest.raises(ZeroDivisionError):
            twin(np.array([1.0]))
    if lr.converter_status().startswith("compiled"):
        assert isinstance(_tick_converter(Sensor(consts()), []), kernel.Converter)


def test_the_converter_keeps_no_reference_it_should_not(kernel):
    rng = np.random.default_rng(8)
    pot, gauges, n_ai = _sensors(rng)
    twin = _converter(pot, gauges)
    compiled = kernel.Converter(twin, twin.consts)
    ai = np.frombuffer(np.zeros(n_ai).tobytes())
    odd = np.zeros(n_ai, dtype=np.float32)
    before = [sys.getrefcount(x) for x in (ai, odd, twin)]
    got = [compiled(ai) for _ in range(500)] + [compiled(odd) for _ in range(500)]
    assert all(g == got[0] for g in got)
    del got
    assert [sys.getrefcount(x) for x in (ai, odd, twin)] == before
    del compiled                          # it held the one reference to twin it took
    assert [sys.getrefcount(x) for x in (ai, odd, twin)][2] == before[2] - 1


# ---- Rig.read_tick on either converter -------------------------------------------------------

def _ticks(rig, rng, n):
    """Seeded Samples of the rig's shape: readings anywhere, at the rails, beyond them."""
    pot, gauges = rig.pot, rig.gauges
    w = rig.cfg.wiring
    idle = 0 if w.limit_active_high else (1 << w.limit_low_bit) | (1 << w.limit_high_bit)
    for seq in range(n):
        ai = np.zeros(rig.daq.n_ai)
        for s in (pot, *gauges):
            ai[s.channel.index] = (_reading(rng, s) if seq % 4 == 0
                                   else float(rng.uniform(-0.8, 0.8) * s.rail_v))
        maker = Sample.from_packed if seq % 2 else Sample
        yield maker(1e-3 * (seq + 1), seq, ai.tobytes() if seq % 2 else ai, idle, 0)


@pytest.mark.parametrize("name", ["steel-beam", "solar-panel"])
def test_read_tick_reads_the_same_on_either_converter(kernel, name, monkeypatch):
    status = lr.converter_status()
    rigs = {}
    for which in ("compiled", "python"):
        if which == "python":
            monkeypatch.setattr(lr, "_converter_state", (None, "python (this test)"))
        rig = build_rig(config.load(name), "sim", seed=0)
        rig.read_tick(Sample(0.0, 0, np.zeros(rig.daq.n_ai), 0, 0), False)    # builds the plan
        rigs[which] = rig
    if status.startswith("compiled"):
        assert isinstance(rigs["compiled"]._plan[2], kernel.Converter)
    assert not isinstance(rigs["python"]._plan[2], kernel.Converter)
    outcomes = {}
    for which, rig in rigs.items():
        rng = np.random.default_rng(11)
        outs = []
        for k, s in enumerate(_ticks(rig, rng, 3000)):
            if k == 1500:     # a replaced sensor: the plan rebuilt on each path
                rig.pot = rig.pot.with_null(0.125)
                rig.gauges[-1] = rig.gauges[-1].zeroed([0.01, 0.03])
            outs.append(outcome(rig.read_tick, s))
        outcomes[which] = outs
    faults = 0
    for got, want in zip(outcomes["compiled"], outcomes["python"]):
        assert got[0] == want[0]
        if got[0] != "ok":
            assert got == want
            faults += 1
            continue
        (ta, sa, la, ha), (tb, sb, lb, hb) = got[1], want[1]
        _same(("ok", (ta, sa)), ("ok", (tb, sb)))
        assert (la, ha) == (lb, hb)
    assert 100 < faults < 2000             # the rails met, and readings beside them


# ---- which converter runs ----------------------------------------------------------------------

def _run(code: str, env: dict[str, str]) -> list[str]:
    full = {k: v for k, v in os.environ.items() if k != ds.KERNEL_ENV}
    full.update(env)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=full, cwd=ROOT, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout.splitlines()


_WHICH = ("import labrig.rig as lr, numpy as np\n"
          "from drivers.daq import Sample\n"
          "print(lr.converter_status())\n"
          "rig = lr.build_rig('steel-beam')\n"
          "rig.read_tick(Sample(0.0, 0, np.zeros(rig.daq.n_ai), 0, 0), check_limits=False)\n"
          "print(type(rig._plan[2]).__name__)\n")


def test_a_process_reads_through_the_compiled_converter_when_built(kernel):
    out = _run(_WHICH, {})
    assert out[0].startswith("compiled (_sample") and out[1] == "Converter"


def test_the_switch_forces_the_generated_converter():
    out = _run(_WHICH, {ds.KERNEL_ENV: "python"})
    assert out == [f"python (the reference path: {ds.KERNEL_ENV}=python)", "function"]


def test_without_the_extension_the_generated_converter_reads():
    out = _run("import sys\nsys.modules['drivers._sample'] = None\n" + _WHICH, {})
    assert out[0].startswith("python (drivers._sample is not built:") and out[1] == "function"


def test_the_check_refuses_a_converter_that_differs(kernel):
    """labrig.rig's once-a-process check against converters wrong in one respect each."""
    def ulp_off(twin):
        def f(ai):
            got = twin(ai)
            return None if got is None else (math.nextafter(got[0], 9.0), got[1])
        return f

    def tuple_strains(twin):
        def f(ai):
            got = twin(ai)
            return None if got is None else (got[0], tuple(got[1]))
        return f

    def rails_ignored(twin):
        def f(ai):
            got = twin(ai)
            return (0.0, [0.0] * 3) if got is None else got
        return f

    def reads_short(twin):
        def f(ai):
            return twin(ai) if len(ai) >= 4 else (0.0, [0.0] * 3)    # where it gives None
        return f

    class Fake:
        def __init__(self, wrap):
            self.Converter = lambda twin, consts: wrap(twin)

    assert lr._converter_check(kernel) is None
    assert lr._converter_check(Fake(lambda twin: twin)) is None
    for wrap in (ulp_off, tuple_strains, rails_ignored, reads_short):
        assert lr._converter_check(Fake(wrap)) is not None, wrap.__name__
