"""A disk that fills (or fails) mid-run: the rig stops safe and the recording still lands.

What must land (labrig.record.Recorder's promise): every row given before the failure that fits,
the rows and events given after it (the loop's safe row, the `recording_failed` interlock, `safe`),
the end of the Arrow stream and a finalised meta.json naming the cause; no temporary file on any
path; `labrig slew --json` prints its object (exit 2).

Two disks. `FakeDisk` stands in for the filesystem inside labrig.record's writers alone (their
`os` and `open`): a byte budget that every write charges and every truncate, unlink and close of an
unlinked file gives back — writes past the budget are cut short, then refused with ENOSPC — or
an errno at the k-th batch. The real one is a tmpfs of a few hundred KiB mounted by the test
(root only; skipped, with the reason, where mounting is not permitted).
"""

from __future__ import annotations

import builtins
import errno
import json
import math
import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from labrig import config
from labrig.config.sim import nominal_sensors
from labrig.control import design
from labrig.loop import SlewLoop, SlewOptions
from labrig.record import Recorder, RecordingError, durable, load, recorder
from labrig.rig import build_rig

RUN_FILES = {"meta.json", "events.jsonl", "samples.arrows"}
WRITERS = (recorder, durable)         # the modules of labrig.record that write to the disk


class FakeDisk:
    """labrig.record's ``os`` and ``open`` over a filesystem with ``free`` bytes left.

    A write that does not fit writes what fits (a short write, as the kernel does), and the next
    one raises ENOSPC. ``fail_batch=k`` instead raises ``errno_`` for the k-th write to
    samples.arrows after the schema (once, or ``fail_times``). Space comes back on ftruncate,
    unlink, replace and on closing an unlinked file, as on a real filesystem.
    """

    def __init__(self, free: int | None = None, *, fail_batch: int | None = None,
                 errno_: int = errno.ENOSPC, fail_times: int = 1,
                 write_delay_s: float = 0.0) -> None:
        self.free = math.inf if free is None else free
        self.write_delay_s = write_delay_s    # each samples write this much slower (a slow disk)
        self.fail_batch, self.errno, self.fail_left = fail_batch, errno_, fail_times
        self.samples_writes = 0
        self.refused = 0                 # writes refused
        self.first_refusal_bytes = None  # samples.arrows' size when the first write was refused

    # ---- the os module, as labrig.record uses it
    def __getattr__(self, name):
        return getattr(os, name)

    def _is_samples(self, fd: int) -> bool:
        try:
            return os.readlink(f"/proc/self/fd/{fd}").endswith("samples.arrows")
        except OSError:
            return False

    def _refuse(self, fd: int, code: int):
        self.refused += 1
        if self.first_refusal_bytes is None and self._is_samples(fd):
            self.first_refusal_bytes = os.fstat(fd).st_size
        raise OSError(code, os.strerror(code))

    def write(self, fd: int, data) -> int:
        data = memoryview(data).cast("B")
        if self._is_samples(fd) and os.fstat(fd).st_size > 0:
            self.samples_writes += 1
            if self.write_delay_s:
                time.sleep(self.write_delay_s)
            if (self.fail_batch is not None and self.samples_writes >= self.fail_batch
                    and self.fail_left > 0):
                self.fail_left -= 1
                self._refuse(fd, self.errno)
        if self.free <= 0:
            self._refuse(fd, errno.ENOSPC)
        n = int(min(len(data), self.free))
        n = os.write(fd, data[:n])
        self.free -= n
        return n

    def ftruncate(self, fd: int, length: int) -> None:
        before = os.fstat(fd).st_size
        os.ftruncate(fd, length)
        self.free += max(0, before - length)

    def close(self, fd: int) -> None:
        st = os.fstat(fd)
        os.close(fd)
        if st.st_nlink == 0 and stat.S_ISREG(st.st_mode):    # an unlinked file: its space returns
            self.free += st.st_size

    def unlink(self, path) -> None:
        size = os.stat(path).st_size
        os.unlink(path)
        self.free += size

    def replace(self, src, dst) -> None:
        size = os.stat(dst).st_size if os.path.exists(dst) else 0
        os.replace(src, dst)
        self.free += size

    # ---- builtins.open, as labrig.record's meta.json writer uses it
    def open_file(self, path, mode="r", *args, **kw):
        f = builtins.open(path, mode, *args, **kw)
        if "w" not in mode:
            return f
        disk = self

        class Charged:
            def __init__(self):
                self.f = f

            def write(self, text):
                data = text.encode("utf-8") if isinstance(text, str) else bytes(text)
                if len(data) > disk.free:
                    disk.refused += 1
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                disk.free -= len(data)
                return f.write(text)

            def __getattr__(self, name):
                return getattr(f, name)

            def __enter__(self):
                return self

            def __exit__(self, *exc):
                f.close()
                return False

        return Charged()


