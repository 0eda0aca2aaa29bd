"""Flight records as Parquet tables (one row per 50 Hz frame), written atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from cnmhe.io._atomic import atomic_path

_AXES = {3: ("x", "y", "z"), 4: ("w", "x", "y", "z")}


def record_table(rec, extra_meta: dict | None = None) -> pa.Table:
    """Flatten a FlightRecord (single flight) into columns like p_w_x, q_wb_w, context."""
    cols = {}
    for name, value in rec._asdict().items():
        a = np.asarray(value)
        if a.ndim == 1:
            cols[name] = a
        else:
            for i, ax in enumerate(_AXES[a.shape[1]]):
                cols[f"{name}_{ax}"] = a[:, i]
    table = pa.table(cols)
    if extra_meta:
        meta = {k.encode(): str(v).encode() for k, v in extra_meta.items()}
        table = table.replace_schema_metadata(meta)
    return table


def write_record(rec, path: str | Path, extra_meta: dict | None = None) -> Path:
    """Write the record as Parquet at path (temporary file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        pq.write_table(record_table(rec, extra_meta), tmp)
    return path


def read_record_table(path: str | Path) -> pa.Table:
    return pq.read_table(path)
