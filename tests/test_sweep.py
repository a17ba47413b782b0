"""``labrig sweep`` (issue 18): the sweep file, the draws, the runs, the runners, resume, Dask.

The reference is the serial sweep of sweeps/tiny.yaml (4 samples × 2 laws of 2.6-s virtual
slews) in this process; every other way of running it (2 local Dask workers; a scheduler and two
workers of their own processes, one killed mid-sweep; an interrupted sweep resumed) must give the
same rows, each key exactly once. Only the runs' wall time may differ.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

import labrig.cli as cli
from labrig.errors import ConfigError
from labrig.sweep.draw import draw, drawn_data
from labrig.sweep.run import run_one
from labrig.sweep.spec import load as load_sweep
from labrig.sweep.spec import loads

ROOT = Path(__file__).resolve().parent.parent
TINY = ROOT / "sweeps" / "tiny.yaml"
# The CLI as a script of its own (a process the tests signal).
MAIN = textwrap.dedent("""
    import sys
    import labrig.cli as cli
    if __name__ == "__main__":
        sys.exit(cli.main())
""")
TIMEOUT_S = 240.0


@pytest.fixture
def labrig():
    """``labrig ARGS...`` in this process: the exit code."""
    return lambda *argv: cli.main([str(a) for a in argv])


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The serial sweep of the tiny file: its rows in key order."""
    out = tmp_path_factory.mktemp("serial")
    assert cli.main(["sweep", str(TINY), "--workers", "0", "--out", str(out), "--json",
                     "--no-plots"]) == 0
    return _rows(out)


def _rows(out: Path) -> list[dict]:
    table = pq.read_table(out / "rows.parquet")
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in table.to_pylist()]


def _same(a: list[dict], b: list[dict]) -> bool:
    def eq(x, y):
        return x == y or (isinstance(x, float) and isinstance(y, float)
                          and math.isnan(x) and math.isnan(y))
    return len(a) == len(b) and all(r.keys() == s.keys() and all(eq(r[k], s[k]) for k in r)
                                    for r, s in zip(a, b))


def _keys(rows: list[dict]) -> list[tuple[int, str]]:
    return [(r["sample"], r["law"]) for r in rows]


SWEEP = """\
rig: solar-panel
samples: 3
laws:
  - {name: design}
parameters:
  - {key: beam.EI, distribution: normal, std: 0.1}
"""


# ---- the sweep file ----------------------------------------------------------------------------

@pytest.mark.parametrize("text, says", [
    (SWEEP + "samplez: 4\n", "samplez is not a known key"),
    (SWEEP.replace("normal", "gauss"), "parameters[0].distribution must be one of"),
    (SWEEP.replace("samples: 3", "samples: -3"), "samples must be > 0, got -3"),
    (SWEEP.replace("std: 0.1", "std: 0.1, low: 1"), "parameters[0].low has no meaning for "
                                                     "distribution normal"),
    (SWEEP.replace("normal, std: 0.1", "uniform, low: 1"), "parameters[0].high is missing"),
    (SWEEP.replace("normal, std: 0.1", "log-uniform, low: 0, high: 2"),
     "parameters[0].low must be > 0 (log-uniform)"),
    (SWEEP.replace("beam.EI", "beam.EJ"), "parameters[0].key is not a key of the rig file"),
    # rig.yaml (beside the sweep file): the solar panel without sim.true_c_s (the sim then reads
    # the nominal c_s; a factor of nothing is not a draw).
    (SWEEP.replace("solar-panel", "rig.yaml").replace("beam.EI", "sim.true_c_s"),
     "parameters[0].key has no value in the rig file"),
    (SWEEP.replace("{name: design}", "{name: design}\n  - {name: design, gains: paper}"),
     "laws[1].name must differ"),
    (SWEEP.replace("{name: design}", "{name: a/b}"), "laws[0].name must be"),
    (SWEEP + "t_f: 0.1\n", "t_f must be longer than the rig's controller.terminal_freeze"),
    (SWEEP + "target_deg: 80\n", "target_deg must lie within the rig's limits.soft_angle"),
    (SWEEP.replace("solar-panel", "no-such-rig"), "no such rig"),
])
def test_a_bad_sweep_file_is_refused_in_one_line(labrig, tmp_path, capsys, text, says):
    panel = (ROOT / "labrig" / "rigs" / "solar-panel.yaml").read_text()
    (tmp_path / "rig.yaml").write_text("".join(line for line in panel.splitlines(True)
                                               if not line.startswith("  true_c_s:")))
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    assert labrig("sweep", f, "--workers", "0", "--out", tmp_path / "out") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and says in err, err
    assert not (tmp_path / "out").exists()       # refused before anything is written


