"""Reading and writing flight-log files: CSV + JSON sidecar, or Parquet with embedded metadata.

Writes are atomic (temporary files, then rename): an error leaves no half-written file and an
existing file untouched. Reads validate the whole table before returning a `FlightLog`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from cnmhe.io import _schema as S
from cnmhe.io._atomic import atomic_paths
from cnmhe.io._limits import Progress, check_meta_size, read_csv_limited, read_parquet_limited
from cnmhe.io._meta import LogMeta
from cnmhe.io._validate import (
    LogIssue,
    LogValidationError,
    ValidationConfig,
    check_columns,
    raise_for_issues,
    validate_log,
)

META_KEY = b"cnmhe.meta"
SIDECAR_SUFFIX = ".meta.json"
_CSV = (".csv",)
_PARQUET = (".parquet", ".pq")


def sidecar_path(path: str | os.PathLike) -> Path:
    """The metadata sidecar `<file>.meta.json` (flight.csv -> flight.csv.meta.json)."""
    p = Path(path)
    return p.with_name(p.name + SIDECAR_SUFFIX)


def _format(path: Path) -> Literal["csv", "parquet"]:
    suffix = path.suffix.lower()
    if suffix in _CSV:
        return "csv"
    if suffix in _PARQUET:
        return "parquet"
    raise ValueError(f"{str(path)!r}: unknown log format {suffix!r}; allowed suffixes: "
                     f"{_CSV + _PARQUET}")


def write_log(log: S.FlightLog, path: str | os.PathLike,
              attitude: Literal["quaternion", "matrix"] = "quaternion",
              config: ValidationConfig | None = None) -> Path:
    """Write one flight to `path` (.csv with a `.meta.json` sidecar, or .parquet).

    The log is validated first (errors raise `LogValidationError` and nothing is written).
    Floats are written at full precision, so `read_log` returns the same numbers.

    Args:
        log: the flight.
        path: target file; its folder must exist.
        attitude: store q_w..q_z ("quaternion") or r_00..r_22 ("matrix").
        config: validation thresholds.

    Returns:
        The path written.
    """
    path = Path(path)
    fmt = _format(path)
    validate_log(log, source=str(path), config=config)
    cols = log.columns(attitude)
    meta_json = json.dumps(log.meta.as_dict(), indent=2, sort_keys=True)
    table = pa.table({c: (pa.array(v.astype(str)) if c == S.CONTEXT
                          else pa.array(v.astype(np.int8)) if fmt == "csv" and c == S.VALID
                          else pa.array(v)) for c, v in cols.items()})
    if fmt == "csv":
        with atomic_paths([path, sidecar_path(path)]) as (tmp, tmp_meta):
            # Arrow writes each float as the shortest string that reads back exactly (NaN as
            # "nan"); the round-trip test checks it bit for bit.
            pacsv.write_csv(table, tmp, pacsv.WriteOptions(quoting_style="needed"))
            tmp_meta.write_text(meta_json + "\n", encoding="utf-8")
    else:
        table = table.replace_schema_metadata({META_KEY: meta_json.encode("utf-8")})
        with atomic_paths([path]) as (tmp,):
            pq.write_table(table, tmp)
    return path


def _read_meta(path: Path, embedded: bytes | None, cfg: ValidationConfig) -> LogMeta:
    sidecar = sidecar_path(path)
    try:
        if embedded is not None:
            check_meta_size(path, len(embedded), f"the Parquet key {META_KEY.decode()!r}", cfg)
            raw = json.loads(embedded.decode("utf-8"))
        elif sidecar.is_file():
            check_meta_size(path, sidecar.stat().st_size, f"the sidecar {sidecar.name!r}", cfg)
            raw = json.loads(sidecar.read_text(encoding="utf-8"))
        else:
            where = "a Parquet 'cnmhe.meta' key or " if _format(path) == "parquet" else ""
            raise ValueError(f"no metadata: expected {where}the sidecar {sidecar.name!r} "
                             "next to the log; write it (mass, inertia, context; see "
                             "docs/flight_logs.md)")
        return LogMeta.from_dict(raw)
    except LogValidationError:
        raise
    except RecursionError as err:
        issue = LogIssue("metadata", "error", f"{path}: metadata: JSON nested too deeply to "
                         "be metadata. Fix: write it as in docs/flight_logs.md")
        raise LogValidationError([issue]) from err
    except ValueError as err:  # JSONDecodeError and UnicodeDecodeError among them
        issue = LogIssue("metadata", "error", f"{path}: metadata: {err}")
        raise LogValidationError([issue]) from err


def _column(name: str, values: pd.Series, source: str, issues: list[LogIssue]) -> np.ndarray:
    if name == S.CONTEXT:
        return values.astype(str).to_numpy(object)
    if name == S.VALID:
        mapped = values.map(lambda v: {"true": 1, "false": 0}.get(str(v).strip().lower(), v))
        num = np.asarray(pd.to_numeric(mapped, errors="coerce"), dtype=float)
        bad = ~np.isin(num, (0.0, 1.0))
    elif pd.api.types.is_bool_dtype(values):  # true/false is not a position, a time, ...
        num, bad = np.full(len(values), np.nan), values.notna().to_numpy(bool)
    elif pd.api.types.is_numeric_dtype(values):
        num, bad = values.to_numpy(float), np.zeros(len(values), bool)
    else:
        num = np.array(pd.to_numeric(values, errors="coerce"), float)  # a writable copy
        num[values.map(lambda v: isinstance(v, bool | np.bool_)).to_numpy(bool)] = np.nan
        # A text cell becomes NaN under coercion; report it instead of silently dropping it.
        bad = np.isnan(num) & values.notna().to_numpy()
        if bad.any():
            text = values.loc[bad].astype(str).str.strip().str.lower()
            bad[bad] = ~text.isin(["nan", ""]).to_numpy()
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        cell = values.iloc[row]
        cell = cell.item() if isinstance(cell, np.generic) else cell  # False, not np.False_
        issues.append(LogIssue("not_numeric", "error", f"{source}: column '{name}', row {row}: "
                               f"value {cell!r} is not "
                               f"{'0/1' if name == S.VALID else 'a number'}. Fix: repair the cell",
                               name, row))
    return num.astype(bool) if name == S.VALID else num


def _columns(frame: pd.DataFrame, source: str, issues: list[LogIssue]) -> dict:
    cols = {}
    for label, values in frame.items():  # unique names (checked when read), str in CSV and parquet
        c = str(label)
        try:
            cols[c] = (_column(c, values, source, issues) if c in S.KNOWN
                       else values.to_numpy())
        except (TypeError, ValueError) as exc:  # nested lists, mixed objects, ...
            issues.append(LogIssue("not_numeric", "error", f"{source}: column '{c}': "
                                   f"{values.dtype} values that are not numbers ({exc}). "
                                   "Fix: store plain numbers", c))
            cols[c] = np.full(len(frame), np.nan)
    return cols


def read_log(path: str | os.PathLike, config: ValidationConfig | None = None,
             progress: Progress | None = None) -> S.FlightLog:
    """Read and validate one flight written by `write_log` (or by hand in the same schema).

    The file's size, row count and metadata size are checked against `config`'s max_mb,
    max_rows and max_meta_mb before the table is read.

    Args:
        path: a .csv (with its .meta.json sidecar) or .parquet file.
        config: validation thresholds and size limits (ValidationConfig() by default).
        progress: called as progress(message, rows read, rows in total) while reading.

    Raises:
        FileNotFoundError: no such file.
        LogValidationError: every problem found (columns, rows, units, metadata), at once;
            or the one limit the file exceeds, or why it cannot be parsed.
    Warnings:
        LogValidationWarning for fixable problems (small gaps, ignored columns).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no flight log at {str(path)!r}")
    cfg = config or ValidationConfig()
    fmt = _format(path)
    if fmt == "csv":
        frame = read_csv_limited(path, cfg, progress, dtype={S.CONTEXT: str},
                                 keep_default_na=False, na_values=["nan", "NaN", ""])
        embedded = None
    else:
        frame, embedded = read_parquet_limited(path, cfg, progress, META_KEY)
    meta = _read_meta(path, embedded, cfg)
    issues: list[LogIssue] = []
    cols = _columns(frame, str(path), issues)
    # A text cell is also NaN to the later checks: report it once, as text (and a column
    # that is not numbers at all once, as a whole).
    seen = {(i.column, i.row) for i in issues}
    whole = {i.column for i in issues if i.row is None}
    issues += [i for i in check_columns(cols, meta, str(path), cfg)
               if (i.column, i.row) not in seen and i.column not in whole]
    raise_for_issues(issues)
    return S.FlightLog.from_columns(cols, meta)
