"""The whole-stack virtual slew (``labrig slew --virtual``) in x real time, beside two baselines.

    python -P benchmarks/virtual_slew.py [--rig solar-panel --rig steel-beam] [--seconds 10]
                                         [--repeat 3] [--parts] [--instructions] [--numpy]
                                         [--json]

Per shipped rig (issue 18's goal: >= 40x real time, 10 s of a 1 kHz slew in <= 0.25 s, for the
slew a sweep multiplies):

* ``row_s``       the slew of one ``labrig sweep`` row (labrig.sweep.run: ``labrig slew --virtual
                  --no-record``): ``SlewLoop.run()`` on the sim backend with the rig file's ``sim:``
                  section, seed 0, the design's gains, nothing recorded, the live stream off — the
                  checks, preflight and bias removal, the armed ticks, the safe stop and the
                  summary (figures of merit and the ERA modes). What the goal is about: a sweep
                  runs this once per sample and law. Best of ``--repeat``.
* ``slew_s``      the same slew recorded (``labrig slew --virtual``'s default): the recording's
                  start, its rows (the recorder's append and its writer thread's encoding, writes
                  and fsyncs) and its close on top of ``row_s``'s work. Best of ``--repeat``.
* ``slew_cpu_s``  the process's CPU time over the same run (every thread: the recorder's writer,
                  BLAS's): on a machine others load, the work itself, less their share of it.
* ``armed_s``     of which the armed ticks (``ArmedPhase._ticks``), and ``summary_s`` the summary.
* ``design_s``    the design (``labrig.control.design``, the LQR and the gain schedule), which the
                  command computes before the loop: shown apart, not in ``slew_s``.
* ``sim_only_s``  baseline 1: a bare RigSim (same rig, same seed) stepped the same seconds through
                  the DAQ contract (``write`` + ``read`` each tick) with the *same commands* — the
                  DAC volts the slew recorded — and nothing else: what the physics alone costs.
* ``machine_s``   baseline 2: a fixed workload independent of labrig (10 000 rounds of a 36×36
                  matrix–vector product, ``tolist`` and a 36-float Python loop: the sim's own kind
                  of work), so figures from two runs, or two machines, compare through the ratio.
* ``x_real_time`` = seconds / row_s (the goal's figure), ``slew_x_real_time`` = seconds /
  slew_s; ``row_over_sim`` = row_s / sim_only_s; ``row_over_machine`` = row_s / machine_s.

``--parts``: one more run with ``time.perf_counter`` around each part of the tick, summed over the
run, in µs per tick: the sim (``RigSim._read``: the physics and the converters), the DAQ
contract's own checks around it (``rig.read`` less the sim), ``read_engineering``
(``Rig.read_tick``), the law, the supervisor, ``rig.command_volts`` (amplifier, DAQ.write, the
sim's write), the record (``Recorder.append_values``), the rest of the tick (the loop's own
lines, e and the row among them), and the summary. The
wrappers cost ~0.2 µs each call, so that run is slower than the timed ones.

``--instructions``: instead, the CPU instructions per armed tick, counted by valgrind's callgrind
(deterministic: the same figure on a loaded machine as on an idle one, where the wall figures of
this shared 2-core VM swing 2x from run to run). Two slews of each rig, 1 s and 4 s, each in a
process of its own under ``valgrind --tool=callgrind`` with ``OPENBLAS_NUM_THREADS=1`` and
``PYTHONHASHSEED=0`` (unless set: with a random hash seed per process the same code's figure moved
by hundreds to thousands of instructions a tick, from dicts' probe sequences); per tick =
(instructions of the 4-s run − those of the 1-s run) / 3000: start-up, imports, preflight and
the fixed part of the summary cancel. Also in it: the transitions first met between 1 s and 4 s
(~41 matrix exponentials on solar-panel, ~15k a tick of the figure; a 10-s run meets only ~7
more after 4 s). Takes ~3 min per rig; needs valgrind.

BLAS threads: numpy's OpenBLAS runs the sim's matrix exponentials (its transitions, built as the
run first meets them) and the ERA's SVD (648×162 on solar-panel, 848×212 on steel-beam: 9 and
17 ms on one thread here, 16 and 29 ms on two, 2026-12-18) on as many threads as there are cores;
on this shared 2-core machine two threads contend with the other load. Run it under
``OPENBLAS_NUM_THREADS=1`` too, as a Dask worker runs (its nanny sets the BLAS thread counts to
1), and compare.

``--numpy``: the same figures again on the simulated rig's numpy reference path
(``labrig.sim.kernels.reference()``; under callgrind ``LABRIG_SIM_KERNEL=numpy``), measured in the
same invocation, interleaved: the compiled step's before and after. Each rig's result names the
path that ran (``sim_path``: ``labrig.sim.kernels.status()``).

The machine is shared (2 cores, other engineers' tests): every figure is the best of
``--repeat``, and the baselines are measured in the same run, interleaved with the slews.

Another tree (the code before a change, a ``git worktree``): ``PYTHONPATH=TREE python -P
benchmarks/virtual_slew.py``. Not ``cd TREE && python -P benchmarks/virtual_slew.py``: ``-P`` keeps
the current directory off ``sys.path``, so that imports the installed (editable) checkout, the
same code both ways.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# ``python -P`` keeps this folder off sys.path; append it (after the packages, so nothing is
# shadowed) for the shared baseline workload.
sys.path.append(str(Path(__file__).resolve().parent))
from _machine import baseline_workload_s  # noqa: E402

RIGS = ("solar-panel", "steel-beam")
RATE_HZ = 1000.0


def _virtual_loop(cfg, d, seconds: float, record_root: Path | None):
    """The rig and the SlewLoop of ``labrig slew --virtual`` (the sim backend with the rig file's
    ``sim:`` section, seed 0, the live stream off), recording under ``record_root`` (None: nothing
    recorded, as a sweep row); the caller releases the rig."""
    from labrig.loop import SlewLoop, SlewOptions
    from labrig.rig import build_rig

    rig = build_rig(cfg, "sim", seed=0, max_sample_age=None, realtime=False,
                    sample_rate=RATE_HZ)
    opts = SlewOptions(target=cfg.controller.slew_angle, duration=seconds, rate_hz=RATE_HZ,
                       realtime=False, record_root=record_root, install_signals=False)
    return rig, SlewLoop(rig, d, opts)


def _slew(cfg, d, seconds: float, parts: dict | None = None, record: bool = True):
    """One virtual slew as the CLI runs it (``record``: into a temporary directory, else as a
    sweep row runs it, nothing recorded); (wall s of run(), the parts' sums, the DAC volts —
    read back from the recording, or None)."""
    from labrig.record import load
    from labrig.sim import physics

    # Cold: a sweep's every sample is a rig of its own physics, whose transitions no earlier run
    # of the process has built (the process-wide cache of labrig.sim.physics is emptied).
    physics._SHARED_STEPS.clear()
    with tempfile.TemporaryDirectory() as tmp:
        rig, loop = _virtual_loop(cfg, d, seconds, Path(tmp) if record else None)
        try:
            acc: dict[str, float] = {}
            _wrap(loop, "_ticks", acc, "armed")
            _wrap(loop, "summary", acc, "summary")
            undo = _instrument(loop, rig, acc) if parts is not None else None
            t0, c0 = time.perf_counter(), time.process_time()
            result = loop.run()
            wall = time.perf_counter() - t0
            acc["cpu"] = time.process_time() - c0
            if undo is not None:
                undo()
            dac = load(result.record_dir)["dac_v"] if record else None
        finally:
            rig.release()
    if result.exit_code != 0:
        raise SystemExit(f"virtual_slew: the {cfg.name} slew ended {result.exit_status}")
    if parts is not None:
        parts.update(acc)
    return wall, acc, dac


def _wrap(obj, name: str, acc: dict, key: str) -> None:
    fn = getattr(obj, name)
    pc = time.perf_counter

    def timed(*a, **k):
        t0 = pc()
        try:
            return fn(*a, **k)
        finally:
            acc[key] = acc.get(key, 0.0) + (pc() - t0)

    setattr(obj, name, timed)


def _instrument(loop, rig, acc: dict):
    """perf_counter around each part of the tick (instance attributes; the law's step at class
    level, as the loop builds the law in run()). Returns the undo of the class-level wrapper."""
    from labrig.control.law import ControlLaw
    from labrig.record.recorder import Recorder

    # What the armed tick calls (labrig.loop.armed._ticks): e and the row are built in the tick
    # itself since 1ea51c1, so they fall in loop_rest.
    _wrap(rig.daq, "_read", acc, "sim")
    _wrap(rig, "read", acc, "read")
    _wrap(rig, "read_tick", acc, "read_engineering")
    _wrap(rig, "command_volts", acc, "command")
    for m in ("check_angle", "limit_command_window", "check_overrun"):
        _wrap(loop.supervisor, m, acc, "supervisor")
    step, append = ControlLaw.step, Recorder.append_values
    _wrap(ControlLaw, "step", acc, "law")
    _wrap(Recorder, "append_values", acc, "record")    # bound by the tick before it starts

    def undo() -> None:
        ControlLaw.step = step
        Recorder.append_values = append

    return undo


def _sim_only(cfg, dac: np.ndarray) -> float:
    """The same commands through a bare RigSim's DAQ contract, one write and one read a tick."""
    from labrig.rig import build_rig

    rig = build_rig(cfg, "sim", seed=0, max_sample_age=None, realtime=False,
                    sample_rate=RATE_HZ)
    daq = rig.daq
    w = cfg.wiring
    live = (1 << w.enable_bit) | (1 << w.brake_bit)
    ao = np.zeros(daq.n_ao)
    ch = cfg.wiring.motor_channel
    try:
        with daq:
            write, read = daq.write, daq.read
            t0 = time.perf_counter()
            for v in dac.tolist():
                ao[ch] = v
                write(ao, live)
                read(0.1)
            return time.perf_counter() - t0
    finally:
        rig.release()


