"""labrig.live (rerun streaming) and labrig view (replay): no viewer, .rrd files read back with
rerun's reader."""

import json
import os
import socket
import time

import numpy as np
import pytest

from labrig import config
from labrig.config.sim import nominal_sensors
from labrig.control import design
from labrig.errors import BadInput
from labrig.live import LiveStream, default_sink, entity_paths, parse_sink, read_rrd
from labrig.loop import SlewLoop, SlewOptions
from labrig.replay import replay
from labrig.rig import build_rig

# labrig.live imports rerun only when it streams, so the imports above need no rerun; without it
# the whole module is skipped.
rr = pytest.importorskip("rerun")


@pytest.fixture(autouse=True)
def _strict():
    old = rr.strict_mode()
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(old)


def _clean_sim(cfg):
    return nominal_sensors(cfg.sim)


def _slew(stream=None, *, clean=False, on_tick=None, record_dir=None, duration=None):
    cfg = config.load("steel-beam")
    rig = build_rig(cfg, sim_options=_clean_sim(cfg)) if clean else build_rig(cfg)
    opts = SlewOptions(target=cfg.controller.slew_angle, realtime=False, record_root=None,
                       record_dir=record_dir, install_signals=False, stream=stream,
                       on_tick=on_tick, duration=duration)
    loop = SlewLoop(rig, design(cfg), opts)
    if stream is not None:
        stream.watch_events(loop.events)
    return loop, loop.run()


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_parse_sink_and_default():
    assert parse_sink("off") == ("off", None)
    assert parse_sink("save=a.rrd") == ("save", "a.rrd")
    assert parse_sink("connect") == ("connect", None)
    assert parse_sink("connect=rerun+http://127.0.0.1:9/proxy") == (
        "connect", "rerun+http://127.0.0.1:9/proxy")
    assert parse_sink("serve=9999") == ("serve", "9999")
    for bad in ("nope", "save", "serve=x", "connect=http://x", "spawn=1"):
        with pytest.raises(BadInput):
            parse_sink(bad)
    assert default_sink({"CI": "true", "DISPLAY": ":0"}) == "off"
    assert default_sink({}) in ("off", "spawn")


def test_streamed_slew_has_every_entity_one_row_per_sample_and_replays_the_same(tmp_path):
    cfg = config.load("steel-beam")
    live = LiveStream(cfg, f"save={tmp_path / 'live.rrd'}")
    loop, res = _slew(live, record_dir=tmp_path / "run")
    drops = live.close()
    assert (res.exit_code == 0 and drops == 0 and res.summary["stream_drops"] == 0
            and not live.warnings)
    from labrig.record import load

    run = load(tmp_path / "run")
    n = run.n_rows
    got = read_rrd(tmp_path / "live.rrd")
    assert set(entity_paths(cfg.n_gauges)) <= set(got)
    width = {"/angle": 2, "/strain": cfg.n_gauges, "/command": 2, "/limits": 2, "/status": 3,
             "/timing": 2}
    for path, m in width.items():
        s = got[path]
        assert s["values"].shape == (n, m), path                  # one row per sample, none dropped
        np.testing.assert_array_equal(s["tick"], run["tick"])
        np.testing.assert_allclose(np.diff(s["time"][:-1]), 1e-3, atol=1e-9)   # 1 kHz
    np.testing.assert_array_equal(got["/angle"]["values"][:, 0], run["angle_rad"])
    np.testing.assert_array_equal(got["/angle"]["values"][:, 1], run["target_rad"])
    np.testing.assert_array_equal(got["/strain"]["values"][:, 2], run["strain_2"])
    np.testing.assert_array_equal(got["/command"]["values"][:, 0], run["command_v"])
    np.testing.assert_array_equal(got["/limits"]["values"],
                                  np.stack([run["limit_low"], run["limit_high"]], 1))
    np.testing.assert_allclose(got["/timing"]["values"][:, 1], run["compute_s"] * 1e6)
    beam_ticks = got["/beam/shape"]["tick"]
    # 50 Hz
    assert np.all(beam_ticks % 20 == 0) and len(beam_ticks) == np.sum(run["tick"] % 20 == 0)
    assert got["/beam/shape"]["values"].shape[1:] == (41, 2)
    assert any(t.startswith("armed") for t in got["/events"]["values"])
    assert any(t.startswith("safe") for t in got["/events"]["values"])

    # labrig view: the replay of the recording carries the same series
    replay(tmp_path / "run", f"save={tmp_path / 'replay.rrd'}")
    again = read_rrd(tmp_path / "replay.rrd")
    assert set(again) == set(got)
    for path, s in got.items():
        r = again[path]
        if isinstance(s["values"], list):
            assert r["values"] == s["values"], path
        else:
            np.testing.assert_array_equal(r["values"], s["values"], err_msg=path)
            np.testing.assert_array_equal(r["tick"], s["tick"], err_msg=path)
        np.testing.assert_allclose(r["time"], s["time"], atol=1e-9, err_msg=path)


