"""Live view of a run in rerun (rerun-sdk 0.41): a streamer that never blocks the loop.

The loop hands each recorded row to :meth:`LiveStream.put_nowait` (its streamed values copied
into a ring of preallocated numpy columns: O(1), never raises, never waits). A streaming thread
wakes ``flush_hz`` times a second, takes every queued row as column slices and sends them with
``send_columns`` and explicit time columns (rerun's ``set_time`` is per thread, so none is used),
in short pieces fitted into the loop's sleep (see :class:`LiveStream`: the thread shares the GIL
with the loop). When the ring is full the *oldest* rows are overwritten — dropped for the viewer
only: the recording is written by the loop itself — and counted (:attr:`LiveStream.drops`).

Sinks (``--rerun``): ``spawn`` · ``connect[=URL]`` · ``serve[=PORT]`` (gRPC server bound to
127.0.0.1 only) · ``save=FILE.rrd`` · ``off``. A viewer that cannot be reached (or a sink that
fails) is warned about once and the rows are then discarded; the run goes on unchanged. What a
sink needs of the machine — a display for ``spawn``, a writable file for ``save``, a free port
for ``serve`` — is checked before the run (:func:`check_sink`: one line, exit 2). ``spawn``
starts rerun's viewer itself (:func:`viewer_command`), its server bound to 127.0.0.1: ``rr.spawn``
starts it with the viewer's default bind, 0.0.0.0, and blocks until it listens.

Entity paths (timelines ``time``: t_s as a duration, ``tick``: the loop tick):

==========================  =================================================================  ========
entity                      series (Scalars: one column per series, named by SeriesLines)       rate
==========================  =================================================================  ========
/angle                      [measured θ, target], rad                                           every row
/strain                     [gauge 0 .. gauge n−1] surface strain                               every row
/command                    [e_a (armature V), DAC (V)] + [u (MU), the torque-shaping state]   every row
                            when torque shaping is on
/limits                     [low, high] limit switch tripped (0/1)                              every row
/status                     [amp enabled (0/1), phase code (−1: final safe row), overrun 0/1]   every row
/timing                     [period error = period − 1/rate, compute time], µs                  every row
/events                     TextLog: interlocks (ERROR), warnings (WARN), armed/safe (INFO)     as they come
/beam/shape                 LineStrips2D: the deflected beam (x, y), m, rotated by θ            beam_hz
/beam/tip_deflection        reconstructed tip deflection y(ℓ), m                                beam_hz
==========================  =================================================================  ========

The beam is reconstructed by a modal filter: the strain rows of Ĉ (Eq. 26, with e_k = c_s ε_k)
are solved for q_1..q_n by least squares, y(x) = Σ q_i φ_i(x), and the line (x, y(x)) is drawn
rotated by the measured θ. Beam rows are the rows whose tick is a multiple of
round(rate_hz / beam_hz) (50 Hz at 1 kHz by default), so a replay draws exactly the same frames.
"""

from __future__ import annotations

import collections
import math
import os
import socket
import sys
import threading
import time
from typing import Any, Callable, Iterable
from urllib.parse import urlparse

import numpy as np

from labrig.errors import BadInput

SINKS = ("spawn", "connect", "serve", "save", "off")
LOOPBACK = "127.0.0.1"
DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
DEFAULT_SERVE_PORT = 9876
VIEWER_PORT = 9876         # a spawned viewer's port (an already listening viewer there is reused)
VIEWER_START_S = 10.0      # how long a spawned viewer (or a server) may take to listen
APP_ID = "labrig"
GATE_NEED_S = 2e-4         # first guess of a streaming piece's CPU time (then: the recent ones')
GATE_MARGIN_S = 3e-5
GATE_NEED_MAX_S = 6e-4     # never ask the loop for a longer gap than this
GATE_IDLE_S = 5e-3         # no row for this long: no loop is feeding, stop waiting
GATE_MAX_S = 5e-2          # a piece waits at most this long for a gap
CHILD_START_S = 60.0       # close() waits this long for a streaming process still starting up
_now = time.perf_counter


def has_display(env: dict | None = None) -> bool:
    """Whether a viewer window can open: on Linux, DISPLAY or WAYLAND_DISPLAY is set."""
    env = os.environ if env is None else env
    return not sys.platform.startswith("linux") or bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))


def default_sink(env: dict | None = None) -> str:
    """``off`` in CI or where there is no display; ``spawn`` otherwise."""
    env = os.environ if env is None else env
    if env.get("CI") or not has_display(env):
        return "off"
    return "spawn"


def sink_kind(spec: str | None, env: dict | None = None) -> str:
    """The kind of sink a ``--rerun`` value (None: the default) names."""
    return parse_sink(default_sink(env) if spec is None else spec)[0]


def parse_sink(spec: str) -> tuple[str, str | None]:
    """``"connect=URL"`` → ("connect", "URL"); raises BadInput on an unknown sink."""
    kind, sep, arg = str(spec).partition("=")
    kind = kind.strip().lower()
    if kind not in SINKS:
        raise BadInput(f"--rerun: unknown sink {spec!r} (one of spawn, connect[=URL], serve[=PORT], save=FILE.rrd, off)")
    arg = arg.strip() if sep else None
    if kind == "save" and not arg:
        raise BadInput("--rerun save needs a file: save=FILE.rrd")
    if kind in ("spawn", "off") and arg:
        raise BadInput(f"--rerun {kind} takes no argument, got {spec!r}")
    if kind == "serve" and arg is not None:
        if not arg.isdigit() or not 0 < int(arg) < 65536:
            raise BadInput(f"--rerun serve=PORT needs a port number, got {arg!r}")
    if kind == "connect" and arg is not None:
        u = urlparse(arg)
        if u.scheme not in ("rerun", "rerun+http", "rerun+https") or not u.hostname:
            raise BadInput(f"--rerun connect=URL needs a rerun URL like {DEFAULT_CONNECT_URL}, got {arg!r}")
    return kind, arg


