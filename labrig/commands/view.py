"""``labrig view RUN_DIR [--save FILE.rrd | --serve[=PORT]]``: replay a recorded run into rerun
with the live layout (``labrig.replay``).

Without ``--save`` or ``--serve`` a viewer is spawned (bound to 127.0.0.1; that needs a display,
checked first). ``--serve`` holds the replay in a gRPC server on 127.0.0.1 until Ctrl-C, for a
viewer started by hand (``rerun URL``). What the machine must provide — the display, a writable
file, a free port — is checked before the recording is read: one line, exit 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from labrig.errors import BadInput, ExitCode
from labrig.replay import replay

NAME = "view"


def add_parser(subparsers: Any, parents: dict[str, argparse.ArgumentParser]) -> None:
    from labrig.live import DEFAULT_SERVE_PORT

    v = subparsers.add_parser(NAME, help="replay a recorded run in the rerun viewer (same layout "
                              "as --rerun)")
    v.add_argument("run_dir", metavar="RUN_DIR", help="a run directory written by labrig slew")
    v.add_argument("--save", metavar="FILE.rrd", default=None,
                   help="write the replay to an .rrd file instead of spawning a viewer")
    v.add_argument("--serve", metavar="PORT", nargs="?", const=str(DEFAULT_SERVE_PORT),
                   default=None,
                   help=f"hold the replay in a gRPC server on 127.0.0.1 (port "
                        f"{DEFAULT_SERVE_PORT}, or --serve=PORT) and print its URL, for a viewer "
                        "started by hand (rerun URL); needs no display; Ctrl-C ends it")
    v.set_defaults(func=run)


def _port(value: str) -> int:
    if not (value.isdigit() and 0 < int(value) < 65536):
        raise BadInput(f"labrig view: --serve=PORT needs a port number 1-65535, got {value[:40]!r}")
    return int(value)


def run(args: argparse.Namespace) -> int:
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
        raise BadInput("labrig view needs rerun-sdk 0.41 "
                       "(pip install 'rerun-sdk>=0.41,<0.42')") from None
    if args.save is not None:
        live.check_writable_file(args.save, who="labrig view: --save")
        n = replay(args.run_dir, f"save={args.save}")
        print(f"{n} rows of {args.run_dir} written to {args.save}", file=sys.stderr)
        return ExitCode.OK
    if port is not None:
        return _serve(args.run_dir, port)
    if not live.has_display():
        raise BadInput("labrig view: no display to open a viewer on (DISPLAY and WAYLAND_DISPLAY "
                       "are unset); use --save FILE.rrd, or --serve[=PORT] and a viewer where "
                       "there is a display")
    replay(args.run_dir, "spawn")
    return ExitCode.OK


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