def test_reconstructed_tip_deflection_matches_the_truth(tmp_path):
    cfg = config.load("steel-beam")
    truth = []
    live = LiveStream(cfg, f"save={tmp_path / 'live.rrd'}")
    _, res = _slew(live, clean=True,
                   on_tick=lambda loop, tick: truth.append(loop.rig.sim.truth().tip_deflection))
    assert live.close() == 0 and res.exit_code == 0
    tip = read_rrd(tmp_path / "live.rrd")["/beam/tip_deflection"]
    true = np.asarray(truth)
    peak = np.max(np.abs(true))
    assert peak > 0.05                                            # the beam really bends (m)
    k = tip["tick"][tip["tick"] + 1 < len(true)]
    est = tip["values"][: len(k)]
    # truth collected before the read of tick k+1 is the state the sample of tick k saw
    err = np.max(np.abs(est - true[k + 1]))
    assert err < 0.05 * peak, (err, peak)


def _listen_addrs(port):
    """The local addresses (hex, as /proc/net/tcp{,6} give them) with a socket listening on port."""
    listening = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            addr, p = f[1].rsplit(":", 1)
            if int(p, 16) == port and f[3] == "0A":          # LISTEN
                listening.append(addr)
    return listening


def _assert_loopback_only(port, what):
    listening = _listen_addrs(port)
    assert listening, f"{what} is not listening"
    assert all(a == "0100007F" for a in listening), listening   # 127.0.0.1, never 0.0.0.0 / ::


def test_serve_listens_on_loopback_only_and_says_where(tmp_path, capfd):
    cfg = config.load("steel-beam")
    port = _free_port()
    live = LiveStream(cfg, f"serve={port}")
    try:
        deadline = time.monotonic() + 10
        while not live._live and time.monotonic() < deadline and not live.warnings:
            time.sleep(0.02)
        assert live._live, live.warnings
        _assert_loopback_only(port, "the gRPC server")
        socket.create_connection(("127.0.0.1", port), timeout=1).close()
    finally:
        live.close()
    # the streaming process said where to connect, once, after its server listened
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    lines = [ln for ln in capfd.readouterr().err.splitlines() if url in ln]
    assert lines == [f"live view served at {url}: open it with  rerun {url}"]


def test_unreachable_viewer_never_changes_the_run(tmp_path):
    cfg = config.load("steel-beam")
    said = []
    live = LiveStream(cfg, f"connect=rerun+http://127.0.0.1:{_free_port()}/proxy", warn=said.append)
    t0 = time.monotonic()
    _, with_viewer = _slew(live, duration=2.0)
    took = time.monotonic() - t0
    live.close()
    _, without = _slew(None, duration=2.0)
    assert with_viewer.exit_code == without.exit_code == 0
    assert (json.dumps(with_viewer.summary, sort_keys=True)
            == json.dumps(without.summary, sort_keys=True))
    assert len(said) == 1 and "not reachable" in said[0]              # warned once
    assert took < 30


def _row(cfg, i):
    """A row with every column the live view streams (values: the row number)."""
    from labrig.live import stream_keys

    return {k: float(i) * 1e-3 if k == "t_s" else float(i) for k in stream_keys(cfg)}


def test_off_and_full_queue_drop_oldest_for_the_viewer_only(tmp_path):
    cfg = config.load("steel-beam")
    off = LiveStream(cfg, "off")
    off.put_nowait({"t_s": 0.0})
    assert off.close() == 0 and off._thread is None
    # a queue of 10 rows with a streaming thread that never wakes in time: the oldest are dropped
    live = LiveStream(cfg, f"save={tmp_path / 'q.rrd'}", queue_size=10, flush_hz=0.01)
    for i in range(25):
        live.put_nowait(_row(cfg, i))
    assert live.drops == 15
    assert live.close() == 15 and not live.warnings
    got = read_rrd(tmp_path / "q.rrd")
    np.testing.assert_array_equal(got["/angle"]["tick"], np.arange(15, 25))       # the newest ten
    np.testing.assert_array_equal(got["/angle"]["values"][:, 0], np.arange(15, 25))