def check_sink(spec: str | None, *, who: str = "--rerun", env: dict | None = None) -> tuple[str, str | None]:
    """The sink a ``--rerun`` value resolves to, with what it needs of the machine checked before
    a run: a display for spawn, a file that can be written for save, a free 127.0.0.1 port for
    serve. Raises BadInput (one line starting with ``who``)."""
    kind, arg = parse_sink(default_sink(env) if spec is None else spec)
    if kind == "spawn" and not has_display(env):
        raise BadInput(f"{who} spawn: no display to open a viewer on (DISPLAY and WAYLAND_DISPLAY are unset); "
                       "use save=FILE.rrd, or serve[=PORT] and a viewer where there is a display")
    if kind == "save":
        check_writable_file(arg, who=f"{who} save")
    if kind == "serve":
        check_port_free(int(arg) if arg else DEFAULT_SERVE_PORT, who=f"{who} serve")
    return kind, arg


def check_writable_file(path, *, who: str) -> None:
    """Refuse (BadInput, one line) a file that cannot be written: its directory missing, a
    directory in its place, no permission. Tried for real (opened, then the probe removed), not by
    the permission bits, which root passes; an existing file is opened without truncating it."""
    from labrig.record import shown_path

    p = os.fspath(path)
    shown = f"{who} {shown_path(p)}"
    if os.path.isdir(p):
        raise BadInput(f"{shown}: is a directory, not a file")
    parent = os.path.dirname(p) or "."
    if not os.path.isdir(parent):
        why = "is not a directory" if os.path.lexists(parent) else "does not exist"
        raise BadInput(f"{shown}: the directory {shown_path(parent)} {why}")
    try:
        if os.path.lexists(p):
            os.close(os.open(p, os.O_WRONLY | os.O_APPEND))
        else:
            os.close(os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644))
            os.unlink(p)
    except OSError as exc:
        raise BadInput(f"{shown}: cannot be written: {exc.strerror}") from None


def check_port_free(port: int, *, who: str) -> None:
    """Refuse (BadInput, one line) a port that a server cannot listen on at 127.0.0.1 (in use,
    or not allowed). The probe binds as the server will (SO_REUSEADDR: a port whose old
    connections linger in TIME_WAIT is free), then lets go."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((LOOPBACK, int(port)))
        except OSError as exc:
            raise BadInput(f"{who}={port}: cannot listen on {LOOPBACK}:{port}: {exc.strerror}") from None


def listening(port: int, host: str = LOOPBACK, timeout: float = 0.2) -> bool:
    """Something accepts TCP connections on host:port."""
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
        return True
    except OSError:
        return False


def wait_listening(port: int, within_s: float, host: str = LOOPBACK, proc=None) -> bool:
    """Poll until host:port accepts connections, at most ``within_s`` (and, given the process
    that is to listen, not after it exited)."""
    end = time.monotonic() + within_s
    while True:
        if listening(port, host):
            return True
        if time.monotonic() >= end or (proc is not None and proc.poll() is not None):
            return False
        time.sleep(0.05)


def viewer_url(port: int) -> str:
    return f"rerun+http://{LOOPBACK}:{int(port)}/proxy"


def viewer_executable() -> str | None:
    """rerun's native viewer: the binary rerun-sdk ships (rerun_cli/rerun), else ``rerun`` on PATH.
    The binary itself, not ``python -m rerun``: that would start an interpreter first, and with
    RERUN_APP_ONLY set (which spares the viewer its first-run analytics prompt) rerun-sdk 0.41's
    Python package does not import."""
    import importlib.util
    import shutil

    try:
        spec = importlib.util.find_spec("rerun_cli")
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.submodule_search_locations:
        for folder in spec.submodule_search_locations:
            exe = os.path.join(folder, "rerun.exe" if sys.platform.startswith("win") else "rerun")
            if os.access(exe, os.X_OK):
                return exe
    return shutil.which("rerun")


def viewer_command(port: int | None = None, executable: str | None = None) -> list[str]:
    """The command line of the viewer that ``spawn`` starts: its gRPC server bound to 127.0.0.1
    only (the viewer's default bind, which ``rr.spawn`` keeps, is 0.0.0.0: every interface)."""
    exe = executable or viewer_executable()
    if exe is None:
        raise BadInput("the rerun viewer was not found (rerun-sdk's rerun_cli/rerun, or rerun on PATH); "
                       "pip install 'rerun-sdk>=0.41,<0.42'")
    port = VIEWER_PORT if port is None else int(port)
    return [exe, "--bind", LOOPBACK, "--port", str(port), "--memory-limit", "75%", "--expect-data-soon"]


_viewers: list = []        # the viewers started here (kept: a Popen collected while running warns)


def spawn_viewer(port: int | None = None) -> str:
    """Start a viewer listening on 127.0.0.1:port — or reuse one already listening there, as
    ``rr.spawn`` does — and return its URL at once; whoever streams to it waits for it to listen
    (:func:`wait_listening`). It runs detached, in a session of its own (a Ctrl-C in the terminal
    leaves it open, and it outlives labrig, as ``rr.spawn``'s does), its logs discarded."""
    return _spawn_viewer(port)[0]


def _spawn_viewer(port: int | None = None):
    """(URL, the viewer's Popen, or None when one was already listening)."""
    import subprocess

    port = VIEWER_PORT if port is None else int(port)
    if listening(port):
        return viewer_url(port), None
    cmd = viewer_command(port)
    try:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True, close_fds=True, env={**os.environ, "RERUN_APP_ONLY": "true"})
    except OSError as exc:
        raise BadInput(f"cannot start the rerun viewer {cmd[0]}: {exc.strerror}") from None
    _viewers.append(proc)
    return viewer_url(port), proc


# ---------------------------------------------------------------------------- the modal filter


