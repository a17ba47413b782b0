"""``labrig view RUN_DIR [--save FILE.rrd | --serve[=PORT]]``: replay a recorded run into rerun with the
live layout.

The recording's columns and events go through the same :class:`labrig.live.Logger` as the live
stream, so the replay has the same entity paths, timelines and values (see labrig.live).
Without ``--save`` or ``--serve`` a viewer is spawned (bound to 127.0.0.1; that needs a display,
checked first). ``--serve`` holds the replay in a gRPC server on 127.0.0.1 until Ctrl-C, for a
viewer started by hand (``rerun URL``). What the machine must provide — the display, a writable
file, a free port — is checked before the recording is read: one line, exit 2.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import yaml

from labrig.errors import BadInput, RecordingError, clip, show


def replay(run_dir, sink: str = "spawn", *, recording=None, chunk_rows: int = 100_000) -> int:
    """Send a recorded run to ``sink`` (a ``--rerun`` spec other than off) or to ``recording`` (a
    RecordingStream with its sink set, left connected); returns the rows sent."""
    from labrig.live import Logger, attach_sink, blueprint, new_recording, parse_sink, stream_keys
    from labrig.record import load, shown_path

    run = load(run_dir)
    cfg, rate_hz, torque_shaping = replay_settings(run)
    missing = [k for k in stream_keys(cfg, torque_shaping=torque_shaping) if k not in run]
    if missing:                                  # before any viewer or file is opened
        raise RecordingError(f"labrig view: {shown_path(run.path)}: the recording has no column "
                             f"{', '.join(missing)[:120]} (the live layout needs it)")
    bp = blueprint(cfg.n_gauges)
    rec = recording
    if rec is None:
        kind, arg = parse_sink(sink)
        if kind == "off":
            raise BadInput("labrig view: nothing to replay into (sink off)")
        rec = new_recording(Path(run_dir).name)
        problem = attach_sink(rec, kind, arg, bp)
        if problem:
            raise BadInput(f"labrig view: {problem}")
    else:
        rec.send_blueprint(bp)
    logger = Logger(rec, cfg, rate_hz=rate_hz, torque_shaping=torque_shaping)
    logger.send_static()
    n = run.n_rows
    for lo in range(0, n, chunk_rows):
        logger.send({k: run[k][lo:lo + chunk_rows] for k in logger.keys})
    # An event whose time was not a number (written as null) is shown at the start.
    logger.send_events([e if e["t_s"] is not None else {**e, "t_s": 0.0} for e in run.events])
    rec.flush()
    if recording is None:
        rec.disconnect()
    return n


# The fastest loop rate a recording may claim (the live layout decimates by it).
MAX_RATE_HZ = 1e6


def replay_settings(run):
    """(rig config, loop rate in Hz, torque shaping) of a loaded run, from its meta.json: the rig
    snapshot validated as a rig file, the rate a finite positive number, the flag a boolean.
    Anything else is a RecordingError naming meta.json and the bad value (one line, exit 2)."""
    from labrig import config, safe_yaml
    from labrig.record import META_FILE, shown_path

    where = shown_path(run.path / META_FILE)
    meta = run.meta
    if not isinstance(meta.get("rig"), dict) or not meta["rig"]:
        raise RecordingError(f"labrig view: {where}: the recording has no rig snapshot ('rig')")
    try:
        cfg = config.loads(safe_yaml.dump(meta["rig"]), src=f"{where}: rig")
    except BadInput:
        raise
    except (yaml.YAMLError, TypeError, ValueError, KeyError, AttributeError, IndexError, OverflowError,
            RecursionError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise RecordingError(f"labrig view: {where}: the rig snapshot is not a valid rig: {clip(first, 120)}") from None
    slew, gains = meta.get("slew", {}), meta.get("gains", {})
    if not isinstance(slew, dict):
        raise RecordingError(f"labrig view: {where}: 'slew' must be an object, got {show(slew)}")
    rate_hz = slew.get("rate_hz", 1000.0)
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) or not 0.0 < rate_hz <= MAX_RATE_HZ:
        raise RecordingError(f"labrig view: {where}: 'slew.rate_hz' must be a rate in Hz in (0, {MAX_RATE_HZ:g}], "
                             f"got {show(rate_hz)}")
    torque_shaping = gains.get("torque_shaping", False)
    if not isinstance(torque_shaping, bool):
        raise RecordingError(f"labrig view: {where}: 'gains.torque_shaping' must be true or false, "
                             f"got {show(torque_shaping)}")
    return cfg, float(rate_hz), torque_shaping


def replay_command(run_dir) -> list[str]:
    """The command :func:`replay_detached` runs: ``labrig view RUN_DIR`` (a spawned viewer)."""
    return [sys.executable, "-m", "labrig.cli", "view", str(run_dir)]


def replay_detached(run_dir):
    """Start ``labrig view RUN_DIR`` in a process of its own and return at once: a virtual run's
    viewer gets the run from its recording, so the run never waits for a viewer to start (it did,
    ~16 s). Detached (own session, no terminal I/O: a caller reading our stdout/stderr to their
    end must not wait on it), as the viewer it spawns is."""
    return subprocess.Popen(replay_command(run_dir), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True, close_fds=True)


def add_parser(subparsers) -> argparse.ArgumentParser:
    from labrig.live import DEFAULT_SERVE_PORT

    v = subparsers.add_parser("view", help="replay a recorded run in the rerun viewer (same layout as --rerun)")
    v.add_argument("run_dir", metavar="RUN_DIR", help="a run directory written by labrig slew")
    v.add_argument("--save", metavar="FILE.rrd", default=None,
                   help="write the replay to an .rrd file instead of spawning a viewer")
    v.add_argument("--serve", metavar="PORT", nargs="?", const=str(DEFAULT_SERVE_PORT), default=None,
                   help=f"hold the replay in a gRPC server on 127.0.0.1 (port {DEFAULT_SERVE_PORT}, or --serve=PORT) "
                        "and print its URL, for a viewer started by hand (rerun URL); needs no display; "
                        "Ctrl-C ends it")
    v.set_defaults(func=cmd_view)
    return v


def _port(value: str) -> int:
    if not (value.isdigit() and 0 < int(value) < 65536):
        raise BadInput(f"labrig view: --serve=PORT needs a port number 1-65535, got {value[:40]!r}")
    return int(value)


def cmd_view(args: argparse.Namespace) -> int:
    from labrig import live
    from labrig.record import shown_path

    if not Path(args.run_dir).is_dir():
        raise BadInput(f"labrig view: {shown_path(args.run_dir)}: no such run directory")
    if args.save is not None and args.serve is not None:
        raise BadInput("labrig view: --save and --serve cannot be combined")
    port = _port(args.serve) if args.serve is not None else None
    try:
        import rerun  # noqa: F401
    except ImportError:
        raise BadInput("labrig view needs rerun-sdk 0.41 (pip install 'rerun-sdk>=0.41,<0.42')") from None
    if args.save is not None:
        live.check_writable_file(args.save, who="labrig view: --save")
        n = replay(args.run_dir, f"save={args.save}")
        print(f"{n} rows of {args.run_dir} written to {args.save}", file=sys.stderr)
        return 0
    if port is not None:
        return _serve(args.run_dir, port)
    if not live.has_display():
        raise BadInput("labrig view: no display to open a viewer on (DISPLAY and WAYLAND_DISPLAY are unset); "
                       "use --save FILE.rrd, or --serve[=PORT] and a viewer where there is a display")
    replay(args.run_dir, "spawn")
    return 0


def _serve(run_dir, port: int) -> int:
    """``--serve``: the replay in a gRPC server on 127.0.0.1:port (it buffers what it was sent for
    viewers that connect later), until Ctrl-C or SIGTERM (the CLI: exit 130)."""
    from labrig import live

    live.check_port_free(port, who="labrig view: --serve")
    rec = live.new_recording(Path(run_dir).name)
    problem = live.attach_sink(rec, "serve", str(port), None)
    if problem:
        raise BadInput(f"labrig view: {problem}")
    n = replay(run_dir, recording=rec)
    url = live.viewer_url(port)
    print(f"serving {n} rows of {run_dir} at {url}: open it with  rerun {url}  (Ctrl-C ends)",
          file=sys.stderr, flush=True)
    while True:                                  # the server lives as long as this process
        time.sleep(3600.0)