def _path(numpy_path: bool):
    """The sim path the slews built inside use: the numpy reference, or whatever kernels chose."""
    import contextlib

    from labrig.sim import kernels

    return kernels.reference() if numpy_path else contextlib.nullcontext()


def _other_paths() -> dict[str, str]:
    """Which path runs the tick's other compiled twins: the law's (labrig/control/_law.c), and
    the drivers' ``Sample.from_packed`` and ``Rig.read_tick``'s converter (drivers/_sample.c)."""
    import drivers.sample
    from labrig import rig
    from labrig.control import law

    def status(module, name: str) -> str:       # an older tree (PYTHONPATH=TREE) may not have it
        fn = getattr(module, name, None)
        return fn() if fn is not None else "python (no compiled twin in this tree)"

    return {"law_path": status(law, "kernel_status"),
            "sample_path": status(drivers.sample, "kernel_status"),
            "converter_path": status(rig, "converter_status")}


def measure(rig_name: str, seconds: float, repeat: int, parts: bool,
            numpy_too: bool = False) -> dict:
    """The figures of one rig on the default sim path, and with ``numpy_too`` on the numpy
    reference path as well (``numpy``: the same keys), interleaved repeat by repeat."""
    from labrig import config
    from labrig.control import design
    from labrig.sim import kernels

    cfg = config.load(rig_name)
    t0 = time.perf_counter()
    d = design(cfg)
    design_s = time.perf_counter() - t0
    n = int(round(seconds * RATE_HZ))
    paths = (False, True) if numpy_too else (False,)
    best = {p: {"row": np.inf, "row_armed": np.inf, "slew": np.inf, "slew_cpu": np.inf,
                "armed": np.inf, "summary": np.inf, "sim_only": np.inf, "machine": np.inf}
            for p in paths}
    status = {}
    for _ in range(repeat):                  # interleaved: the machine's load weighs on all alike
        for p in paths:
            b = best[p]
            with _path(p):
                status[p] = kernels.status()
                wall, acc, _ = _slew(cfg, d, seconds, record=False)
                b["row"] = min(b["row"], wall)
                b["row_armed"] = min(b["row_armed"], acc["armed"])
                wall, acc, dac = _slew(cfg, d, seconds)
                b["slew"] = min(b["slew"], wall)
                b["slew_cpu"] = min(b["slew_cpu"], acc["cpu"])
                b["armed"] = min(b["armed"], acc["armed"])
                b["summary"] = min(b["summary"], acc["summary"])
                b["sim_only"] = min(b["sim_only"], _sim_only(cfg, dac[:n]))
            b["machine"] = min(b["machine"], baseline_workload_s(n))
    results = {}
    for p in paths:
        b = best[p]
        out = {"rig": rig_name, "sim_path": status[p], **_other_paths(),
               "seconds": seconds, "rate_hz": RATE_HZ,
               "repeat": repeat, "design_s": round(design_s, 4),
               **{f"{k}_s": round(float(v), 4) for k, v in b.items()},
               "x_real_time": round(seconds / b["row"], 2),
               "slew_x_real_time": round(seconds / b["slew"], 2),
               "armed_x_real_time": round(seconds / b["armed"], 2),
               "row_over_sim": round(b["row"] / b["sim_only"], 3),
               "row_over_machine": round(b["row"] / b["machine"], 3),
               "goal_x_real_time": 40.0}
        if parts:
            got: dict[str, float] = {}
            with _path(p):
                _slew(cfg, d, seconds, parts=got)
            us = {k: v / n * 1e6 for k, v in got.items()}
            us["read"] = us.get("read", 0.0) - us.get("sim", 0.0)   # the contract's own share
            inner = ("sim", "read", "read_engineering", "law", "supervisor", "command",
                     "record")
            us["loop_rest"] = us["armed"] - sum(us.get(k, 0.0) for k in inner)
            out["parts_us_per_tick"] = {k: round(us[k], 2)
                                        for k in (*inner, "loop_rest", "armed", "summary")}
        results[p] = out
    if numpy_too:
        results[False]["numpy"] = results[True]
    return results[False]