class BeamFilter:
    """Strains → modal coordinates → deflected shape (least squares on the strain rows of Ĉ)."""

    def __init__(self, cfg, n_points: int = 41) -> None:
        from labrig.model import build_plant

        plant = build_plant(cfg)
        self.c_s = np.asarray(cfg.signal_chain.c_s, dtype=float)
        self.C_strain = plant.C_hat[1:, 1:]                      # e_k = c_s,k ε_k = C_strain q
        self.pinv = np.linalg.pinv(self.C_strain)
        self.length = float(cfg.beam.length)
        self.x = np.linspace(0.0, self.length, n_points)
        self.phi = plant.modes.phi(self.x)                       # (n_points, n)
        self.phi_tip = plant.modes.phi(self.length)              # (n,)

    def modal(self, strains: np.ndarray) -> np.ndarray:
        """q (k, n) from strains (k, n_gauges)."""
        e = np.atleast_2d(strains) * self.c_s
        return e @ self.pinv.T

    def tip(self, q: np.ndarray) -> np.ndarray:
        return q @ self.phi_tip

    def shape(self, theta: np.ndarray, q: np.ndarray) -> np.ndarray:
        """(k, n_points, 2): (x, y(x)) rotated by θ."""
        y = q @ self.phi.T                                       # (k, n_points)
        c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
        x = self.x[None, :]
        return np.stack([x * c - y * s, x * s + y * c], axis=-1)


# ---------------------------------------------------------------------------- the layout


