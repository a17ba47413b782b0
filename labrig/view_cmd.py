"""``labrig view RUN_DIR [--save FILE.rrd]``: replay a recorded run into rerun with the live layout.

The recording's columns and events go through the same :class:`labrig.live.Logger` as the live
stream, so the replay has the same entity paths, timelines and values (see labrig.live).
Without ``--save`` a viewer is spawned (that needs a display).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from labrig.errors import BadInput


def replay(run_dir, sink: str = "spawn", *, recording=None, chunk_rows: int = 100_000) -> int:
    """Send a recorded run to ``sink`` (a ``--rerun`` spec other than off); returns the rows sent."""
    from labrig import config
    from labrig.live import Logger, attach_sink, blueprint, new_recording, parse_sink
    from labrig.record import load

    run = load(run_dir)
    meta = run.meta
    try:
        cfg = config.loads(yaml.safe_dump(meta["rig"]), src=str(meta.get("rig_source", "recording")))
    except KeyError:
        raise BadInput(f"labrig view: {run_dir}: the recording has no rig in its meta") from None
    rate_hz = float(meta.get("slew", {}).get("rate_hz", 1000.0))
    torque_shaping = bool(meta.get("gains", {}).get("torque_shaping", False))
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
    logger.send_events(run.events)
    rec.flush()
    if recording is None:
        rec.disconnect()
    return n


def add_parser(subparsers) -> argparse.ArgumentParser:
    v = subparsers.add_parser("view", help="replay a recorded run in the rerun viewer (same layout as --rerun)")
    v.add_argument("run_dir", metavar="RUN_DIR", help="a run directory written by labrig slew")
    v.add_argument("--save", metavar="FILE.rrd", default=None,
                   help="write the replay to an .rrd file instead of spawning a viewer")
    v.set_defaults(func=cmd_view)
    return v


def cmd_view(args: argparse.Namespace) -> int:
    if not Path(args.run_dir).is_dir():
        raise BadInput(f"labrig view: {args.run_dir}: no such run directory")
    try:
        import rerun  # noqa: F401
    except ImportError:
        raise BadInput("labrig view needs rerun-sdk 0.41 (pip install 'rerun-sdk>=0.41,<0.42')") from None
    sink = f"save={args.save}" if args.save else "spawn"
    n = replay(args.run_dir, sink)
    if args.save:
        print(f"{n} rows of {args.run_dir} written to {args.save}", file=sys.stderr)
    return 0