def _one_slew(rig_name: str, seconds: float, record: bool = True) -> int:
    """One virtual slew as ``_slew`` runs it, nothing measured or read back (the process callgrind
    counts: reading the recording back would add a cost that grows with the run)."""
    from labrig import config
    from labrig.control import design

    cfg = config.load(rig_name)
    with tempfile.TemporaryDirectory() as tmp:
        rig, loop = _virtual_loop(cfg, design(cfg), seconds, Path(tmp) if record else None)
        try:
            result = loop.run()
        finally:
            rig.release()
    return int(result.exit_code)


def instructions_per_tick(rig_name: str, numpy_path: bool = False, record: bool = True) -> dict:
    """Callgrind's instruction count of a 4-s and a 1-s slew (each its own process): per tick.
    ``numpy_path``: on the sim's numpy reference path (``LABRIG_SIM_KERNEL=numpy``); ``record``
    False: the sweep row's slew (nothing recorded)."""
    import os
    import re
    import shutil
    import subprocess

    from labrig.sim import kernels

    if shutil.which("valgrind") is None:
        raise SystemExit("virtual_slew: --instructions needs valgrind (not found on PATH)")
    counts = {}
    # One hash seed for both processes (unless the caller sets one): str hashes decide dicts'
    # probe sequences, and with a random seed each the same code's figure moved by thousands.
    env = {"PYTHONHASHSEED": "0", **os.environ, "OPENBLAS_NUM_THREADS": "1"}
    env.pop(kernels.ENV, None)
    if numpy_path:
        env[kernels.ENV] = "numpy"
    with tempfile.TemporaryDirectory() as tmp:
        for seconds in (1.0, 4.0):
            out = Path(tmp) / f"cg.{seconds:g}"
            proc = subprocess.run(
                ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", sys.executable,
                 "-P", __file__, "--one-slew", rig_name, str(seconds),
                 "record" if record else "row"],
                capture_output=True, text=True, env=env, check=False)
            found = re.search(r"Collected\s*:\s*(\d+)", proc.stderr)
            if proc.returncode != 0 or found is None:
                tail = " ".join(proc.stderr.split()[-40:])
                raise SystemExit(f"virtual_slew: the callgrind run of {rig_name} ({seconds:g} s) "
                                 f"failed (exit {proc.returncode}): {tail}")
            counts[seconds] = int(found.group(1))
    per_tick = (counts[4.0] - counts[1.0]) / (3.0 * RATE_HZ)
    return {"rig": rig_name, "sim_path": "numpy" if numpy_path else "default",
            "slew": "recorded" if record else "sweep row",
            "instructions_1s": counts[1.0], "instructions_4s": counts[4.0],
            "instructions_per_tick": round(per_tick)}