@pytest.fixture
def disk(monkeypatch):
    def install(**kw) -> FakeDisk:
        d = FakeDisk(**kw)
        for module in WRITERS:
            monkeypatch.setattr(module, "os", d)
        monkeypatch.setattr(durable, "open", d.open_file, raising=False)
        return d
    return install


COLUMNS = {"t_s": "float64", "k": "int64", "ok": "bool"}


def _row(i: int) -> dict:
    return {"t_s": i * 1e-3, "k": i, "ok": i % 2 == 0}


def _no_leftovers(run_dir: Path) -> None:
    assert set(os.listdir(run_dir)) == RUN_FILES    # no .meta.json.tmp, no reserve, nothing else


# ---- the recorder alone -------------------------------------------------------------------------


@pytest.mark.parametrize("background", [False, True])
def test_a_full_disk_mid_recording_keeps_what_fits_and_finalises(tmp_path, disk, background):
    # 1 row = 17 bytes of data; a batch of 100 rows is a ~1.2-KB message. The disk has room for the
    # reserve, meta.json and ~20 batches: the 21st is cut short by the kernel, then refused.
    d = disk()
    rec = Recorder(tmp_path / "run", COLUMNS, {"rig": {"name": "t"}}, flush_every_rows=100,
                   background=background, hold_bytes=50_000)
    d.free = 25_000                                    # what is left once the recording has started
    given, failure, after = 0, None, 0
    while after < 250:                                 # on until 250 rows past the failure's report
        try:
            rec.append(_row(given))
            if background and given % 100 == 99:
                rec.flush()                    # a writer that keeps up, as at 1 kHz in real time
        except RecordingError as exc:
            failure = exc
        given += 1
        after += failure is not None
    assert 1000 < given - after < 3000                 # it filled mid-recording
    try:
        rec.event("interlock", given * 1e-3, interlock="recording_failed", detail=str(failure))
    except RecordingError as exc:
        failure = failure or exc
    rec.append(_row(given))                              # the "safe row", given after the failure
    rec.event("safe", given * 1e-3)
    rec.close(exit_status="recording_failed", exit_code=2, summary={"x": math.nan})
    assert failure is not None and "No space left on device" in str(failure)
    assert "\n" not in str(failure)
    assert d.first_refusal_bytes is not None                 # it did fill mid-run
    run = load(tmp_path / "run")
    m = run.meta
    assert m["finalised"] and m["exit_status"] == "recording_failed" and m["exit_code"] == 2
    assert "No space left on device" in m["recording_error"]
    assert m["summary"] == {"x": None}                       # strict JSON
    # Everything given landed, in order, without a gap (the hold bound was not reached) ...
    n = given + 1
    assert m["lost_rows"] == 0 and not m["truncated"] and run.n_rows == n == m["n_rows"]
    np.testing.assert_array_equal(run["k"], np.arange(n))
    np.testing.assert_array_equal(run["ok"], np.arange(n) % 2 == 0)
    assert [e["name"] for e in run.events] == ["interlock", "safe"]
    _no_leftovers(tmp_path / "run")
    # ... and events.jsonl has them too (they were held and written at close)
    lines = (tmp_path / "run" / "events.jsonl").read_text().splitlines()
    assert [json.loads(x)["name"] for x in lines] == ["interlock", "safe"]


def test_the_hold_is_bounded_and_keeps_the_newest_rows(tmp_path, disk):
    d = disk()
    rec = Recorder(tmp_path / "run", COLUMNS, flush_every_rows=100, hold_bytes=5_000)
    d.free = 0                                             # full from the first batch on
    with pytest.raises(RecordingError, match="No space left"):
        for i in range(100):
            rec.append(_row(i))
    for i in range(100, 3000):                             # reported once: later appends are taken
        rec.append(_row(i))
    rec.close(exit_status="recording_failed", exit_code=2)
    run = load(tmp_path / "run")
    held = run.n_rows
    # ~1.2 KB per 100-row batch: 5000 bytes hold 4 batches; the newest are kept, the rest counted
    assert 0 < held <= 500 and run.meta["lost_rows"] == 3000 - held and run.meta["truncated"]
    np.testing.assert_array_equal(run["k"], np.arange(3000 - held, 3000))
    _no_leftovers(tmp_path / "run")


