"""The whole-stack virtual slew's physics is unchanged by its speed work (issue 18): every recorded
column of ``labrig slew --virtual`` runs is bit for bit what the code before that work recorded.

The golden digests in ``tests/data/virtual_slew_golden.json`` were produced by this very module
run on the pre-change code (commit d5500b4), in a worktree of its own::

    git worktree add /tmp/golden d5500b4
    cd /tmp/golden && PYTHONPATH=/tmp/golden python -P \\
        /work/main/tests/test_virtual_speed.py > /work/main/tests/data/virtual_slew_golden.json
    git worktree remove /tmp/golden

(the script prints ``labrig.__file__``'s directory in the file's ``source`` key, so the file says
which code made it). Each case is the real command line, in process (``labrig.cli.main``): the
sim backend, the rig file's ``sim:`` section (noise, drift, backlash, friction, drag all on),
a fixed seed, no calibration (``LABRIG_DATA_DIR`` an empty directory: the nominal constants), the
recording read back with ``labrig.record.load``. A column's digest is the SHA-256 of its values as
little-endian bytes of its recorded dtype: any change in any sample of any column changes it.
``wall_s`` is the one column left out: it is the host's wall clock at each tick, not physics.

The digests are this machine's: numpy's OpenBLAS picks its matrix kernels by CPU (DYNAMIC_ARCH;
Haswell here), and a CPU with other kernels may round a product differently. They hold with one
BLAS thread or two (checked). The file names its CPU (``cpu``); on another the golden test skips
and the lazy-vs-eager test, which needs no file, is the proof there. To make them on another CPU,
use the commands above (from the pre-change commit, never from the code under test).

The simulated rig's compiled step (labrig/sim/_step.c, labrig.sim.kernels) keeps these bits: it
makes numpy's own BLAS calls in numpy's order. The golden slews run on whichever path this
machine uses (the compiled one wherever the extension is built), and one of them again on the
numpy reference path, so both paths are held to the same digests.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import platform
import sys
from pathlib import Path

import numpy as np
import pytest

GOLDEN = Path(__file__).resolve().parent / "data" / "virtual_slew_golden.json"

# name → the slew's options. Both shipped rigs with Table 2's design (their default law when the
# digests were made: --gains table2 since issue 17 gave each rig a default law of its own), and
# the law's other paths (the paper's gains with torque shaping; the time-varying schedule) on one
# rig each.
CASES = {
    "steel-beam": ["--rig", "steel-beam", "--duration", "10", "--seed", "0", "--gains", "table2"],
    "solar-panel": ["--rig", "solar-panel", "--duration", "10", "--seed", "0", "--gains",
                    "table2"],
    "solar-panel-paper-shaping": ["--rig", "solar-panel", "--duration", "6", "--seed", "3",
                                  "--gains", "paper", "--torque-shaping"],
    "steel-beam-time-varying": ["--rig", "steel-beam", "--duration", "6", "--seed", "5",
                                "--time-varying", "--gains", "table2"],
}
NOT_PHYSICS = {"wall_s"}


def column_digest(values: np.ndarray) -> str:
    a = np.ascontiguousarray(values)
    return hashlib.sha256(a.astype(a.dtype.newbyteorder("<"), copy=False).tobytes()).hexdigest()


def run_case(argv: list[str], root: Path) -> dict:
    """One virtual slew on the command line; its recording's digests, row count and ending."""
    from labrig.cli import main
    from labrig.record import load

    data = root / "data"
    data.mkdir(parents=True, exist_ok=True)
    old = os.environ.get("LABRIG_DATA_DIR")
    os.environ["LABRIG_DATA_DIR"] = str(data)
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            code = main(["slew", "--virtual", "--json", "--rerun", "off",
                         "--record", str(root / "runs"), *argv])
    finally:
        if old is None:
            del os.environ["LABRIG_DATA_DIR"]
        else:
            os.environ["LABRIG_DATA_DIR"] = old
    result = json.loads(out.getvalue())
    run = load(result["record_dir"])
    columns = {k: column_digest(v) for k, v in run.columns.items() if k not in NOT_PHYSICS}
    return {"exit_code": code, "exit_status": run.meta["exit_status"], "rows": run.n_rows,
            "columns": columns}


def this_cpu() -> str:
    """The CPU the digests depend on (OpenBLAS chooses its kernels by it): its model name and the
    instruction sets numpy finds (a VM's model name alone may hide which kernels it gets)."""
    name = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:
        return name
    return name + " " + ",".join(sorted(k for k, on in features.items() if on))