def test_put_nowait_never_raises_and_the_ring_hands_out_every_row_across_its_end(tmp_path):
    """Rows written across the end of the ring come out whole and in order; a row that lacks a
    streamed column (or holds a non-number) is streamed with NaN there, the run is not disturbed."""
    cfg = config.load("steel-beam")
    live = LiveStream(cfg, f"save={tmp_path / 'r.rrd'}", queue_size=8, flush_hz=0.01)
    for i in range(5):
        live.put_nowait(_row(cfg, i))
    first = live._ring.take(True)                                  # as the streamer takes them
    np.testing.assert_array_equal(first["tick"], np.arange(5))
    bad = _row(cfg, 5)
    del bad["target_rad"]
    bad["dac_v"] = "x"
    live.put_nowait(bad)
    for i in range(6, 12):                                         # slots 6, 7, 0, 1, 2, 3
        live.put_nowait(_row(cfg, i))
    cols = live._ring.take(True)
    np.testing.assert_array_equal(cols["tick"], np.arange(5, 12))
    np.testing.assert_array_equal(cols["angle_rad"], np.arange(5, 12))
    assert np.isnan(cols["target_rad"][0]) and np.isnan(cols["dac_v"][0])
    np.testing.assert_array_equal(cols["target_rad"][1:], np.arange(6, 12))
    for i in range(12, 15):                                        # these go through the streamer
        live.put_nowait(_row(cfg, i))
    assert live.close() == 0 and not live.warnings
    np.testing.assert_array_equal(read_rrd(tmp_path / "r.rrd")["/angle"]["tick"], np.arange(12, 15))


def test_the_streaming_process_exits_with_the_loops_process(tmp_path):
    """A killed loop (kill -9) leaves no streaming process behind."""
    import subprocess
    import sys

    code = (
        "import sys, time\n"
        "from labrig import config\n"
        "from labrig.live import LiveStream\n"
        "live = LiveStream(config.load('steel-beam'), sys.argv[1])\n"
        "t = time.monotonic()\n"
        "while not live._live and time.monotonic() - t < 60: time.sleep(0.05)\n"
        "print(live._child.pid, flush=True)\n"
        "time.sleep(60)\n"
    )
    p = subprocess.Popen([sys.executable, "-c", code, f"save={tmp_path / 'k.rrd'}"],
                         stdout=subprocess.PIPE, text=True)
    try:
        child = int(p.stdout.readline())
        p.kill()
        p.wait(timeout=10)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                os.kill(child, 0)
            except ProcessLookupError:
                break
            time.sleep(0.05)
        else:
            pytest.fail("the streaming process outlived the loop's")
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        p.stdout.close()


def test_a_callers_own_recording_is_streamed_by_a_thread_with_the_same_series(tmp_path):
    """recording=: a memory sink in this process (no child process), the same rows and entities."""
    cfg = config.load("steel-beam")
    rec = rr.RecordingStream("labrig")
    mem = rec.memory_recording()
    live = LiveStream(cfg, recording=rec)
    assert not live.process
    loop, res = _slew(live, duration=0.5, record_dir=tmp_path / "run")
    assert live.close() == 0 and res.exit_code == 0 and not live.warnings
    path = tmp_path / "mem.rrd"
    path.write_bytes(mem.drain_as_bytes())
    got = read_rrd(path)
    assert set(entity_paths(cfg.n_gauges)) <= set(got)
    from labrig.record import load

    run = load(tmp_path / "run")
    np.testing.assert_array_equal(got["/angle"]["tick"], run["tick"])      # every row, none dropped
    np.testing.assert_array_equal(got["/command"]["values"][:, 0], run["command_v"])
    assert live.pieces > 0


