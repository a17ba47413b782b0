"""A sweep's output directory: one Parquet file per finished row, and the combined table.

``DIR/rows/s000012-design.parquet`` is written (to a temporary name, fsynced, renamed) the moment
its run is back, so a crash, a kill or Ctrl-C keeps every finished row whole and never a torn
one; ``--resume`` reads the keys (sample, law) there and skips them. ``DIR/sweep.json`` holds the
sweep's fingerprint (a resumed sweep must be the same sweep: the same file and rig). ``DIR/
rows.parquet`` is every finished row in key order, written at the end of a sweep (finished or
interrupted) from the row files.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

from labrig.errors import BadInput

__all__ = ["Store"]

_ROW_FILE = re.compile(r"^s(\d{6,})-(.+)\.parquet$")


def _arrow_schema(columns: dict[str, str]) -> Any:
    import pyarrow as pa

    types = {"int64": pa.int64(), "float64": pa.float64(), "string": pa.string()}
    return pa.schema([(name, types[kind]) for name, kind in columns.items()])


class Store:
    """The rows of one sweep under ``out``; ``columns``: name → Arrow type (row_schema)."""

    def __init__(self, out: Path, columns: dict[str, str], fingerprint: str, src: str) -> None:
        self.out, self.rows_dir = Path(out), Path(out) / "rows"
        self.columns, self.fingerprint, self.src = columns, fingerprint, src
        self.schema = _arrow_schema(columns)

    def open(self, resume: bool) -> set[tuple[int, str]]:
        """Make the directory ready; the keys already finished (``resume``), else refuse a
        directory that holds another sweep's rows or this one's (one line, exit 2)."""
        meta = self.out / "sweep.json"
        if self.out.exists() and not self.out.is_dir():
            raise BadInput(f"labrig sweep: --out {self.out} is not a directory")
        have = self.finished() if self.rows_dir.is_dir() else set()
        if meta.is_file():
            try:
                known = json.loads(meta.read_text()).get("fingerprint")
            except (OSError, ValueError, AttributeError):
                known = None
            if known != self.fingerprint and (have or resume):
                raise BadInput(f"labrig sweep: {self.out} holds the rows of another sweep "
                               f"(fingerprint {str(known)[:16]}, this one's {self.fingerprint}): "
                               "choose another --out")
        if have and not resume:
            raise BadInput(f"labrig sweep: {self.out} holds {len(have)} rows of this sweep: "
                           "--resume to finish it, or choose another --out")
        try:
            self.rows_dir.mkdir(parents=True, exist_ok=True)
            _write_atomic(meta, json.dumps({"fingerprint": self.fingerprint,
                                            "sweep_file": self.src}).encode())
        except OSError as exc:
            raise BadInput(f"labrig sweep: --out {self.out} cannot be written "
                           f"({exc.__class__.__name__}: {exc.strerror})") from None
        return have

    def finished(self) -> set[tuple[int, str]]:
        keys = set()
        for entry in os.scandir(self.rows_dir):
            m = _ROW_FILE.match(entry.name)
            if m and entry.is_file():
                keys.add((int(m.group(1)), m.group(2)))
        return keys

    def path(self, sample: int, law: str) -> Path:
        return self.rows_dir / f"s{sample:06d}-{law}.parquet"

    def write(self, row: dict) -> None:
        """One row's file, whole or not at all."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pylist([{k: row.get(k) for k in self.columns}], schema=self.schema)
        final = self.path(int(row["sample"]), str(row["law"]))
        tmp = final.with_name(f".{final.name}.tmp")
        pq.write_table(table, tmp)
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, final)

    def rows(self) -> list[dict]:
        """Every finished row, in key order (sample, then law)."""
        return self.table().to_pylist()

    def table(self) -> Any:
        import pyarrow as pa
        import pyarrow.parquet as pq

        keys = sorted(self.finished())
        tables = [pq.read_table(self.path(s, law), schema=self.schema) for s, law in keys]
        return pa.concat_tables(tables) if tables else self.schema.empty_table()

    def combine(self) -> Path:
        """DIR/rows.parquet: every finished row in key order (atomically replaced)."""
        import pyarrow.parquet as pq

        final = self.out / "rows.parquet"
        tmp = final.with_name(".rows.parquet.tmp")
        pq.write_table(self.table(), tmp)
        os.replace(tmp, final)
        return final


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
