"""An ``.rrd`` file read back with rerun's own reader, as numpy columns per entity."""

from __future__ import annotations

import collections

import numpy as np


def read_rrd(path) -> dict[str, dict[str, np.ndarray]]:
    """An .rrd read back with rerun's own reader: entity path → {"tick", "time" (s), "values"}
    sorted by tick (scalars: (k,) or (k, m); line strips: (k, points, 2); text logs: a list of
    texts)."""
    from rerun.chunk import RrdReader

    parts: dict[str, list] = collections.defaultdict(list)
    for ch in RrdReader(path).stream().to_chunks():
        if ch.is_static or ch.is_empty:
            continue
        rb = ch.to_record_batch()
        names = rb.schema.names
        cols = {n: rb.column(n) for n in names}
        tick = (np.asarray(cols["tick"].cast("int64").to_numpy(zero_copy_only=False))
                if "tick" in cols else None)
        tm = (cols["time"].cast("int64").to_numpy(zero_copy_only=False) * 1e-9
              if "time" in cols else None)
        if "Scalars:scalars" in cols:
            vals = [np.asarray(v, dtype=float) for v in cols["Scalars:scalars"].to_pylist()]
            vals = np.array([v[0] if v.size == 1 else v for v in vals])
        elif "LineStrips2D:strips" in cols:
            vals = np.array([np.asarray(v[0], dtype=float)
                             for v in cols["LineStrips2D:strips"].to_pylist()])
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
        out[path] = {"tick": None if tick is None else tick[order], "time": tm[order],
                     "values": vals}
    return out
