"""Crash-safe recording of every controller run.

A run directory holds three files::

    meta.json       written atomically at start (config snapshot, calibration, gains,
                    versions, start time, host, column spec) and again at stop (stop time,
                    exit status/code, events, summary, row count, ``finalised: true``).
    events.jsonl    one JSON object per line, appended and fsynced as each event happens,
                    so interlocks survive a crash even though meta.json is finalised only
                    at stop.
    samples.arrows  full-rate samples as an Arrow IPC *stream*: one schema message, then
                    one record batch per flush, then the end-of-stream marker at close.

Why a stream and not the Arrow *file* format: the file format needs a footer written at
close, so a ``kill -9`` would lose everything; a stream is readable up to its last complete
message. The recorder serialises each message itself (``Schema.serialize``, then its own
encoder for the record batches) and writes it with one ``os.write`` + ``os.fsync``, so there
is no library buffering between "flushed" and "on disk"; the bytes are exactly those
pyarrow's own stream writer produces, so any Arrow reader (``pyarrow.ipc.open_stream``,
polars, arrow-rs) can read a recording.

Start-up order is samples (schema fsynced) → events.jsonl → the reserve (an unlinked file
of space kept for the last writes of a disk that fills; see Recorder) → meta.json; meta.json
is the "commit" of the start, so a directory that has it always has the other two files.
All JSON is strict (RFC 8259): a number that is not finite is written as null.

Reading (``load``) treats a recording as input: whatever its files hold — flipped bytes in
the Arrow metadata, wrong types or missing keys in meta.json, JSON nested without end, a
samples.arrows that is a link to a device or a FIFO, a file that keeps growing — ends in a
:class:`Run` or one RecordingError line, after reading at most ``MAX_*_BYTES`` per file.

The modules, writer and reader over what they share:

    layout        the files of a run directory, the format tag, the column types
    flatbuf       the Arrow IPC framing and message fields; the one flatbuffer walker
    arrow_writer  the record-batch encoder of the loop's hot path
    durable       whole, fsynced, atomic writes; the cut-back of a torn tail; the reserve
    meta          meta.json's start record, the keys the recorder owns, strict JSON
    recorder      the Recorder
    bounded       bounded reads of a recording's files and of their JSON
    arrow_reader  samples.arrows: the stream scanned, checked and read
    reader        load and Run: meta.json and events.jsonl validated, how the run ended
    naming        run directory names and the recording root's check
    messages      the one-line messages' paths and first lines
"""

from labrig.errors import RecordingError
from labrig.record.layout import EVENTS_FILE, FORMAT, META_FILE, SAMPLES_FILE
from labrig.record.messages import shown_path
from labrig.record.naming import check_root, new_run_dir
from labrig.record.reader import Run, load
from labrig.record.recorder import Recorder

__all__ = [
    "EVENTS_FILE",
    "FORMAT",
    "META_FILE",
    "SAMPLES_FILE",
    "RecordingError",
    "Recorder",
    "Run",
    "check_root",
    "load",
    "new_run_dir",
    "shown_path",
]