def test_bad_options_are_refused_in_one_line(labrig, tmp_path, capsys):
    assert labrig("sweep", TINY, "--workers", "-1", "--out", tmp_path / "o") == 2
    assert labrig("sweep", TINY, "--workers", "0", "--scheduler", "tcp://127.0.0.1:1") == 2
    assert labrig("sweep", tmp_path / "none.yaml", "--out", tmp_path / "o") == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 3 and all(line.startswith("error: ") for line in lines), lines
    assert "no such sweep file" in lines[2]


# ---- the draws ---------------------------------------------------------------------------------

def test_draws_are_the_seed_sequence_children_of_the_sample_whatever_the_order():
    s = loads(SWEEP.replace("std: 0.1", "std: 0.1}\n  - {key: sim.true_c_s, distribution: "
                            "uniform, low: 0.9, high: 1.1") + "seed: 11\n", "t.yaml")
    forward = [draw(s, i) for i in range(3)]
    backward = [draw(s, i) for i in reversed(range(3))][::-1]
    assert [d.columns for d in forward] == [d.columns for d in backward]
    for i, d in enumerate(forward):
        # numpy's own spawn tree: the sweep's seed → the sample → the parameter.
        child = np.random.SeedSequence(11).spawn(3)[i].spawn(2)
        ei = 328.3 * np.random.default_rng(child[0]).normal(1.0, 0.1, 1)[0]
        c_s = np.array([2.61, 2.69, 2.57]) * np.random.default_rng(child[1]).uniform(0.9, 1.1, 3)
        assert d.columns["beam.EI"] == ei
        assert [d.columns[f"sim.true_c_s[{k}]"] for k in range(3)] == c_s.tolist()
    assert len({d.rig_seed for d in forward}) == 3       # each sample's rig its own noise
    assert loads(SWEEP + "seed: 12\n", "t.yaml") and draw(
        loads(SWEEP + "seed: 12\n", "t.yaml"), 0).columns != forward[0].columns


def test_distributions_draw_what_they_say():
    text = """\
rig: solar-panel
samples: 4000
seed: 3
laws: [{name: design}]
parameters:
  - {key: sim.drag.Cd, distribution: log-uniform, low: 0.5, high: 2.0}
  - {key: sim.backlash.gap, distribution: uniform, low: 0.001, high: 0.003, relative: false}
  - {key: sim.friction.torque, distribution: choice, values: [1.0, 3.0]}
  - {key: beam.EI, distribution: grid, values: [0.9, 1.0, 1.1]}
  - {key: motor.k_b, distribution: grid, values: [0.95, 1.05]}
"""
    s = loads(text, "t.yaml")
    cols = [draw(s, i).columns for i in range(s.file.samples)]
    cd = np.array([c["sim.drag.Cd"] for c in cols]) / 1.98
    # log-uniform on [0.5, 2]: log2 of the factor uniform on [-1, 1] (mean 0, variance 1/3).
    assert cd.min() >= 0.5 and cd.max() <= 2.0
    assert abs(np.mean(np.log2(cd))) < 0.05 and abs(np.var(np.log2(cd)) - 1 / 3) < 0.03
    gap = np.array([c["sim.backlash.gap"] for c in cols])
    assert gap.min() >= 0.001 and gap.max() <= 0.003 and abs(gap.mean() - 0.002) < 2e-5
    assert {c["sim.friction.torque"] for c in cols} == {2.0, 6.0}     # × the nominal 2 N·m
    # Two grids: their full factorial, the first varying fastest, every 6 samples.
    cells = [(round(c["beam.EI"] / 328.3, 9), round(c["motor.k_b"] / 0.031, 9)) for c in cols[:6]]
    assert cells == [(0.9, 0.95), (1.0, 0.95), (1.1, 0.95), (0.9, 1.05), (1.0, 1.05), (1.1, 1.05)]


def test_a_drawn_value_lands_at_its_key_and_a_bad_draw_is_a_row_with_its_error():
    data = drawn_data({"beam": {"EI": 1.0}}, {"beam.EI": 2.0, "sim.backlash.gap": 0.01})
    assert data == {"beam": {"EI": 2.0}, "sim": {"backlash": {"gap": 0.01}}}
    # An absolute normal far below zero: every draw is a negative EI, which the rig file refuses.
    s = loads(SWEEP.replace("std: 0.1", "mean: -1000, std: 1, relative: false"), "t.yaml")
    row = run_one(s, 0, "design")
    assert row["exit_code"] == 2 and row["exit_status"] == "refused"
    assert "beam.EI must be > 0" in row["error"] and row["beam.EI"] < 0
    assert math.isnan(row["final_error_deg"]) and row["ticks"] == 0


