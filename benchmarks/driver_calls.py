"""Per-call cost of the drivers' hot path (what one 1 kHz loop tick pays), beside bare baselines.

    python benchmarks/driver_calls.py [--json] [--repeat 7] [--drivers DIR] [--compare DIR]

Rows, µs per call (best of ``--repeat`` timing runs, each auto-sized to ~0.1 s):

* ``Sample(...)``            from a list of 4 Python floats (what the sim's backend does), and from
                             a float64 array (what a decoding backend does)
* ``SampleCheck.check``      a clean stream (seq +1, t increasing, status OK)
* ``DAQ.read``               the public wrapper incl. SampleCheck, on a backend whose ``_read``
                             hands out pre-built samples (so the figure is the wrapper's own cost)
* ``DAQ.write``              the public wrapper, 1 analog output (a tuple, and an array as the Rig
                             passes it), on a backend whose ``_write`` does nothing
* ``PotBridge.read``, ``StrainBridge.read``   converter volts of one Sample channel → θ / ε
* ``MotorAmplifier.drive`` / ``.command``     enabled, a command inside the clamp
* ``MotorAmplifier.merge_do``, ``LimitSwitch.update``
* ``driver tick``            the drivers' share of one tick as ``labrig.rig.Rig`` spends it:
                             Sample + DAQ.read + 2 switch updates + pot + 3 gauges + drive +
                             merge_do + DAQ.write
* ``Rig tick (sim)``         ``rig.command`` + ``rig.read`` + ``rig.read_engineering`` on the
                             simulated steel-beam rig (rig file's ``sim:`` section), and the sim's
                             own hooks alone (``_write`` + ``_read``, Sample construction included)
                             as that row's baseline

Baselines, measured in the same run (this machine is noisy): a plain ``@dataclass(frozen=True)``
construction of 5 fields, ``np.array(list, dtype=float64)`` (the one copy a Sample needs), a bare
Python method call, a plain-float ``(v - offset) / c`` with a rail compare, a bare clamp.

``--drivers DIR`` times the ``drivers`` package found in DIR instead of the repo's
(``DIR/drivers``); ``--compare DIR`` runs this script in subprocesses, alternating DIR's drivers
and the repo's ``--rounds`` times (best figure of each kept), and prints both columns and the
speed-up. With ``--json`` either prints one JSON object of the figures.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _timer(fn, setup=None, repeat: int = 7, target_s: float = 0.1) -> float:
    """Best µs per call of ``fn()`` over ``repeat`` runs of ~``target_s`` each; ``setup()`` runs
    before each run."""
    def run(n: int) -> float:
        if setup is not None:
            setup()
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        return time.perf_counter() - t0

    n = 1
    while (dt := run(n)) < target_s / 4:
        n *= 4
    n = max(1, int(n * target_s / dt))
    return min(run(n) for _ in range(repeat)) / n * 1e6


def measure(repeat: int) -> dict:
    import numpy as np

    from drivers.amplifier import AmplifierConfig, MotorAmplifier
    from drivers.chain import AnalogChannel
    from drivers.daq import DAQ, Sample, SampleCheck
    from drivers.sensors import PotBridge, StrainBridge
    from drivers.switches import LimitSwitch, LimitSwitchConfig

    ops: dict[str, float] = {}
    base: dict[str, float] = {}

    def T(fn, **kw):
        return _timer(fn, repeat=repeat, **kw)

    # ---- baselines ----------------------------------------------------------------------------
    @dataclass(frozen=True)
    class Plain:
        t: float
        seq: int
        ai: object
        di: int = 0
        status: int = 0

    class Obj:
        def method(self, x):
            return x

    volts = [0.5123, 0.0321, -0.0456, 0.0123]
    arr = np.array(volts)
    base["frozen dataclass, 5 fields"] = T(lambda: Plain(1.0, 3, volts, 0, 0))
    base["np.array(list of 4, float64)"] = T(lambda: np.array(volts, dtype=np.float64))
    base["np.array(array of 4, float64)"] = T(lambda: np.array(arr, dtype=np.float64))
    o = Obj()
    base["bare method call"] = T(lambda: o.method(1.0))

    def plain_scale(ai=arr, off=0.01, c=1.7, rail=9.8):
        v = float(ai[0])
        if abs(v) >= rail:
            raise ValueError
        return (v - off) / c
    base["plain (v - offset) / c, rail compare"] = T(plain_scale)

    def plain_clamp(v=5.0, lim=24.0, g=2.7):
        a = max(-lim, min(lim, v))
        return Plain(a / g, a, v, False, True)
    base["clamp + frozen dataclass"] = T(plain_clamp)

    # ---- Sample ---------------------------------------------------------------------------------
    ops["Sample(list of 4 floats)"] = T(lambda: Sample(t=1.0, seq=3, ai=volts, di=0, status=0))
    ops["Sample(float64 array of 4)"] = T(lambda: Sample(t=1.0, seq=3, ai=arr, di=0, status=0))

    # ---- SampleCheck, DAQ.read, DAQ.write ----------------------------------------------------
    K = 4000
    pool = [Sample(t=1e-3 * (k + 1), seq=k, ai=volts, di=0, status=0) for k in range(K)]

    chk = SampleCheck("bench")
    state = {"i": 0}

    def check_next():
        i = state["i"]
        if i == K:
            i = 0
            chk.last = None
        state["i"] = i + 1
        chk.check(pool[i], None)

    def reset_check():
        state["i"] = 0
        chk.reset()
    ops["SampleCheck.check"] = T(check_next, setup=reset_check)

    class BenchDAQ(DAQ):
        """Pre-built samples out, writes dropped: the wrapper's own cost."""

        def __init__(self) -> None:
            super().__init__(name="bench DAQ")
            self.i = 0

        n_ai = property(lambda self: 4)
        n_ao = property(lambda self: 1)
        watchdog_s = property(lambda self: 0.1)

        def now(self) -> float:
            return 0.0

        def _open(self) -> None:
            pass

        def _close(self) -> None:
            pass

        def _read(self, timeout: float) -> Sample:
            i = self.i
            if i == K:              # wrap: the next sample starts a fresh stream
                i = 0
                self.sample_check.last = None
            self.i = i + 1
            return pool[i]

        def _write(self, ao_volts, do: int) -> None:
            pass

    daq = BenchDAQ()
    daq.open()

    def reset_daq():
        daq.i = 0
        daq.sample_check.reset()
    read = daq.read
    ops["DAQ.read (incl. SampleCheck)"] = T(lambda: read(0.01), setup=reset_daq)
    base["backend _read alone"] = T(lambda: daq._read(0.01), setup=reset_daq)
    write = daq.write
    ao_t = (0.25,)
    ao_a = np.zeros(1)
    ops["DAQ.write (tuple)"] = T(lambda: write(ao_t, 3))
    ops["DAQ.write (array)"] = T(lambda: write(ao_a, 3))
    base["backend _write alone"] = T(lambda: daq._write(ao_a, 3))

    # ---- sensors, amplifier, switches ----------------------------------------------------------
    pot = PotBridge.from_adc_cp(channel=AnalogChannel(name="pot", gain=20.0, index=0), c_p=1.7)
    gauges = [StrainBridge(channel=AnalogChannel(name=f"strain gauge {k + 1}", gain=100.0,
                                                 index=k + 1), c_s=2.64)
              for k in range(3)]
    s = pool[0]
    ops["PotBridge.read"] = T(lambda: pot.read(s))
    ops["StrainBridge.read"] = T(lambda: gauges[0].read(s))

    amp = MotorAmplifier(AmplifierConfig(stage_gain=2.7, v_max=24.0, dac_range_v=10.0))
    amp.enable()
    ops["MotorAmplifier.drive"] = T(lambda: amp.drive(5.0))
    ops["MotorAmplifier.command"] = T(lambda: amp.command(1.5))
    ops["MotorAmplifier.merge_do"] = T(lambda: amp.merge_do(0))
    low = LimitSwitch(LimitSwitchConfig(name="low limit", bit=0, active_high=True, debounce=3))
    high = LimitSwitch(LimitSwitchConfig(name="high limit", bit=1, active_high=True, debounce=3))
    ops["LimitSwitch.update"] = T(lambda: low.update(0))

    def driver_tick_read():
        Sample(t=1.0, seq=3, ai=volts, di=0, status=0)   # what the backend builds
        smp = read(0.01)
        low.update(smp.di)
        high.update(smp.di)
        pot.read(smp)
        for g in gauges:
            g.read(smp)
        out = amp.drive(5.0)
        ao_a[0] = out.dac_v
        write(ao_a, amp.merge_do(0))
    ops["driver tick (Sample+read+2 switches+pot+3 gauges+drive+merge_do+write)"] = T(
        driver_tick_read, setup=reset_daq)
    base["driver tick, bare baselines (sum of the rows above)"] = (
        base["frozen dataclass, 5 fields"] + base["np.array(list of 4, float64)"]
        + base["backend _read alone"] + 2 * base["bare method call"]
        + 4 * base["plain (v - offset) / c, rail compare"] + base["clamp + frozen dataclass"]
        + base["bare method call"] + base["np.array(array of 4, float64)"]
        + base["backend _write alone"])
    daq.close()

    # ---- the whole Rig on the sim ----------------------------------------------------------------
    sys.path.insert(1, str(ROOT))
    from labrig import config
    from labrig.rig import build_rig

    cfg = config.load("steel-beam")
    n = 1000
    dt = 1e-3
    t = [k * dt for k in range(n)]
    u = [3.0 * math.copysign(1.0, math.sin(2 * math.pi * 0.25 * x))
         + 2.0 * math.sin(2 * math.pi * 1.3 * x) for x in t]

    def rig_run() -> float:
        rig = build_rig(cfg)
        with rig:
            rig.enable()
            command, rread, eng = rig.command, rig.read, rig.read_engineering
            t0 = time.perf_counter()
            for v in u:
                command(v)
                eng(rread())
            return time.perf_counter() - t0

    def hooks_run() -> float:
        rig = build_rig(cfg)
        w = cfg.wiring
        live = (1 << w.enable_bit) | (1 << w.brake_bit)
        g = cfg.signal_chain.motor_gain
        sim = rig.daq
        with rig:
            rig.enable()
            _w, _r = sim._write, sim._read
            ao = np.zeros(sim.n_ao)
            ao.setflags(write=False)
            aos = []
            for v in u:
                a = np.array([max(-10.0, min(10.0, v / g))])
                a.setflags(write=False)
                aos.append(a)
            t0 = time.perf_counter()
            for a in aos:
                _w(a, live)
                _r(0.1)
            return time.perf_counter() - t0

    # Alternated, best of `repeat` each: a burst of load then hits both rows alike.
    rig_s, hooks_s = [], []
    for _ in range(repeat):
        rig_s.append(rig_run())
        hooks_s.append(hooks_run())
    ops["Rig tick (sim): command + read + read_engineering"] = min(rig_s) / n * 1e6
    base["sim hooks alone: _write + _read"] = min(hooks_s) / n * 1e6
    return {"us_per_call": ops, "baseline_us_per_call": base}