@pytest.mark.parametrize("code", [errno.EIO, errno.EDQUOT, errno.ENOSPC])
def test_a_write_failing_at_the_kth_batch_is_reported_once_and_nothing_is_lost(
    tmp_path, disk, code
):
    disk(fail_batch=3, errno_=code)
    rec = Recorder(tmp_path / "run", COLUMNS, flush_every_rows=10)
    errors = []
    for i in range(200):
        try:
            rec.append(_row(i))
        except RecordingError as exc:
            errors.append((i, str(exc)))
    rec.event("safe", 0.2)
    rec.close(exit_status="recording_failed", exit_code=2)
    # reported once, by the append that handed over the 3rd batch (rows 20-29)
    assert len(errors) == 1 and errors[0][0] == 29 and os.strerror(code) in errors[0][1]
    run = load(tmp_path / "run")
    assert run.n_rows == 200 and run.meta["lost_rows"] == 0 and not run.meta["truncated"]
    np.testing.assert_array_equal(run["k"], np.arange(200))
    assert os.strerror(code) in run.meta["recording_error"]
    _no_leftovers(tmp_path / "run")


def test_a_failure_never_reported_before_close_is_raised_by_close_and_not_called_ok(tmp_path, disk):
    disk(fail_batch=1)
    rec = Recorder(tmp_path / "run", COLUMNS, flush_every_rows=1000)
    for i in range(10):
        rec.append(_row(i))                                # no batch yet: nothing to fail
    with pytest.raises(RecordingError, match="No space left"):
        rec.close()                                  # the one batch fails at close, lands after
    run = load(tmp_path / "run")
    assert run.meta["exit_status"] == "recording_failed" and run.meta["exit_code"] == 2
    assert run.n_rows == 10
    _no_leftovers(tmp_path / "run")


def test_meta_json_that_cannot_be_written_leaves_no_temporary_file(tmp_path, disk):
    d = disk()
    rec = Recorder(tmp_path / "run", COLUMNS, reserve_bytes=0)
    rec.append(_row(0))
    rec.flush()
    d.free = 100                                 # the end of stream fits, meta.json does not
    with pytest.raises(RecordingError,
                       match=r"meta\.json: write failed: No space left.*not finalised"):
        rec.close()
    _no_leftovers(tmp_path / "run")
    run = load(tmp_path / "run")                 # readable: the start's meta.json and the rows
    assert run.meta["exit_status"] == "incomplete" and run.n_rows == 1


def test_a_disk_too_full_for_the_reserve_refuses_the_recording_at_start(tmp_path, disk):
    d = disk(free=10_000)
    with pytest.raises(RecordingError,
                       match=r"cannot start recording: no room for its \d+-byte reserve"):
        Recorder(tmp_path / "run", COLUMNS)
    assert os.listdir(tmp_path / "run") == []              # what it had made is removed
    assert d.free == 10_000


# ---- a whole slew ------------------------------------------------------------------------------


def _slew(tmp_path, duration=2.0):
    cfg = config.load("steel-beam")
    rig = build_rig(cfg, sim_options=nominal_sensors(cfg.sim))
    opts = SlewOptions(target=cfg.controller.slew_angle, realtime=False, duration=duration,
                       record_dir=tmp_path / "run", record_root=None, install_signals=False,
                       bias_removal=False)
    loop = SlewLoop(rig, design(cfg), opts)
    return loop, loop.run(), rig


def _assert_landed(loop, r, rig, cause: str):
    assert r.exit_code == 2 and r.exit_status == "recording_failed"
    out = rig.sim.outputs                        # at the device: 0 V, amplifier off, brake on
    assert out.armature_v == 0.0 and all(v == 0.0 for v in out.ao) and not out.amplifier_live
    run = load(r.record_dir)
    m = run.meta
    assert m["finalised"] and m["exit_status"] == "recording_failed" and m["exit_code"] == 2
    assert cause in m["recording_error"] and not m["truncated"] and m["lost_rows"] == 0
    # Every row of every tick the loop ran, as the loop itself kept them (its own columns), then
    # the safe row: 0 V, disabled, phase -1.
    ticks = np.asarray(loop._rows["t_s"].values)
    assert 0 < len(ticks) < loop.n_ticks                   # stopped mid-run
    np.testing.assert_array_equal(run["t_s"][:-1], ticks)
    np.testing.assert_array_equal(run["angle_rad"][:-1], np.asarray(loop._rows["angle_rad"].values))
    assert run["phase"][-1] == -1 and run["command_v"][-1] == 0.0 and not run["amp_enabled"][-1]
    names = [e["name"] for e in run.events]
    trip = [e for e in run.events if e["name"] == "interlock"]
    assert len(trip) == 1 and trip[0]["interlock"] == "recording_failed"
    assert cause in trip[0]["detail"]
    assert names[-1] == "safe" and "armed" in names
    assert trip[0]["t_s"] == pytest.approx(ticks[-1])     # stopped in the tick that heard of it
    _no_leftovers(r.record_dir)
    return run


def _fill_after_start(monkeypatch, d: FakeDisk, free: int) -> None:
    """The disk has ``free`` bytes left once the recording has started (the reserve written)."""
    orig = Recorder.__init__

    def start_then_fill(self, *a, **kw):
        orig(self, *a, **kw)
        d.free = free

    monkeypatch.setattr(Recorder, "__init__", start_then_fill)