@pytest.mark.parametrize("name", ["steel-beam", "solar-panel-paper-shaping"])
def test_a_virtual_slew_building_its_transitions_lazily_records_the_eager_ones_bits(
        name, tmp_path, monkeypatch):
    """On any CPU: the lazy build (a virtual SlewLoop's) records every column bit for bit as the
    eager one (every transition built at open, what a real-time run and the pre-change code did),
    each from an empty transition cache."""
    from labrig.sim import physics
    from labrig.sim.daq import RigSim

    monkeypatch.setattr(physics, "_SHARED_STEPS", {})
    lazy = run_case(CASES[name], tmp_path / "lazy")
    monkeypatch.setattr(physics, "_SHARED_STEPS", {})
    # The pre-change behaviour: warm_on_open stays True whatever the loop asks.
    monkeypatch.setattr(RigSim, "warm_on_open", property(lambda self: True,
                                                         lambda self, value: None), raising=False)
    eager = run_case(CASES[name], tmp_path / "eager")
    assert lazy["rows"] == eager["rows"] and lazy["exit_status"] == eager["exit_status"]
    changed = sorted(k for k in eager["columns"] if lazy["columns"][k] != eager["columns"][k])
    assert changed == [], f"{name}: lazy transitions changed columns {changed}"


@pytest.mark.parametrize("name, path", [(n, "default") for n in sorted(CASES)]
                         + [("steel-beam-time-varying", "numpy")])
def test_virtual_slew_samples_are_the_golden_ones(name, path, tmp_path):
    from labrig.sim import kernels

    doc = json.loads(GOLDEN.read_text())
    if doc.get("cpu") != this_cpu():
        pytest.skip(f"the golden digests are of {doc.get('cpu')!r}'s BLAS kernels, this CPU is "
                    f"{this_cpu()!r} (the lazy-vs-eager test above holds on any CPU)")
    golden = doc["cases"][name]
    with kernels.reference() if path == "numpy" else contextlib.nullcontext():
        got = run_case(CASES[name], tmp_path)
    assert got["rows"] == golden["rows"] and got["exit_status"] == golden["exit_status"]
    assert got["exit_code"] == golden["exit_code"]
    assert set(got["columns"]) == set(golden["columns"])
    changed = sorted(k for k in golden["columns"] if got["columns"][k] != golden["columns"][k])
    assert changed == [], f"{name}: columns no longer bit for bit the golden run's: {changed}"


def _loop(realtime: bool, duration: float):
    from labrig import config
    from labrig.control import design
    from labrig.loop import SlewLoop, SlewOptions
    from labrig.rig import build_rig

    cfg = config.load("steel-beam")
    rig = build_rig(cfg, "sim", seed=0, max_sample_age=None, realtime=False)
    opts = SlewOptions(target=cfg.controller.slew_angle, duration=duration, realtime=realtime,
                       record_root=None, install_signals=False)
    return SlewLoop(rig, design(cfg), opts), rig


def test_a_virtual_slew_builds_only_the_transitions_it_meets(monkeypatch):
    from labrig.sim import physics

    monkeypatch.setattr(physics, "_SHARED_STEPS", {})      # nothing built by earlier tests
    loop, rig = _loop(realtime=False, duration=3.0)
    model = rig.daq.model
    every = {(r, level) for r in model.regions(clamp=False)
             for level in range(model.base(r), model.max_level + 1)}
    assert rig.daq.warm_on_open
    assert loop.run().exit_status == "ok"
    built = set(model._steps)
    assert built and built < every                       # some, on demand, not all of them
    assert rig.daq.warm_on_open                          # put back: a later open warms again
    rig.release()


def test_only_a_real_time_slew_warms_the_sim_and_collects_first(monkeypatch):
    import gc

    from labrig.sim import physics

    calls = []
    real_collect = gc.collect
    monkeypatch.setattr(gc, "collect", lambda *a: calls.append(1) or real_collect(*a))
    for realtime, collects in ((False, 0), (True, 1)):
        monkeypatch.setattr(physics, "_SHARED_STEPS", {})
        calls.clear()
        loop, rig = _loop(realtime=realtime, duration=0.2)
        status = loop.run().exit_status
        # A real-time slew on a loaded shared machine may meet its loop watchdog (a stall of the
        # host, not what is tested here: the warming and the collection come before arming).
        assert status == "ok" or (realtime and status == "loop_watchdog")
        model = rig.daq.model
        every = sum(model.max_level + 1 - model.base(r) for r in model.regions(clamp=False))
        assert (len(model._steps) == every) == realtime
        assert len(calls) == collects
        rig.release()


def test_a_changed_sample_changes_the_digest():
    # The comparison can fail: one sample moved by one unit in the last place is another digest.
    a = np.linspace(0.0, 1.0, 1001)
    b = a.copy()
    b[500] = np.nextafter(b[500], 2.0)
    assert column_digest(a) != column_digest(b)
    assert column_digest(a) == column_digest(a.copy())


if __name__ == "__main__":
    import tempfile

    import labrig

    with tempfile.TemporaryDirectory() as tmp:
        cases = {name: run_case(argv, Path(tmp) / name) for name, argv in CASES.items()}
    json.dump({"source": str(Path(labrig.__file__).resolve().parent.parent), "cpu": this_cpu(),
               "cases": cases}, sys.stdout, indent=1, sort_keys=True)
    print()
