"""A recorded run replayed into rerun with the live layout (``labrig view``, and a virtual slew's
viewer afterwards).

The recording's columns and events go through the same :class:`labrig.live.Logger` as the live
stream, so the replay has the same entity paths, timelines and values (see labrig.live).
"""

from __future__ import annotations

import subprocess
import sys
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
    from labrig import config
    from labrig.formats import safe_yaml
    from labrig.record import META_FILE, shown_path

    where = shown_path(run.path / META_FILE)
    meta = run.meta
    if not isinstance(meta.get("rig"), dict) or not meta["rig"]:
        raise RecordingError(f"labrig view: {where}: the recording has no rig snapshot ('rig')")
    try:
        cfg = config.loads(safe_yaml.dump(meta["rig"]), src=f"{where}: rig")
    except BadInput:
        raise
    except (yaml.YAMLError, TypeError, ValueError, KeyError, AttributeError, IndexError,
            OverflowError, RecursionError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise RecordingError(f"labrig view: {where}: the rig snapshot is not a valid rig: "
                             f"{clip(first, 120)}") from None
    slew, gains = meta.get("slew", {}), meta.get("gains", {})
    if not isinstance(slew, dict):
        raise RecordingError(f"labrig view: {where}: 'slew' must be an object, got {show(slew)}")
    rate_hz = slew.get("rate_hz", 1000.0)
    if (isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float))
            or not 0.0 < rate_hz <= MAX_RATE_HZ):
        raise RecordingError(f"labrig view: {where}: 'slew.rate_hz' must be a rate in Hz in "
                             f"(0, {MAX_RATE_HZ:g}], got {show(rate_hz)}")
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
    viewer gets the run from its recording, so the run never waits for a viewer to start (a
    viewer takes seconds to listen). Detached (own session, no terminal I/O: a caller reading our
    stdout/stderr to their end must not wait on it), as the viewer it spawns is."""
    return subprocess.Popen(replay_command(run_dir), stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True, close_fds=True)
