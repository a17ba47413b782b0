"""labrig.live (rerun streaming) and labrig view (replay): no viewer, .rrd files read back with rerun's reader."""

import json
import os
import socket
import time

import numpy as np
import pytest

rr = pytest.importorskip("rerun")

from labrig import config  # noqa: E402
from labrig.control import design  # noqa: E402
from labrig.errors import BadInput  # noqa: E402
from labrig.live import LiveStream, default_sink, entity_paths, parse_sink, read_rrd  # noqa: E402
from labrig.loop import SlewLoop, SlewOptions  # noqa: E402
from labrig.rig import build_rig
from labrig.sim.config import nominal_sensors  # noqa: E402
from labrig.view_cmd import replay  # noqa: E402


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
    opts = SlewOptions(target=cfg.controller.slew_angle, realtime=False, record_root=None, record_dir=record_dir,
                       install_signals=False, stream=stream, on_tick=on_tick, duration=duration)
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
    assert parse_sink("connect=rerun+http://127.0.0.1:9/proxy") == ("connect", "rerun+http://127.0.0.1:9/proxy")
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
    assert res.exit_code == 0 and drops == 0 and res.summary["stream_drops"] == 0 and not live.warnings
    from labrig.record import load

    run = load(tmp_path / "run")
    n = run.n_rows
    got = read_rrd(tmp_path / "live.rrd")
    assert set(entity_paths(cfg.n_gauges)) <= set(got)
    width = {"/angle": 2, "/strain": cfg.n_gauges, "/command": 2, "/limits": 2, "/status": 3, "/timing": 2}
    for path, m in width.items():
        s = got[path]
        assert s["values"].shape == (n, m), path                  # one row per sample, none dropped
        np.testing.assert_array_equal(s["tick"], run["tick"])
        np.testing.assert_allclose(np.diff(s["time"][:-1]), 1e-3, atol=1e-9)   # 1 kHz
    np.testing.assert_array_equal(got["/angle"]["values"][:, 0], run["angle_rad"])
    np.testing.assert_array_equal(got["/angle"]["values"][:, 1], run["target_rad"])
    np.testing.assert_array_equal(got["/strain"]["values"][:, 2], run["strain_2"])
    np.testing.assert_array_equal(got["/command"]["values"][:, 0], run["command_v"])
    np.testing.assert_array_equal(got["/limits"]["values"], np.stack([run["limit_low"], run["limit_high"]], 1))
    np.testing.assert_allclose(got["/timing"]["values"][:, 1], run["compute_s"] * 1e6)
    beam_ticks = got["/beam/shape"]["tick"]
    assert np.all(beam_ticks % 20 == 0) and len(beam_ticks) == np.sum(run["tick"] % 20 == 0)   # 50 Hz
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
    _, res = _slew(live, clean=True, on_tick=lambda loop, tick: truth.append(loop.rig.sim.truth().tip_deflection))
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


def test_serve_listens_on_loopback_only(tmp_path):
    cfg = config.load("steel-beam")
    port = _free_port()
    live = LiveStream(cfg, f"serve={port}")
    try:
        deadline = time.monotonic() + 10
        while not live._live and time.monotonic() < deadline and not live.warnings:
            time.sleep(0.02)
        assert live._live, live.warnings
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
        assert listening, "the gRPC server is not listening"
        assert all(a == "0100007F" for a in listening), listening   # 127.0.0.1, never 0.0.0.0 / ::
        socket.create_connection(("127.0.0.1", port), timeout=1).close()
    finally:
        live.close()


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
    assert json.dumps(with_viewer.summary, sort_keys=True) == json.dumps(without.summary, sort_keys=True)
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
    from labrig.live import _take

    cfg = config.load("steel-beam")
    live = LiveStream(cfg, f"save={tmp_path / 'r.rrd'}", queue_size=8, flush_hz=0.01)
    for i in range(5):
        live.put_nowait(_row(cfg, i))
    first = _take(live._hdr, live._ring, live.keys, True)          # as the streamer takes them
    np.testing.assert_array_equal(first["tick"], np.arange(5))
    bad = _row(cfg, 5)
    del bad["target_rad"]
    bad["dac_v"] = "x"
    live.put_nowait(bad)
    for i in range(6, 12):                                         # slots 6, 7, 0, 1, 2, 3
        live.put_nowait(_row(cfg, i))
    cols = _take(live._hdr, live._ring, live.keys, True)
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
        "print(live._proc.pid, flush=True)\n"
        "time.sleep(60)\n"
    )
    p = subprocess.Popen([sys.executable, "-c", code, f"save={tmp_path / 'k.rrd'}"], stdout=subprocess.PIPE,
                         text=True)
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