def test_arrow_columns_are_the_arrays_reruns_own_builders_make():
    """The streamer builds its arrow columns directly (labrig.live.ArrowColumns); they must be the
    very arrays (types, nullability, offsets, values) of rr.Scalars.columns and
    rr.LineStrips2D.columns(...).partition, with the same descriptors."""
    from labrig.live import ArrowColumns

    cols = ArrowColumns(rr)
    rng = np.random.default_rng(3)
    for v in (rng.normal(size=(7, 3)), rng.normal(size=(5, 1)), rng.normal(size=(1, 2))):
        (mine,) = cols.scalars(v)
        (ref,) = list(rr.Scalars.columns(scalars=v))
        assert mine.component_descriptor() == ref.component_descriptor()
        assert mine.as_arrow_array().type == ref.as_arrow_array().type
        assert mine.as_arrow_array().equals(ref.as_arrow_array())
    tip = rng.normal(size=4)
    (mine,) = cols.scalars(tip[:, None])
    assert mine.as_arrow_array().equals(list(rr.Scalars.columns(scalars=tip))[0].as_arrow_array())
    for k in (1, 6):
        pts = rng.normal(size=(k, 41, 2))
        (mine,) = cols.strips(pts)
        (ref,) = list(rr.LineStrips2D.columns(strips=pts).partition([1] * k))
        assert mine.component_descriptor() == ref.component_descriptor()
        assert mine.as_arrow_array().type == ref.as_arrow_array().type
        assert mine.as_arrow_array().equals(ref.as_arrow_array())
        assert len(mine.as_arrow_array()) == k


# ---------------------------------------------------------------- the spawned viewer, labrig view


def _settled(path, quiet_s=0.5, timeout=30.0):
    """Wait until the viewer's --save file exists and has stopped growing (a viewer on a busy
    machine may still be taking the stream when the command that sent it has returned)."""
    t_end, last, since = time.monotonic() + timeout, -1, time.monotonic()
    while time.monotonic() < t_end:
        size = path.stat().st_size if path.exists() else -1
        if size != last:
            last, since = size, time.monotonic()
        elif size > 0 and time.monotonic() - since >= quiet_s:
            return
        time.sleep(0.05)


def _stop(proc, saved=None):
    import signal

    if saved is not None and proc.poll() is None:
        _settled(saved)
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except Exception:                                  # noqa: BLE001
            proc.kill()
            proc.wait()


def test_the_spawned_viewer_is_reruns_own_bound_to_loopback():
    """The command line spawn starts, checked without starting a viewer: rerun's own CLI (asked
    only its version), its server bound to 127.0.0.1, never 0.0.0.0 (the viewer's default)."""
    import subprocess

    from labrig.live import viewer_command

    cmd = viewer_command(9876)
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1" and cmd[cmd.index("--port") + 1] == "9876"
    assert not {"0.0.0.0", "::", "--serve-web", "--web-viewer"} & set(cmd)
    version = subprocess.run([cmd[0], "--version"], capture_output=True, text=True,
                             timeout=30).stdout
    assert version.startswith(f"rerun-cli {rr.__version__} ")


def _read_viewer_file(path):
    """An .rrd the viewer's --save wrote: it ends without the footer a FileSink writes (the viewer
    was stopped by a signal), which rerun's reader warns about and reads past."""
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        return read_rrd(path)


def _headless(monkeypatch, tmp_path, port):
    """spawn's own command line and its real viewer binary, with a file in place of the window
    (the viewer's --save: it listens and receives exactly as with a display)."""
    from labrig.live import viewer

    real = viewer.viewer_command
    saved = tmp_path / "viewer.rrd"
    monkeypatch.setattr(viewer, "VIEWER_PORT", port)
    monkeypatch.setattr(viewer, "viewer_command",
                        lambda p=None, executable=None: real(p) + ["--save", str(saved)])
    n_before = len(viewer._viewers)
    return saved, lambda: viewer._viewers[n_before:]


def test_a_spawned_viewer_listens_on_loopback_only_and_gets_the_live_stream(tmp_path, monkeypatch):
    from labrig.record import load

    port = _free_port()
    saved, spawned = _headless(monkeypatch, tmp_path, port)
    cfg = config.load("steel-beam")
    live = LiveStream(cfg, "spawn")
    try:
        (viewer,) = spawned()          # started before the run, by labrig itself
        _, res = _slew(live, duration=0.4, record_dir=tmp_path / "run")
        assert live.close() == 0 and res.exit_code == 0 and not live.warnings
        _assert_loopback_only(port, "the spawned viewer")
    finally:
        for proc in spawned():
            _stop(proc, saved)
    run = load(tmp_path / "run")
    got = _read_viewer_file(saved)
    np.testing.assert_array_equal(got["/angle"]["tick"], run["tick"])
    np.testing.assert_array_equal(got["/angle"]["values"][:, 0], run["angle_rad"])


