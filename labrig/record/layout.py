"""What the writer and the reader of a recording agree on: the files of a run directory, the
format tag, and the column types a recording may hold (numpy name → Arrow type)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pyarrow as pa

from labrig.errors import RecordingError

FORMAT = "labrig-run/1"
META_FILE = "meta.json"
EVENTS_FILE = "events.jsonl"
SAMPLES_FILE = "samples.arrows"

# Kept deliberately small: these are what a DAQ loop produces (volts/physics, counters, sequence
# numbers, flags).
ARROW_TYPES: dict[str, pa.DataType] = {
    "float64": pa.float64(),
    "int64": pa.int64(),
    "bool": pa.bool_(),
    "uint32": pa.uint32(),
}


def arrow_schema(spec: Mapping[str, str]) -> pa.Schema:
    """The Arrow schema of a column spec (name → one of ``ARROW_TYPES``), in its order."""
    return pa.schema([(name, ARROW_TYPES[dtype]) for name, dtype in spec.items()])


def normalise_dtype(name: str, dtype: Any) -> str:
    """The ``ARROW_TYPES`` key of a numpy, pyarrow or string spelling of a column's dtype."""
    if isinstance(dtype, pa.DataType):
        for key, typ in ARROW_TYPES.items():
            if dtype == typ:
                return key
        np_name = str(dtype)
    else:
        try:
            np_name = np.dtype(dtype).name
        except TypeError:
            np_name = repr(dtype)
    if np_name not in ARROW_TYPES:
        raise RecordingError(
            f"column {name!r}: unsupported dtype {np_name}; use one of {', '.join(ARROW_TYPES)}"
        )
    return np_name