def _table(result: dict) -> str:
    lines = [f"drivers: {result['drivers_path']}", f"{'operation':76s} {'µs/call':>9s}"]
    for k, v in result["us_per_call"].items():
        lines.append(f"{k:76s} {v:9.2f}")
    lines.append("baselines (same run):")
    for k, v in result["baseline_us_per_call"].items():
        lines.append(f"  {k:74s} {v:9.2f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--drivers", metavar="DIR", help="time DIR/drivers instead of the repo's")
    ap.add_argument("--compare", metavar="DIR",
                    help="DIR/drivers (before) against the repo's (after)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating runs of each with --compare")
    args = ap.parse_args(argv)

    if args.compare:
        def sub(extra: list[str]) -> dict:
            cmd = [sys.executable, __file__, "--json", "--repeat", str(args.repeat), *extra]
            out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
            return json.loads(out)
        # Alternate the two, --rounds times, and keep each figure's best: load on this machine
        # comes and goes, and would otherwise favour whichever ran in the quiet moment.
        runs: dict[str, list[dict]] = {"before": [], "after": []}
        for _ in range(args.rounds):
            runs["before"].append(sub(["--drivers", args.compare]))
            runs["after"].append(sub([]))

        def best(rs: list[dict]) -> dict:
            out = {"drivers_path": rs[0]["drivers_path"]}
            for group in ("us_per_call", "baseline_us_per_call"):
                out[group] = {k: min(r[group][k] for r in rs) for k in rs[0][group]}
            return out
        before, after = best(runs["before"]), best(runs["after"])
        rows = {}
        for group in ("us_per_call", "baseline_us_per_call"):
            rows[group] = {k: {"before": before[group][k], "after": after[group].get(k),
                               "speedup": (before[group][k] / after[group][k]
                                           if after[group].get(k) else None)}
                           for k in before[group]}
        result = {"before": before["drivers_path"], "after": after["drivers_path"],
                  "rounds": args.rounds, **rows,
                  "python": platform.python_version(), "machine": platform.machine()}
        if args.json:
            print(json.dumps(result))
            return 0
        print(f"before: {result['before']}\nafter:  {result['after']}")
        print(f"{'operation (µs/call)':76s} {'before':>8s} {'after':>8s} {'speedup':>8s}")
        for group in ("us_per_call", "baseline_us_per_call"):
            if group != "us_per_call":
                print("baselines (same runs):")
            for k, r in rows[group].items():
                print(f"{k:76s} {r['before']:8.2f} {r['after']:8.2f} {r['speedup']:7.1f}x")
        return 0

    path = Path(args.drivers).resolve() if args.drivers else ROOT
    sys.path.insert(0, str(path))
    import drivers
    got = Path(drivers.__file__).resolve().parent
    if got != path / "drivers":
        raise SystemExit(f"imported drivers from {got}, expected {path / 'drivers'}")
    result = {"drivers_path": str(got), **measure(args.repeat),
              "python": platform.python_version(), "machine": platform.machine()}
    if args.json:
        print(json.dumps(result))
    else:
        print(_table(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