def test_view_spawns_a_loopback_viewer_where_there_is_a_display(tmp_path, monkeypatch):
    from labrig.cli import main
    from labrig.record import load

    _slew(None, duration=0.3, record_dir=tmp_path / "run")
    port = _free_port()
    saved, spawned = _headless(monkeypatch, tmp_path, port)
    monkeypatch.setenv("DISPLAY", ":0")
    try:
        assert main(["view", str(tmp_path / "run")]) == 0
        (viewer,) = spawned()
        _assert_loopback_only(port, "the spawned viewer")
    finally:
        for proc in spawned():
            _stop(proc, saved)
    np.testing.assert_array_equal(_read_viewer_file(saved)["/angle"]["values"][:, 0],
                                  load(tmp_path / "run")["angle_rad"])


def test_view_without_a_display_or_with_a_bad_file_is_one_line_before_the_replay(
        tmp_path, monkeypatch, capsys):
    import labrig.commands.view
    import labrig.live.viewer
    from labrig.cli import main

    _slew(None, duration=0.2, record_dir=tmp_path / "run")
    run = str(tmp_path / "run")

    def refuse(*a, **k):
        raise AssertionError("replayed, or a viewer started, despite the bad environment")

    monkeypatch.setattr(labrig.commands.view, "replay", refuse)
    monkeypatch.setattr(labrig.live.viewer, "_spawn_viewer", refuse)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    holder = socket.socket()
    holder.bind(("127.0.0.1", 0))
    holder.listen()
    busy = holder.getsockname()[1]
    cases = [
        ([run], "labrig view: no display to open a viewer on (DISPLAY and WAYLAND_DISPLAY are "
                "unset); use --save FILE.rrd, or --serve[=PORT]"),
        ([run, "--save", "/nonexistent/x.rrd"],
         "labrig view: --save /nonexistent/x.rrd: the directory /nonexistent does not exist"),
        ([run, "--save", str(tmp_path)], "is a directory, not a file"),
        ([run, f"--serve={busy}"],
         f"labrig view: --serve={busy}: cannot listen on 127.0.0.1:{busy}: Address already in use"),
        ([run, "--serve=0"], "needs a port number 1-65535, got '0'"),
        ([run, "--serve", "--save", "x.rrd"], "--save and --serve cannot be combined"),
    ]
    with holder:
        for argv, needle in cases:
            assert main(["view", *argv]) == 2, argv
            err = capsys.readouterr().err
            assert needle in err and err.count("\n") == 1 and "Traceback" not in err, (argv, err)


def test_view_serve_holds_the_replay_on_loopback_for_a_viewer_until_ctrl_c(tmp_path):
    """``labrig view RUN --serve=PORT`` with no display: it prints the URL, listens on 127.0.0.1
    only, a viewer started by hand receives the run (here rerun's binary saving to a file), and
    Ctrl-C ends it with exit 130."""
    import signal
    import subprocess
    import sys

    from labrig.live import viewer_command
    from labrig.record import load

    _slew(None, duration=0.3, record_dir=tmp_path / "run")
    run = load(tmp_path / "run")
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    view = subprocess.Popen([sys.executable, "-m", "labrig.cli", "view", str(tmp_path / "run"),
                             f"--serve={port}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    client = None
    try:
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        line = view.stderr.readline()
        assert line.strip() == (f"serving {run.n_rows} rows of {tmp_path / 'run'} at {url}: "
                                f"open it with  rerun {url}  (Ctrl-C ends)")
        _assert_loopback_only(port, "labrig view --serve")
        saved = tmp_path / "client.rrd"
        cmd = viewer_command(_free_port())
        client = subprocess.Popen([*cmd[:cmd.index("--memory-limit")], "--save", str(saved), url],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                  env={**env, "RERUN_APP_ONLY": "true"})
        got, deadline = None, time.monotonic() + 60
        while time.monotonic() < deadline:                 # until the client has every row
            try:
                got = _read_viewer_file(saved)
                if len(got.get("/angle", {}).get("values", [])) == run.n_rows:
                    break
            except Exception:  # noqa: BLE001 - not written yet, or mid-write
                pass
            time.sleep(0.2)
        np.testing.assert_array_equal(got["/angle"]["values"][:, 0], run["angle_rad"])
        np.testing.assert_array_equal(got["/angle"]["tick"], run["tick"])
        view.send_signal(signal.SIGINT)
        assert view.wait(timeout=30) == 130
        assert view.stderr.read().strip() == "interrupted"
    finally:
        for proc in (view, client):
            if proc is not None:
                _stop(proc)
        view.stderr.close()