# ---- the runs and the runners ------------------------------------------------------------------

def test_the_serial_sweep_is_whole_slews_of_the_drawn_rigs(reference):
    sweep = load_sweep(TINY)
    assert _keys(reference) == sweep.keys()
    for r in reference:
        assert r["exit_code"] == 0 and r["error"] == "" and r["ticks"] == 2600
        # The loop's own figures: the hub went to the 10° target (within the backlash and the
        # c_s errors' share), and ERA found a mode in the 2 s of free decay.
        assert abs(r["final_error_deg"]) < 1.0
        assert r["mode1_frequency_hz"] > 0.0
    d0 = draw(sweep, 0)
    assert {k: reference[0][k] for k in d0.columns} == d0.columns
    # The laws of a sample meet the same rig and the same noise, and slew it differently.
    assert reference[0]["rig_seed"] == reference[1]["rig_seed"]
    assert reference[0]["final_error_deg"] != reference[1]["final_error_deg"]


@pytest.mark.parametrize("gains", ["design", "table2"])
def test_a_row_is_the_slew_labrig_slew_virtual_gives_on_the_drawn_rig(labrig, tmp_path, capsys,
                                                                      monkeypatch, gains):
    """Varying only the simulated rig (sim.*), the law's design is the rig file's either way: a
    row's figures are those of ``labrig slew --virtual`` on a rig file holding the drawn values,
    with the row's rig seed — the same code path, to the last bit. ``table2`` (the design on Table
    2's weights, not the rig file's) is designed on the same weights as the slew's."""
    monkeypatch.chdir(tmp_path)          # no calibration file of anyone's is found
    text = (SWEEP.replace("beam.EI, distribution: normal, std: 0.1",
                          "sim.backlash.gap, distribution: uniform, low: 0.5, high: 2.0}\n"
                          "  - {key: sim.true_c_s, distribution: normal, std: 0.02")
            .replace("{name: design}", f"{{name: law, gains: {gains}}}")
            .replace("samples: 3", "samples: 2") + "target_deg: 10\nt_f: 0.6\nduration: 2.6\n")
    s = loads(text, "t.yaml")
    row = run_one(s, 1, "law")
    assert row["error"] == "" and row["exit_code"] == 0
    d = draw(s, 1)
    from labrig.formats import safe_yaml

    (tmp_path / "drawn.yaml").write_text(safe_yaml.dump(drawn_data(s.rig_data, d.overrides)))
    assert labrig("slew", "--rig", tmp_path / "drawn.yaml", "--virtual", "--no-record",
                  "--rerun", "off", "--seed", d.rig_seed, "--deg", 10, "--time", 0.6,
                  "--duration", 2.6, "--gains", gains, "--json") == 0
    import json

    slew = json.loads(capsys.readouterr().out)
    for key in ("final_angle_deg", "final_error_deg", "overshoot_deg", "peak_root_strain",
                "residual_rms_root_strain", "peak_command_v"):
        assert row[key] == slew[key], key
    # The beam's first mode: the lowest of those holding a tenth of the free decay's energy.
    first = min((m for m in slew["modes"]["identified"] if m["energy"] >= 0.1),
                key=lambda m: m["frequency_hz"])
    assert row["mode1_frequency_hz"] == first["frequency_hz"]
    assert row["ticks"] == slew["loop"]["ticks"] and row["exit_status"] == slew["exit_status"]