def test_a_slew_on_a_disk_that_fills_stops_safe_and_lands_its_recording(
    tmp_path, disk, monkeypatch
):
    d = disk()
    _fill_after_start(monkeypatch, d, 100_000)            # ~0.5 s of a steel-beam slew's rows
    loop, r, rig = _slew(tmp_path)
    assert d.first_refusal_bytes is not None and d.refused >= 1
    _assert_landed(loop, r, rig, "No space left on device")


@pytest.mark.parametrize("code", [errno.EIO, errno.EDQUOT])
def test_a_slew_whose_disk_fails_at_the_kth_batch_stops_safe_and_lands(tmp_path, disk, code):
    disk(fail_batch=5, errno_=code)
    loop, r, rig = _slew(tmp_path)
    _assert_landed(loop, r, rig, os.strerror(code))


def test_a_virtual_slew_hears_a_failure_within_two_batches_however_slow_its_writer(
    tmp_path, disk
):
    # 50 ms a batch for the writer thread, ~2 ms of rows a batch for a virtual loop: unbounded,
    # the loop would end its 2 s (20 batches) before the writer reached the failing 5th batch, and
    # hear of it only at close. The recorder of a virtual-time run lets the writer fall at most 2
    # batches behind, so the run stops at the 7th batch's flush (~101 rows a batch).
    d = disk(fail_batch=5, errno_=errno.EIO, write_delay_s=0.05)
    loop, r, rig = _slew(tmp_path)
    _assert_landed(loop, r, rig, os.strerror(errno.EIO))
    assert d.refused == 1 and len(loop._rows["t_s"]) <= 7 * 102


def _refuse_nan(token):
    raise ValueError(f"not JSON: {token}")


def test_labrig_slew_json_on_a_full_disk_prints_its_object_exit_2(
    tmp_path, disk, capsys, monkeypatch
):
    from labrig.cli import main

    _fill_after_start(monkeypatch, disk(), 60_000)
    code = main(["slew", "--rig", "steel-beam", "--virtual", "--duration", "2",
                 "--record", str(tmp_path), "--json"])
    out = capsys.readouterr().out
    obj = json.loads(out, parse_constant=_refuse_nan)      # strict JSON: NaN/Infinity refused
    assert code == 2 and obj["exit_status"] == "recording_failed" and obj["exit_code"] == 2
    assert obj["interlocks"] == ["recording_failed"]
    assert not any("could not be finalised" in w for w in obj["warnings"])
    run = load(obj["record_dir"])
    assert run.meta["exit_status"] == "recording_failed" and run["phase"][-1] == -1
    _no_leftovers(Path(obj["record_dir"]))


# ---- a real full disk --------------------------------------------------------------------------


def test_the_reserve_is_real_space_on_the_recordings_filesystem_and_given_back(tiny_tmpfs):
    root = tiny_tmpfs(16 << 20)
    free = lambda: os.statvfs(root).f_bavail * os.statvfs(root).f_frsize  # noqa: E731
    before = free()
    rec = Recorder(root / "run", COLUMNS, reserve_bytes=8 << 20)
    assert before - free() >= 8 << 20                      # written for real
    assert set(os.listdir(root / "run")) == RUN_FILES  # unlinked at once: nothing to leave behind
    rec.close()
    assert before - free() < 64 << 10                      # given back at close


def test_a_slew_on_a_real_tmpfs_that_fills_lands_its_recording(tiny_tmpfs):
    # The recorder's reserve (about 1.3 MB by default) plus ~200 KB: a 2-s slew (~430 KB) fills it.
    probe = Recorder.HOLD_BYTES + Recorder.META_ROOM + 64 * 1024
    root = tiny_tmpfs(probe + 200 * 1024)
    loop, r, rig = _slew(root)
    run = _assert_landed(loop, r, rig, "No space left on device")
    assert run.n_rows > 100


def test_labrig_slew_json_on_a_real_full_tmpfs_in_a_child_process(tiny_tmpfs):
    root = tiny_tmpfs(Recorder.HOLD_BYTES + Recorder.META_ROOM + 64 * 1024 + 150 * 1024)
    done = subprocess.run([sys.executable, "-m", "labrig.cli", "slew", "--rig", "steel-beam",
                           "--virtual", "--duration", "3", "--record", str(root), "--json"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    obj = json.loads(done.stdout, parse_constant=_refuse_nan)
    assert obj["exit_status"] == "recording_failed"
    run = load(obj["record_dir"])
    assert run.meta["finalised"] and run.meta["exit_status"] == "recording_failed"
    assert run["phase"][-1] == -1 and [e["name"] for e in run.events][-1] == "safe"
    _no_leftovers(Path(obj["record_dir"]))