def blueprint(n_gauges: int = 3):
    """The default layout: angle, strains, command | beam, timing, limits and status, events."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/angle", name="Hub angle (rad)"),
                rrb.TimeSeriesView(origin="/strain", name="Strain"),
                rrb.TimeSeriesView(origin="/command", name="Command"),
            ),
            rrb.Vertical(
                rrb.Spatial2DView(origin="/beam", name="Beam (m)"),
                rrb.TimeSeriesView(origin="/timing", name="Loop timing (µs)"),
                rrb.TimeSeriesView(origin="/", contents=["/limits/**", "/status/**"], name="Limits and status"),
                rrb.TextLogView(origin="/events", name="Events"),
            ),
        ),
        collapse_panels=True,
    )


def entity_paths(n_gauges: int = 3, torque_shaping: bool = False) -> list[str]:
    """Every entity a run streams (the series inside each are in the module docstring)."""
    return ["/angle", "/strain", "/command", "/limits", "/status", "/timing", "/events",
            "/beam/shape", "/beam/tip_deflection"]


class Logger:
    """Sends columns (the recording's column names → arrays) to one RecordingStream.

    Used by the live streamer (many small batches) and by ``labrig view`` (one big one), so both
    produce the same series."""

    def __init__(self, rec, cfg, *, rate_hz: float = 1000.0, torque_shaping: bool = False,
                 beam_hz: float = 50.0) -> None:
        import rerun as rr

        self.rr, self.rec, self.cfg = rr, rec, cfg
        self.n_g = int(cfg.n_gauges)
        self.dt = 1.0 / float(rate_hz)
        self.torque_shaping = bool(torque_shaping)
        self.decim = max(1, int(round(float(rate_hz) / float(beam_hz))))
        self.beam = BeamFilter(cfg)
        self.groups = series_groups(cfg, rate_hz=rate_hz, torque_shaping=self.torque_shaping)
        self.gate: Callable[[], None] = lambda: None   # called before each piece of work (see LiveStream)
        self.keys = stream_keys(cfg, torque_shaping=self.torque_shaping)
        self.columns = ArrowColumns(rr)

    def send_static(self) -> None:
        rr, rec = self.rr, self.rec
        for path, cols, _ in self.groups:
            rec.log(path, rr.SeriesLines(names=[name for _, name in cols]), static=True)

    def send(self, cols: dict[str, np.ndarray]) -> None:
        """Send a batch of rows. The work comes in pieces of ~0.1–0.3 ms with the GIL held (the
        time columns; per entity its arrow column, then its send; the beam), each preceded by
        ``gate()``, so the live streamer can fit each one into a gap of the control loop."""
        rr, rec = self.rr, self.rec
        t = np.asarray(cols["t_s"], dtype=np.float64)
        if t.size == 0:
            return
        tick = np.asarray(cols["tick"], dtype=np.int64)
        self.gate()
        idx = [rr.TimeColumn("time", duration=t), rr.TimeColumn("tick", sequence=tick)]
        for path, keys, f in self.groups:
            v = f(np.stack([np.asarray(cols[k], dtype=np.float64) for k, _ in keys], axis=1))
            self.gate()
            column = self.columns.scalars(v)
            self.gate()
            rec.send_columns(path, indexes=idx, columns=column)
        sel = np.flatnonzero(tick % self.decim == 0)
        if sel.size:
            strains = np.stack([np.asarray(cols[f"strain_{k}"], dtype=np.float64)[sel] for k in range(self.n_g)],
                               axis=1)
            theta = np.asarray(cols["angle_rad"], dtype=np.float64)[sel]
            ok = np.isfinite(theta) & np.all(np.isfinite(strains), axis=1)
            sel, strains, theta = sel[ok], strains[ok], theta[ok]
        if sel.size:
            self.gate()
            q = self.beam.modal(strains)
            bidx = [rr.TimeColumn("time", duration=t[sel]), rr.TimeColumn("tick", sequence=tick[sel])]
            column = self.columns.scalars(self.beam.tip(q)[:, None])
            self.gate()
            rec.send_columns("/beam/tip_deflection", indexes=bidx, columns=column)
            self.gate()
            column = self.columns.strips(self.beam.shape(theta, q))   # (k, points, 2): one strip per row
            self.gate()
            rec.send_columns("/beam/shape", indexes=bidx, columns=column)

    def send_events(self, events: Iterable[dict]) -> None:
        rr = self.rr
        ev = [e for e in events if isinstance(e, dict) and "name" in e]
        if not ev:
            return
        t = np.array([float(e.get("t_s", 0.0)) for e in ev])
        texts = [event_text(e) for e in ev]
        levels = [{"interlock": "ERROR", "internal_error": "ERROR", "warning": "WARN"}.get(e["name"], "INFO")
                  for e in ev]
        self.rec.send_columns("/events", indexes=[rr.TimeColumn("time", duration=t)],
                              columns=rr.TextLog.columns(text=texts, level=levels))


class _Column:
    """rerun's component-column interface (what ``send_columns`` reads: a descriptor and an arrow
    list array, one list per row) over an array built here."""

    __slots__ = ("descriptor", "array")

    def __init__(self, descriptor, array) -> None:
        self.descriptor, self.array = descriptor, array

    def component_descriptor(self):
        return self.descriptor

    def as_arrow_array(self):
        return self.array


class ArrowColumns:
    """Scalars and LineStrips2D columns built straight from numpy as arrow arrays of the exact
    types rerun's own ``Scalars.columns`` / ``LineStrips2D.columns(...).partition`` build (checked
    against them in tests/test_live.py). Why: those builders run rerun's generic archetype
    machinery (attrs, converters, validation) on every batch, for arrays whose shape is known
    here; building the arrays directly cut the streaming process's CPU by about a quarter (2.85–2.90
    → 2.12–2.67 % of a core at 1 kHz, benchmarks/live.py, docs/benchmarks.md)."""

    def __init__(self, rr) -> None:
        import pyarrow as pa

        self.pa = pa
        self.d_scalars = rr.Scalars.descriptor_scalars()
        self.d_strips = rr.LineStrips2D.descriptor_strips()
        self.t_scalars = pa.list_(pa.float64())
        # the strips' nested type, taken from rerun's own builder: list<strip: list<point: [f32; 2]>>
        (ref,) = list(rr.LineStrips2D.columns(strips=np.zeros((1, 2, 2))).partition([1]))
        self.t_strips = ref.as_arrow_array().type
        self.t_strip = self.t_strips.value_type
        self.t_point = self.t_strip.value_type

    def _steps(self, n: int, step: int):
        """int32 offsets 0, step, .., n·step (an arrow array)."""
        return self.pa.array(np.arange(0, (n + 1) * step, step, dtype=np.int32))

    def scalars(self, v: np.ndarray) -> list[_Column]:
        """(k, m) → k rows of m scalars (a (k,) array: one scalar per row)."""
        v = np.ascontiguousarray(v, dtype=np.float64)
        k, m = (v.shape[0], 1) if v.ndim == 1 else v.shape
        pa = self.pa
        arr = pa.ListArray.from_arrays(self._steps(k, m), pa.array(v.reshape(-1)), type=self.t_scalars)
        return [_Column(self.d_scalars, arr)]

    def strips(self, pts: np.ndarray) -> list[_Column]:
        """(k, p, 2) → k rows of one line strip of p points each."""
        pa = self.pa
        k, p, _ = pts.shape
        xy = pa.array(np.ascontiguousarray(pts, dtype=np.float32).reshape(-1))
        points = pa.FixedSizeListArray.from_arrays(xy, type=self.t_point)
        strip = pa.ListArray.from_arrays(self._steps(k, p), points, type=self.t_strip)
        arr = pa.ListArray.from_arrays(self._steps(k, 1), strip, type=self.t_strips)
        return [_Column(self.d_strips, arr)]


def _same(v: np.ndarray) -> np.ndarray:
    return v


def series_groups(cfg, *, rate_hz: float = 1000.0, torque_shaping: bool = False
                  ) -> list[tuple[str, list[tuple[str, str]], Callable[[np.ndarray], np.ndarray]]]:
    """(entity, [(column, series name)], transform) of the scalar entities: one send_columns per
    entity and batch."""
    dt = 1.0 / float(rate_hz)
    return [
        ("/angle", [("angle_rad", "measured"), ("target_rad", "target")], _same),
        ("/strain", [(f"strain_{k}", f"gauge {k} (x = {x:g} m)") for k, x in enumerate(cfg.beam.gauge_x)], _same),
        ("/command", [("command_v", "e_a (V)"), ("dac_v", "DAC (V)"),
                      *([("u_mu", "u (MU)")] if torque_shaping else [])], _same),
        ("/limits", [("limit_low", "low"), ("limit_high", "high")], _same),
        ("/status", [("amp_enabled", "amp enabled"), ("phase", "phase"), ("overrun", "overrun")], _same),
        ("/timing", [("period_s", "period error (µs)"), ("compute_s", "compute (µs)")],
         lambda v: (v - np.array([dt, 0.0])) * 1e6),
    ]


def stream_keys(cfg, *, torque_shaping: bool = False) -> list[str]:
    """The row keys the live view uses (the rest of a row is not streamed)."""
    groups = series_groups(cfg, torque_shaping=torque_shaping)
    return sorted({"t_s", "tick", "angle_rad"} | {k for _, cols, _ in groups for k, _ in cols})


def event_text(e: dict) -> str:
    details = ", ".join(f"{k}={v}" for k, v in e.items() if k not in ("name", "t_s", "wall_time"))
    return f"{e['name']}: {details}" if details else str(e["name"])


def read_rrd(path) -> dict[str, dict[str, np.ndarray]]:
    """An .rrd read back with rerun's own reader: entity path → {"tick", "time" (s), "values"} sorted
    by tick (scalars: (k,) or (k, m); line strips: (k, points, 2); text logs: a list of texts)."""
    from rerun.chunk import RrdReader

    parts: dict[str, list] = collections.defaultdict(list)
    for ch in RrdReader(path).stream().to_chunks():
        if ch.is_static or ch.is_empty:
            continue
        rb = ch.to_record_batch()
        names = rb.schema.names
        cols = {n: rb.column(n) for n in names}
        tick = np.asarray(cols["tick"].cast("int64").to_numpy(zero_copy_only=False)) if "tick" in cols else None
        tm = cols["time"].cast("int64").to_numpy(zero_copy_only=False) * 1e-9 if "time" in cols else None
        if "Scalars:scalars" in cols:
            vals = [np.asarray(v, dtype=float) for v in cols["Scalars:scalars"].to_pylist()]
            vals = np.array([v[0] if v.size == 1 else v for v in vals])
        elif "LineStrips2D:strips" in cols:
            vals = np.array([np.asarray(v[0], dtype=float) for v in cols["LineStrips2D:strips"].to_pylist()])
        elif "TextLog:text" in cols:
            vals = [v[0] for v in cols["TextLog:text"].to_pylist()]
        else:
            continue
        parts[ch.entity_path].append((tick, tm, vals))
    out = {}
    for path, chunks in parts.items():
        tm = np.concatenate([c[1] for c in chunks])
        tick = np.concatenate([c[0] for c in chunks]) if chunks[0][0] is not None else None
        order = np.argsort(tick if tick is not None else tm, kind="stable")
        if isinstance(chunks[0][2], list):
            vals = [v for c in chunks for v in c[2]]
            vals = [vals[i] for i in order]
        else:
            vals = np.concatenate([c[2] for c in chunks])[order]
        out[path] = {"tick": None if tick is None else tick[order], "time": tm[order], "values": vals}
    return out


def rows_to_columns(rows: list[dict], keys: Iterable[str]) -> dict[str, np.ndarray]:
    n = len(rows)
    return {k: np.fromiter((r[k] for r in rows), dtype=np.float64, count=n) for k in keys}


# ---------------------------------------------------------------------------- sinks


def new_recording(name: str | None = None):
    import rerun as rr

    rec = rr.RecordingStream(APP_ID)            # a fresh recording id per stream (per run)
    if name:
        rec.send_recording_name(name)
    return rec


def attach_sink(rec, kind: str, arg: str | None, bp) -> str | None:
    """Attach the sink; returns what went wrong if the viewer cannot be reached (rec then stays unused).

    ``spawn``: ``arg`` is the URL of the viewer :func:`spawn_viewer` started (None: start one here),
    waited for until it listens (at most VIEWER_START_S). ``serve``: returns once the server listens."""
    import rerun as rr

    if kind == "save":
        rec.set_sinks(rr.FileSink(arg), default_blueprint=bp)
    elif kind == "serve":
        port = int(arg) if arg else DEFAULT_SERVE_PORT
        rec.set_sinks(rr.GrpcServerSink(bind_ip=LOOPBACK, port=port), default_blueprint=bp)
        if not wait_listening(port, VIEWER_START_S):
            return f"the rerun gRPC server did not listen on {LOOPBACK}:{port}"
    elif kind == "spawn":
        url, proc = (arg, None) if arg else _spawn_viewer()
        if not wait_listening(urlparse(url).port, VIEWER_START_S, proc=proc):
            if proc is not None and proc.poll() is not None:
                return (f"the rerun viewer exited (status {proc.returncode}) before it listened at {url} "
                        "(no usable display?)")
            return f"the rerun viewer spawned at {url} did not listen within {VIEWER_START_S:g} s (no usable display?)"
        rec.set_sinks(rr.GrpcSink(url), default_blueprint=bp)
    elif kind == "connect":
        url = arg or DEFAULT_CONNECT_URL
        u = urlparse(url)
        port = u.port or (443 if u.scheme == "rerun+https" else 9876)
        try:
            socket.create_connection((u.hostname, port), timeout=0.5).close()
        except OSError as exc:
            return f"rerun viewer at {url} not reachable ({exc.__class__.__name__}: {exc})"
        rec.set_sinks(rr.GrpcSink(url), default_blueprint=bp)
    return None


# The ring's header (int64 slots): rows put, next row to take, rows taken, stop request, sink state
# (0 starting, 1 live, −1 off after a problem), rows sent.
_W, _R, _TAKEN, _STOP, _STATE, _SENT = range(6)
_HDR = 8


def _ring_views(buf, n_keys: int, cap: int) -> tuple[np.ndarray, np.ndarray]:
    hdr = np.ndarray((_HDR,), dtype=np.int64, buffer=buf)
    ring = np.ndarray((n_keys, cap), dtype=np.float64, buffer=buf, offset=_HDR * 8)
    return hdr, ring


def _ring_bytes(n_keys: int, cap: int) -> int:
    return _HDR * 8 + n_keys * cap * 8


def _take(hdr: np.ndarray, ring: np.ndarray, keys: list[str], newest: bool) -> dict[str, np.ndarray] | None:
    """Every row put since the last take, as columns (a slice copy per column), oldest first; rows
    overwritten before they were taken are skipped (dropped). ``newest=False`` leaves the newest
    row for the next take (read by another process, it may be mid-write)."""
    cap = ring.shape[1]
    w, r = int(hdr[_W]), int(hdr[_R])
    if not newest:
        w -= 1
    if w - r > cap:
        r = w - cap
    n = w - r
    if n <= 0:
        return None
    hdr[_R] = w
    hdr[_TAKEN] += n
    a = r % cap
    if a + n <= cap:
        return {k: ring[j, a:a + n].copy() for j, k in enumerate(keys)}
    return {k: np.concatenate((ring[j, a:], ring[j, :a + n - cap])) for j, k in enumerate(keys)}


class LiveStream:
    """The loop's live sink: ``SlewOptions(stream=LiveStream(...))``; :meth:`close` after the run.

    ``sink`` is a ``--rerun`` spec (see :func:`parse_sink`). ``recording`` lets a caller pass its
    own RecordingStream (e.g. with a memory sink) instead; then ``sink`` is ignored.

    The loop's side, :meth:`put_nowait`, copies the streamed values of a row into a ring of
    ``queue_size`` rows of preallocated float64 columns (a few µs; never blocks, never raises).

    Where the rerun work runs. For a sink (spawn, connect, serve, save) the rows are streamed by a
    child process (``multiprocessing`` spawn; the ring is shared memory; SCHED_IDLE, so the kernel
    runs it only on an otherwise idle CPU). In a thread of the loop's process the rerun calls hold
    the GIL: measured on the 2-vCPU VM of docs/benchmarks.md, 0.07–1.3 ms of CPU per call
    (send_columns, or building its arrow column) during a real-time slew, while the gap a 1 kHz
    loop leaves between its tick and its spin onto the next deadline was ~0.34 ms at the median;
    so pieces of streaming work kept running when the loop woke, and the loop's p99 period error
    grew with streaming on. The child has its own interpreter: the loop shares nothing with it but
    memory. It exits when asked (close), or when the loop's process is gone. With a caller's
    ``recording`` (a RecordingStream cannot cross processes) the
    rows are streamed by a thread instead, in short pieces each fitted into a gap of the loop: it
    waits (GIL released) for the loop's hand-over of a row and for enough time before the loop
    next wakes (``next_wake``, a ``time.perf_counter()`` instant that a real-time SlewLoop sets).
    """

    def __init__(self, cfg, sink: str = "off", *, rate_hz: float = 1000.0, torque_shaping: bool = False,
                 queue_size: int = 20000, flush_hz: float = 5.0, beam_hz: float = 50.0,
                 recording: Any = None, name: str | None = None,
                 warn: Callable[[str], None] | None = None) -> None:
        self.kind, self.arg = ("custom", None) if recording is not None else parse_sink(sink)
        self.cfg, self.rate_hz, self.torque_shaping, self.beam_hz = cfg, rate_hz, torque_shaping, beam_hz
        self.queue_size = int(queue_size)
        self.flush_hz = float(flush_hz)
        self.period = 1.0 / self.flush_hz
        self.keys = stream_keys(cfg, torque_shaping=torque_shaping)
        self._warnings: list[str] = []
        self._warn_fn = warn or (lambda text: print(f"warning: {text}", file=sys.stderr))
        self.rec = recording
        self._name = name
        self.enabled = self.kind != "off"
        if self.kind == "spawn" and self.arg is None:
            try:                                 # here: the viewer is started before the run begins
                self.arg = spawn_viewer()
            except BadInput as exc:
                self._warn(f"{exc}; live view off for this run")
                self.enabled = False
        self.process = self.enabled and recording is None   # stream from a child process
        self._events: list | None = None
        self._n_events = 0
        self.next_wake = math.inf                # when the loop next wants the GIL (set by SlewLoop)
        self.closed = False
        self.setup_cpu_s = self.stream_cpu_s = 0.0   # the streamer's CPU: attaching, then streaming
        self._thread: threading.Thread | None = None
        self._proc = None
        self._shm = None
        if self.process:
            self._start_process()
        else:
            cap = self.queue_size if self.enabled else 1
            self._hdr, self._ring = _ring_views(bytearray(_ring_bytes(len(self.keys), cap)), len(self.keys), cap)
        self._items = [(k, self._ring[j]) for j, k in enumerate(self.keys)]
        self._w = 0                              # rows put (also in the ring's header)
        # thread mode: the gate's state and diagnostics
        self._stop = threading.Event()
        self._slot = threading.Event()           # set by put_nowait when the streamer waits for a row
        self._waiting = False
        self._piece_s: dict[int, collections.deque] = {}   # piece number in a batch → recent CPU times
        self._piece_no = 0
        self._piece_start: float | None = None
        self._piece_wake = math.inf
        self.gate_waits = self.gate_timeouts = 0     # slots passed over; pieces run without a gap
        self.pieces = self.late_pieces = 0           # pieces run; of which ended after the loop woke
        if self.enabled and not self.process:
            self._thread = threading.Thread(target=self._run, name="labrig-live", daemon=True)
            self._thread.start()

    # ---- the loop's side: never blocks, never raises ------------------------------------------

    def put_nowait(self, row: dict) -> None:
        if not self.enabled:
            return
        w = self._w
        i = w % self.queue_size                  # a full ring overwrites its oldest row
        try:
            for k, col in self._items:
                col[i] = row[k]
        except Exception:                        # noqa: BLE001 - an odd row is streamed as NaN
            self._put_slow(row, i)
        self._w = w + 1
        self._hdr[_W] = w + 1                    # after the row: a reader sees it whole
        if self.process:
            ev = self._events
            if ev is not None and len(ev) > self._n_events:
                self._forward_events()
        elif self._waiting:
            self._waiting = False
            self._slot.set()

    def _put_slow(self, row, i: int) -> None:
        for k, col in self._items:
            try:
                col[i] = float(row[k])
            except Exception:                    # noqa: BLE001
                col[i] = math.nan

    def watch_events(self, events: list) -> None:
        """Stream the entries appended to ``events`` (e.g. ``SlewLoop.events``) as text logs."""
        self._events = events

    @property
    def drops(self) -> int:
        """Rows dropped for the viewer because the queue was full (or left over at close)."""
        if not self.enabled:
            return 0
        hdr = self._hdr
        w, r, taken = int(hdr[_W]), int(hdr[_R]), int(hdr[_TAKEN])
        pending = min(max(w - r, 0), self.queue_size) if not self.closed else 0
        return max(0, w - taken - pending)

    @property
    def sent_rows(self) -> int:
        return int(self._hdr[_SENT]) if self.enabled else 0

    @property
    def _live(self) -> bool:
        """The sink is attached and working."""
        if not self.enabled:
            return False
        if self.process:
            self._poll_child()
        return int(self._hdr[_STATE]) == 1

    @property
    def warnings(self) -> list[str]:
        if self.process:
            self._poll_child()
        return self._warnings

    def _warn(self, text: str) -> None:
        if not self._warnings:                   # once
            self._warn_fn(text)
        self._warnings.append(text)

    # ---- the child process --------------------------------------------------------------------

    def _start_process(self) -> None:
        import multiprocessing as mp
        from multiprocessing import shared_memory

        ctx = mp.get_context("spawn")            # not fork: the parent has threads (pyarrow, rerun)
        n = len(self.keys)
        self._shm = shared_memory.SharedMemory(create=True, size=_ring_bytes(n, self.queue_size))
        self._hdr, self._ring = _ring_views(self._shm.buf, n, self.queue_size)
        self._hdr[:] = 0
        self._ev_recv, self._ev_send = ctx.Pipe(duplex=False)
        self._msg_recv, msg_send = ctx.Pipe(duplex=False)
        try:
            os.set_blocking(self._ev_send.fileno(), False)   # a dead child never blocks the loop
        except (AttributeError, OSError):                  # (not on every platform)
            pass
        self._proc = ctx.Process(
            target=_child_main, name="labrig-live", daemon=True,
            args=(self._shm.name, self.cfg, self.keys, self.queue_size, self.kind, self.arg, self._name,
                  self.rate_hz, self.torque_shaping, self.beam_hz, self.flush_hz, os.getpid(),
                  self._ev_recv, msg_send))
        self._proc.start()
        msg_send.close()

    def _forward_events(self) -> None:
        ev = self._events
        n = len(ev)
        try:
            self._ev_send.send([e for e in ev[self._n_events:n] if isinstance(e, dict)])
        except Exception:                        # noqa: BLE001 - a full pipe or a dead child: drop them
            pass
        self._n_events = n

    def _poll_child(self) -> None:
        recv = getattr(self, "_msg_recv", None)
        if recv is None:
            return
        try:
            while recv.poll():
                kind, payload = recv.recv()
                if kind == "warn":
                    self._warn(payload)
                elif kind == "done":
                    self.setup_cpu_s = payload["setup_cpu_s"]
                    self.stream_cpu_s = payload["stream_cpu_s"]
        except (EOFError, OSError):
            self._msg_recv = None

    # ---- the streaming thread (a caller's own recording) ----------------------------------------

    def _run(self) -> None:
        try:
            import rerun as rr  # noqa: F401

            self.rec.send_blueprint(blueprint(self.cfg.n_gauges))
            self.logger = Logger(self.rec, self.cfg, rate_hz=self.rate_hz, torque_shaping=self.torque_shaping,
                                 beam_hz=self.beam_hz)
            self.logger.send_static()
            self.logger.gate = self._gate
            self._hdr[_STATE] = 1
        except Exception as exc:                 # noqa: BLE001 - a viewer problem never stops the run
            self._hdr[_STATE] = -1
            self._warn(f"rerun sink {self.kind!r} failed ({exc.__class__.__name__}: {exc}); live view off for this run")
        self.setup_cpu_s = time.thread_time()
        while True:
            stopping = self._stop.wait(self.period)
            self._drain()
            if stopping:
                break
        self.stream_cpu_s = time.thread_time() - self.setup_cpu_s

    def _gate(self) -> None:
        """Wait (GIL released) for a gap of the loop: right after it hands over a row, with at least
        the coming piece's recent CPU time left before the loop next wakes (``next_wake``). Gives
        up waiting after ``GATE_IDLE_S`` without a row (no loop is feeding) or ``GATE_MAX_S`` in
        all; never waits when stopping."""
        self._end_piece()
        now = _now()
        recent = self._piece_s.get(self._piece_no)
        need = min(GATE_NEED_MAX_S, (max(recent) if recent else GATE_NEED_S) * 1.1 + GATE_MARGIN_S)
        give_up = now + GATE_MAX_S
        while not self._stop.is_set():
            self._slot.clear()
            self._waiting = True
            if not self._slot.wait(GATE_IDLE_S):
                self._waiting = False
                break
            now = _now()
            if self.next_wake - now >= need:
                break
            self.gate_waits += 1
            if now > give_up:
                self.gate_timeouts += 1
                break
        self._piece_wake = self.next_wake
        self._piece_start = time.thread_time()

    def _end_piece(self) -> None:
        """Book the piece that just ended: its CPU time (not its wall time, which would count the
        loop's turns with the GIL if the piece was preempted), for the next batch's gates."""
        if self._piece_start is not None:
            cost = time.thread_time() - self._piece_start
            self._piece_s.setdefault(self._piece_no, collections.deque(maxlen=8)).append(cost)
            self._piece_no += 1
            self.pieces += 1
            if _now() > self._piece_wake:
                self.late_pieces += 1
            self._piece_start = None

    def _drain(self) -> None:
        if int(self._hdr[_STATE]) != 1:
            _take(self._hdr, self._ring, self.keys, True)
            return
        try:
            self._piece_start, self._piece_no = None, 0
            self.logger.gate()
            cols = _take(self._hdr, self._ring, self.keys, True)
            if cols is not None:
                self.logger.send(cols)
                self._hdr[_SENT] += len(cols["t_s"])
            ev = self._events
            if ev is not None and len(ev) > self._n_events:
                n = len(ev)
                self.logger.gate()
                self.logger.send_events(ev[self._n_events:n])
                self._n_events = n
            self._end_piece()
        except Exception as exc:                 # noqa: BLE001
            self._hdr[_STATE] = -1
            self._warn(f"rerun streaming stopped ({exc.__class__.__name__}: {exc}); the run goes on")

    # ---- end --------------------------------------------------------------------------------

    def close(self, timeout: float = 5.0) -> int:
        """Send what is queued, flush and close the sink (bounded by ``timeout``); returns the drops."""
        if self.closed:
            return self.drops
        if not self.enabled:
            self.closed = True
            return 0
        if self.process:
            self._close_process(timeout)
        else:
            self._close_thread(timeout)
        self.closed = True
        return self.drops

    def _close_process(self, timeout: float) -> None:
        if self._events is not None and len(self._events) > self._n_events:
            self._forward_events()
        self._hdr[_STOP] = 1
        t_end = time.monotonic() + CHILD_START_S
        while int(self._hdr[_STATE]) == 0 and self._proc.is_alive() and time.monotonic() < t_end:
            time.sleep(0.01)                     # still starting (spawn, import rerun): not yet the timeout
        self._proc.join(timeout)
        if self._proc.is_alive():
            self._warn("rerun streaming did not finish in time; the rest of the live view is dropped")
            self._proc.terminate()
            self._proc.join(1.0)
        self._poll_child()
        for conn in (self._ev_send, self._ev_recv, getattr(self, "_msg_recv", None)):
            if conn is not None:
                conn.close()
        self._msg_recv = None
        hdr = self._hdr.copy()                   # the views die with the shared memory
        self._hdr, self._ring = hdr, np.zeros((len(self.keys), 0))
        self._items = []
        del hdr
        try:
            self._shm.unlink()
        except OSError:
            pass
        try:
            self._shm.close()
        except (OSError, BufferError):           # a view still alive: unmapped when collected
            pass

    def _close_thread(self, timeout: float) -> None:
        self._stop.set()
        self._slot.set()
        t0 = time.monotonic()
        if self._thread is not None:
            self._thread.join(timeout)
        if self._thread is not None and self._thread.is_alive():
            self._warn("rerun streaming did not finish in time; the rest of the live view is dropped")
        elif self._live and self.rec is not None:
            try:
                self.rec.flush(timeout_sec=max(0.1, timeout - (time.monotonic() - t0)))
            except Exception as exc:             # noqa: BLE001
                self._warn(f"rerun flush failed ({exc.__class__.__name__}: {exc})")

    def __enter__(self) -> "LiveStream":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _child_main(shm_name: str, cfg, keys: list[str], cap: int, kind: str, arg: str | None, name: str | None,
                rate_hz: float, torque_shaping: bool, beam_hz: float, flush_hz: float, parent: int,
                events, out) -> None:
    """The streaming process: attach the sink, then every 1/flush_hz s send the rows the loop put
    in the shared ring (and its events), until asked to stop or the loop's process is gone."""
    import resource
    from multiprocessing import shared_memory

    def cpu() -> float:
        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_utime + r.ru_stime

    # Best effort, never in the loop's way: the kernel runs this process only on an otherwise idle
    # CPU and preempts it at once when the loop wakes (SCHED_IDLE; else the lowest nice level).
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        try:
            os.nice(19)
        except OSError:
            pass
    shm = shared_memory.SharedMemory(name=shm_name)
    hdr, ring = _ring_views(shm.buf, len(keys), cap)
    rec = logger = None
    try:
        import rerun  # noqa: F401

        rec = new_recording(name)
        problem = attach_sink(rec, kind, arg, blueprint(cfg.n_gauges))
        if problem:
            out.send(("warn", f"{problem}; live view off for this run"))
            hdr[_STATE] = -1
        else:
            if kind == "serve":                  # it listens now: say where (the loop may be armed)
                url = viewer_url(int(arg) if arg else DEFAULT_SERVE_PORT)
                print(f"live view served at {url}: open it with  rerun {url}", file=sys.stderr, flush=True)
            logger = Logger(rec, cfg, rate_hz=rate_hz, torque_shaping=torque_shaping, beam_hz=beam_hz)
            logger.send_static()
            hdr[_STATE] = 1
    except Exception as exc:                     # noqa: BLE001 - a viewer problem never stops the run
        out.send(("warn", f"rerun sink {kind!r} failed ({exc.__class__.__name__}: {exc}); "
                          "live view off for this run"))
        hdr[_STATE] = -1
    cpu0 = cpu()
    next_t = time.monotonic()
    while True:
        stop = bool(hdr[_STOP]) or os.getppid() != parent
        if not stop:
            next_t += 1.0 / flush_hz
            while time.monotonic() < next_t and not hdr[_STOP]:
                time.sleep(min(0.02, max(0.0, next_t - time.monotonic())))
            stop = bool(hdr[_STOP]) or os.getppid() != parent
        cols = _take(hdr, ring, keys, stop)       # the newest row only when the loop is done
        new_events = []
        try:
            while events.poll():
                new_events += events.recv()
        except Exception:                        # noqa: BLE001 - a torn message: those events are lost
            pass
        if logger is not None:
            try:
                if cols is not None:
                    logger.send(cols)
                    hdr[_SENT] += len(cols["t_s"])
                if new_events:
                    logger.send_events(new_events)
            except Exception as exc:             # noqa: BLE001
                logger = None
                hdr[_STATE] = -1
                out.send(("warn", f"rerun streaming stopped ({exc.__class__.__name__}: {exc}); the run goes on"))
        if stop:
            break
    cpu1 = cpu()
    if rec is not None and logger is not None:
        try:
            rec.flush(timeout_sec=3.0)
            if kind in ("save", "serve", "connect", "spawn"):
                rec.disconnect()
        except Exception as exc:                 # noqa: BLE001
            out.send(("warn", f"rerun flush failed ({exc.__class__.__name__}: {exc})"))
    out.send(("done", {"setup_cpu_s": cpu0, "stream_cpu_s": cpu1 - cpu0}))
    del hdr, ring
    shm.close()


def build_stream(spec: str | None, cfg, *, rate_hz: float = 1000.0, torque_shaping: bool = False,
                 name: str | None = None, warn: Callable[[str], None] | None = None) -> LiveStream | None:
    """The CLI's helper: None for ``off`` (nothing is imported or started), else a LiveStream."""
    spec = default_sink() if spec is None else spec
    kind, _ = parse_sink(spec)
    if kind == "off":
        return None
    return LiveStream(cfg, spec, rate_hz=rate_hz, torque_shaping=torque_shaping, name=name, warn=warn)