def main(argv: list[str] | None = None) -> int:
    if argv is None and sys.argv[1:2] == ["--one-slew"]:
        return _one_slew(sys.argv[2], float(sys.argv[3]), sys.argv[4:5] != ["row"])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", action="append", default=None, help="a rig (repeatable; default both)")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--parts", action="store_true", help="also time each part of the tick")
    ap.add_argument("--instructions", action="store_true",
                    help="instead, the instructions per tick under callgrind (deterministic)")
    ap.add_argument("--row", action="store_true",
                    help="with --instructions: of the sweep row's slew (nothing recorded)")
    ap.add_argument("--numpy", action="store_true",
                    help="also on the sim's numpy reference path (the compiled step's baseline)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    from labrig.sim import kernels

    if args.instructions:
        counted = [instructions_per_tick(r, p, record=not args.row) for r in (args.rig or RIGS)
                   for p in ((False, True) if args.numpy else (False,))]
        if args.json:
            print(json.dumps({"python": sys.version.split()[0], "sim_path": kernels.status(),
                              "rigs": counted}))
        else:
            print(f"sim path (default): {kernels.status()}")
            for c in counted:
                print(f"{c['rig']} ({c['slew']}, {c['sim_path']} sim path): "
                      f"{c['instructions_per_tick']} "
                      f"instructions per tick (callgrind; 1 s: {c['instructions_1s']}, 4 s: "
                      f"{c['instructions_4s']})")
        return 0
    if not (args.seconds > 0 and args.repeat >= 1):
        print(f"virtual_slew: --seconds must be > 0 and --repeat >= 1, got {args.seconds}, "
              f"{args.repeat}", file=sys.stderr)
        return 2
    results = [measure(r, args.seconds, args.repeat, args.parts, args.numpy)
               for r in (args.rig or RIGS)]
    if args.json:
        print(json.dumps({"python": sys.version.split()[0], "rigs": results}))
        return 0
    for r in [x for res in results for x in (res, res.get("numpy")) if x is not None]:
        print(f"[sim path: {r['sim_path']}; law: {r['law_path']}; from_packed: "
              f"{r['sample_path']}; converter: {r['converter_path']}]")
        print(f"{r['rig']}: {r['seconds']:g} s at {r['rate_hz']:g} Hz, a sweep row (slew "
              f"--virtual --no-record) in {r['row_s']:.3f} s = {r['x_real_time']:.1f}x real time "
              f"(goal {r['goal_x_real_time']:g}x); armed {r['row_armed_s']:.3f} s")
        print(f"    recorded (slew --virtual) {r['slew_s']:.3f} s = {r['slew_x_real_time']:.1f}x "
              f"(CPU {r['slew_cpu_s']:.3f} s); armed {r['armed_s']:.3f} s "
              f"({r['armed_x_real_time']:.1f}x), summary {r['summary_s']:.3f} s; design "
              f"{r['design_s']:.3f} s (apart)")
        print(f"    baselines: sim only {r['sim_only_s']:.3f} s (row/sim "
              f"{r['row_over_sim']:.2f}), machine {r['machine_s']:.3f} s (row/machine "
              f"{r['row_over_machine']:.2f})")
        if "parts_us_per_tick" in r:
            print("    µs/tick: " + "  ".join(f"{k} {v:.1f}"
                                              for k, v in r["parts_us_per_tick"].items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