def test_two_local_workers_give_the_serial_rows(labrig, reference, tmp_path, capsys):
    out = tmp_path / "dask"
    assert labrig("sweep", TINY, "--workers", "2", "--out", out) == 0
    screen = capsys.readouterr().out
    assert "sweep: 8 of 8 runs" in screen and "design: 4 runs" in screen
    assert _same(_rows(out), reference)
    for name in ("hist-design.png", "hist-paper.png", "figures-vs-parameters.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"picture  {out / name}" in screen
    # Resuming a finished sweep runs nothing and keeps the rows; a fresh start over it is refused.
    assert labrig("sweep", TINY, "--workers", "0", "--out", out, "--resume", "--no-plots") == 0
    assert _same(_rows(out), reference)
    assert labrig("sweep", TINY, "--workers", "0", "--out", out) == 2
    assert "holds 8 rows of this sweep" in capsys.readouterr().err


def _start(argv: list, cwd: Path, **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, *[str(a) for a in argv]], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _wait_for_rows(out: Path, n: int, proc: subprocess.Popen) -> int:
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        have = len(list((out / "rows").glob("*.parquet"))) if (out / "rows").is_dir() else 0
        if have >= n or proc.poll() is not None:
            return have
        time.sleep(0.02)
    raise AssertionError(f"no {n} rows in {TIMEOUT_S} s")


def test_an_interrupted_sweep_keeps_its_rows_and_resume_finishes_it(labrig, reference, tmp_path):
    main = tmp_path / "main.py"
    main.write_text(MAIN)
    out = tmp_path / "out"
    proc = _start([main, "sweep", TINY, "--workers", "0", "--out", out], tmp_path)
    try:
        have = _wait_for_rows(out, 2, proc)
        assert proc.poll() is None and have < 8, "the sweep ended before it was interrupted"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "interrupted:" in err and "--resume" in err
    kept = _rows(out)                    # the finished rows, combined at the interruption
    assert 2 <= len(kept) < 8 and _same(kept, reference[:len(kept)])
    files = {p.name: p.stat().st_mtime_ns for p in (out / "rows").glob("*.parquet")}
    assert len(files) == len(kept)       # no torn or temporary row among them
    assert labrig("sweep", TINY, "--workers", "0", "--out", out, "--resume", "--no-plots") == 0
    rows = _rows(out)
    assert _keys(rows) == _keys(reference) and _same(rows, reference)   # none missing, none twice
    # The finished runs were skipped, not run again.
    assert all((out / "rows" / name).stat().st_mtime_ns == t for name, t in files.items())


def test_ctrl_c_at_a_terminal_stops_a_local_cluster_sweep_quietly(reference, tmp_path):
    """A terminal's Ctrl-C is SIGINT to the whole process group, the local cluster's worker
    processes included: the sweep cancels its tasks and exits 130 with the finished rows, and
    the screen holds its two lines, no worker's traceback."""
    main = tmp_path / "main.py"
    main.write_text(MAIN)
    out = tmp_path / "out"
    proc = _start([main, "sweep", TINY, "--workers", "2", "--out", out], tmp_path,
                  start_new_session=True)
    try:
        have = _wait_for_rows(out, 1, proc)
        assert proc.poll() is None and have < 8, "the sweep ended before it was interrupted"
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    lines = err.splitlines()
    assert len(lines) == 2 and lines[0].startswith("interrupted: ") and lines[1] == "interrupted"
    kept = _rows(out)
    assert 1 <= len(kept) < 8
    by_key = {(r["sample"], r["law"]): r for r in reference}
    assert _same(kept, [by_key[k] for k in _keys(kept)])


def test_a_scheduler_and_workers_of_their_own_one_killed_mid_sweep(reference, tmp_path):
    """A Dask cluster of separate processes on 127.0.0.1 (no dashboard); one of its two workers
    killed once the first row is in: the scheduler reruns its tasks on the other, every row
    arrives once, and the rows are the serial sweep's."""
    sched_file = tmp_path / "scheduler.json"
    http = ["--dashboard-address", "127.0.0.1:0", "--no-dashboard"]
    procs = [_start(["-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                     *http, "--scheduler-file", sched_file], tmp_path)]
    try:
        deadline = time.monotonic() + TIMEOUT_S
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        import json

        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for name in ("w1", "w2"):
            procs.append(_start(["-m", "distributed.cli.dask_worker", "--scheduler-file",
                                 sched_file, "--host", "127.0.0.1", "--nthreads", "1",
                                 "--no-nanny", "--name", name, *http], tmp_path))
        from distributed import Client

        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=TIMEOUT_S)
        main = tmp_path / "main.py"
        main.write_text(MAIN)
        out = tmp_path / "out"
        sweep = _start([main, "sweep", TINY, "--scheduler", address, "--out", out, "--json",
                        "--no-plots"], tmp_path)
        procs.append(sweep)
        have = _wait_for_rows(out, 1, sweep)
        assert sweep.poll() is None and have < 8
        procs[1].kill()                                   # worker w1, mid-sweep
        procs[1].wait(timeout=30)
        stdout, err = sweep.communicate(timeout=TIMEOUT_S)
        assert sweep.returncode == 0, err
        rows = _rows(out)
        assert _keys(rows) == _keys(reference) and _same(rows, reference)
        assert len(list((out / "rows").glob("*.parquet"))) == 8
        assert '"finished": 8' in stdout
        # The scheduler saw w1 go with tasks of the sweep in hand (and so ran them again).
        with Client(address, timeout=60) as client:
            gone = [msg for _, msg in client.get_events("all")
                    if isinstance(msg, dict) and msg.get("action") == "remove-worker"]
        assert len(gone) == 1 and gone[0]["processing-tasks"], gone
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
            for stream in (p.stdout, p.stderr):
                if stream is not None:
                    stream.close()


def test_the_store_keeps_whole_rows_and_refuses_another_sweeps_directory(tmp_path):
    from labrig.errors import BadInput
    from labrig.sweep.run import row_schema
    from labrig.sweep.runners import failed_row
    from labrig.sweep.store import Store

    s = loads(SWEEP, "t.yaml")
    store = Store(tmp_path, row_schema(s), s.fingerprint(), "t.yaml")
    assert store.open(resume=False) == set()
    store.write(failed_row(s, 2, "design", "KilledWorker: lost"))
    (tmp_path / "rows" / ".s000001-design.parquet.tmp").write_bytes(b"PAR1 torn")  # a crash's
    assert store.open(resume=True) == {(2, "design")}
    (row,) = store.rows()
    assert row["error"] == "KilledWorker: lost" and row["beam.EI"] == draw(s, 2).columns["beam.EI"]
    with pytest.raises(BadInput, match="holds 1 rows of this sweep: --resume"):
        store.open(resume=False)
    other = loads(SWEEP + "seed: 9\n", "t.yaml")
    with pytest.raises(BadInput, match="holds the rows of another sweep"):
        Store(tmp_path, row_schema(other), other.fingerprint(), "t.yaml").open(resume=True)


def test_a_scheduler_that_does_not_answer_is_one_line(labrig, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("labrig.sweep.runners.CONNECT_TIMEOUT_S", 1.0)
    assert labrig("sweep", TINY, "--scheduler", "tcp://127.0.0.1:9", "--out", tmp_path / "o") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no Dask scheduler answers" in err, err


def test_the_shipped_sweeps_load():
    for f in sorted((ROOT / "sweeps").glob("*.yaml")):
        s = load_sweep(f)
        assert s.keys() and s.laws
    with pytest.raises(ConfigError):
        loads("rig: solar-panel\nlaws: []\nsamples: 1\n", "t.yaml")


# ---- the dashboard, when asked for --------------------------------------------------

def test_dashboard_options_are_checked_in_one_line(labrig, tmp_path, capsys):
    assert labrig("sweep", TINY, "--dashboard", "--scheduler", "tcp://127.0.0.1:1") == 2
    assert labrig("sweep", TINY, "--dashboard", "--workers", "0") == 2
    assert labrig("sweep", TINY, "--dashboard", "70000") == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 3, lines
    assert "a cluster given by --scheduler serves its own" in lines[0]
    assert "--workers 0 runs without one" in lines[1]
    assert "--dashboard must be a port 0..65535, got 70000" in lines[2]


def test_the_dashboard_asked_for_listens_on_127_0_0_1_only():
    import urllib.request

    import psutil

    from labrig.sweep import runners

    client, cluster = runners._client(None, 1, dashboard=0)
    try:
        link = str(client.dashboard_link)
        assert link.startswith("http://127.0.0.1:"), link
        port = int(link.split(":")[2].split("/")[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/status", timeout=10) as r:
            assert r.status == 200
        listening = {c.laddr.ip for c in psutil.net_connections(kind="tcp")
                     if c.status == psutil.CONN_LISTEN and c.laddr.port == port}
        assert listening == {"127.0.0.1"}, listening
    finally:
        client.close()
        cluster.close()


def _worker_settings() -> tuple:
    import dask

    return (dask.config.get("distributed.worker.profile.enabled"),
            dask.config.get("distributed.admin.tick.interval"))


def test_the_local_cluster_runs_no_profiler_and_a_slow_watchdog_tick():
    # What labrig sweep's LocalCluster runs besides the slews: no statistical profiler in the
    # workers, and the event loops' watchdog tick at 1 s (Dask's 20 ms cost the idle cluster a
    # few % of this 2-core machine) — in the workers and in this process's scheduler, whose own
    # configuration is left as it was.
    import dask
    import distributed  # noqa: F401 - its configuration's defaults

    from labrig.sweep.runners import _client

    before = dask.config.get("distributed.admin.tick.interval")
    client, cluster = _client(None, 1)
    try:
        assert set(client.run(_worker_settings).values()) == {(False, "1s")}
        assert cluster.scheduler.periodic_callbacks["tick"].callback_time == 1000
    finally:
        client.close()
        cluster.close()
    assert dask.config.get("distributed.admin.tick.interval") == before
