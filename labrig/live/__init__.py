"""Live view of a run in rerun (rerun-sdk 0.41): a streamer that never blocks the loop.

One concept a module:

- :mod:`~labrig.live.stream` — :class:`LiveStream`, the loop's sink (``put_nowait``), and
  :func:`build_stream`, the CLI's helper;
- :mod:`~labrig.live.ring` — the ring of preallocated columns the loop writes, its header's
  named fields (shared memory for a streaming process);
- :mod:`~labrig.live.child` / :mod:`~labrig.live.thread` — the two streaming modes: a process of
  its own for a sink, a thread fitted into the loop's gaps for a caller's own recording;
- :mod:`~labrig.live.batch` — the one batch send both modes use;
- :mod:`~labrig.live.logger` — :class:`Logger`, columns and events to a RecordingStream (the
  live stream's and ``labrig view``'s), :mod:`~labrig.live.columns` its arrow columns,
  :mod:`~labrig.live.entities` the entity paths and series, :mod:`~labrig.live.blueprint` the
  layout;
- :mod:`~labrig.live.sinks` — the ``--rerun`` specs and their checks before a run;
  :mod:`~labrig.live.viewer` — the viewer ``spawn`` starts; :mod:`~labrig.live.recording` — a
  RecordingStream with its sink attached;
- :mod:`~labrig.live.rrd` — an ``.rrd`` file read back.

The beam is reconstructed by :class:`labrig.model.beam_filter.BeamFilter`, beside the model it
inverts.
"""

from labrig.live.blueprint import blueprint
from labrig.live.columns import ArrowColumns
from labrig.live.entities import (
    entity_paths,
    event_text,
    rows_to_columns,
    series_groups,
    stream_keys,
)
from labrig.live.logger import Logger
from labrig.live.recording import APP_ID, attach_sink, new_recording
from labrig.live.rrd import read_rrd
from labrig.live.sinks import (
    DEFAULT_CONNECT_URL,
    DEFAULT_SERVE_PORT,
    LOOPBACK,
    SINKS,
    check_port_free,
    check_sink,
    check_writable_file,
    default_sink,
    has_display,
    parse_sink,
    sink_kind,
)
from labrig.live.stream import LiveStream, build_stream
from labrig.live.viewer import (
    VIEWER_PORT,
    VIEWER_START_S,
    listening,
    spawn_viewer,
    viewer_command,
    viewer_executable,
    viewer_url,
    wait_listening,
)

__all__ = [
    "APP_ID", "DEFAULT_CONNECT_URL", "DEFAULT_SERVE_PORT", "LOOPBACK", "SINKS", "VIEWER_PORT",
    "VIEWER_START_S", "ArrowColumns", "BeamFilter", "LiveStream", "Logger", "attach_sink",
    "blueprint", "build_stream", "check_port_free", "check_sink", "check_writable_file",
    "default_sink", "entity_paths", "event_text", "has_display", "listening", "new_recording",
    "parse_sink", "read_rrd", "rows_to_columns", "series_groups", "sink_kind", "spawn_viewer",
    "stream_keys", "viewer_command", "viewer_executable", "viewer_url", "wait_listening",
]


def __getattr__(name: str):
    # BeamFilter on first use: it imports the model (scipy), which a sink check or a refusal
    # has no need of
    if name == "BeamFilter":
        from labrig.model.beam_filter import BeamFilter

        return BeamFilter
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
