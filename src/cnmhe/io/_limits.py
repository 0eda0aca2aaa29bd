"""Reading a log file within limits: sizes checked before it is read whole, then chunks.

A 65 MB Parquet file of 10 M rows once took 7.8 GB of memory and 50 s to read, with nothing
shown. So before anything is parsed: the file's size against `ValidationConfig.max_mb`; a
Parquet file's footer (its length is in the file's last 8 bytes) against `max_meta_mb` and its
row count (from the footer) against `max_rows`; a CSV's line count (one pass over the bytes in
constant memory) against `max_rows`, and its last row for a cut (fewer fields than the
header). The table is then read CHUNK_ROWS rows at a time, calling
`progress(message, rows read, rows in total)` after each chunk. A file the parser cannot read
(truncated, not UTF-8, not a table) becomes a `LogValidationError` that names it.
"""

from __future__ import annotations

import csv
import os
import struct
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import cast

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from pandas.io.parsers import TextFileReader

from cnmhe.io._issues import LogIssue, LogValidationError, ValidationConfig

Progress = Callable[[str, int, int], None]
MB = 1_000_000
CHUNK_ROWS = 100_000  # rows per chunk, and between two progress calls
_RAISE = "split the flight into shorter logs, or raise the limit"


def refuse(path: Path, kind: str, what: str, fix: str, column: str | None = None
           ) -> LogValidationError:
    """One error about the whole file: '<file>: what. Fix: fix'."""
    return LogValidationError([LogIssue(kind, "error", f"{path}: {what}. Fix: {fix}", column)])


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 160 else text[:157] + "..."


def _exact(kw: dict) -> dict:
    """read_csv options that parse every float exactly (pandas < 3 needs float_precision)."""
    if int(pd.__version__.split(".")[0]) < 3:
        kw.setdefault("float_precision", "round_trip")
    return kw


def read_csv_exact(path: str | os.PathLike, **kw) -> pd.DataFrame:
    """pd.read_csv that parses every float exactly."""
    return pd.read_csv(path, **_exact(kw))


def read_csv_chunks(path: str | os.PathLike, chunksize: int, **kw) -> TextFileReader:
    """read_csv_exact in chunks of `chunksize` rows: a reader to iterate (and close)."""
    # read_csv's overloads cannot see chunksize through **kw; with it, read_csv gives a reader.
    return cast(TextFileReader, pd.read_csv(path, chunksize=chunksize, **_exact(kw)))


def check_file_size(path: Path, config: ValidationConfig | None = None) -> int:
    """The file's size in bytes; LogValidationError if over `config.max_mb`."""
    cfg = config or ValidationConfig()
    size = path.stat().st_size
    if size > cfg.max_mb * MB:
        raise refuse(path, "too_large", f"{size / MB:.3g} MB, larger than the limit of "
                     f"{cfg.max_mb:g} MB", f"{_RAISE} (--max-log-mb on the command line, "
                     "ValidationConfig(max_mb=...) in Python)")
    return size


def check_rows(path: Path, rows: int, config: ValidationConfig) -> None:
    if rows > config.max_rows:
        raise refuse(path, "too_large", f"{rows:,} rows, more than the limit of "
                     f"{config.max_rows:,} rows", f"{_RAISE} (--max-log-rows on the command "
                     "line, ValidationConfig(max_rows=...) in Python)")


def check_meta_size(path: Path, nbytes: int, where: str, config: ValidationConfig) -> None:
    if nbytes > config.max_meta_mb * MB:
        raise refuse(path, "too_large", f"metadata ({where}) is {nbytes / MB:.3g} MB, larger "
                     f"than the limit of {config.max_meta_mb:g} MB; a log's metadata is "
                     "normally a few kB", "shorten its notes, or raise "
                     "ValidationConfig(max_meta_mb=...)")


def check_unique(path: Path, names: Sequence[str]) -> None:
    """A column name given twice is ambiguous: refuse it rather than pick one."""
    counts = Counter(str(c) for c in names)
    twice = sorted(c for c, k in counts.items() if k > 1)
    if twice:
        issues = [LogIssue("duplicate_column", "error", f"{path}: column '{c}': appears "
                           f"{counts[c]} times. Fix: keep one column of each name", c)
                  for c in twice]
        raise LogValidationError(issues)


def _report(progress: Progress | None, path: Path, done: int, total: int) -> None:
    if progress is not None:
        progress(f"reading {path.name}", done, total)


def count_lines(path: Path, block: int = 1 << 20) -> int:
    """Lines in a text file (a last line without a newline counts), in constant memory."""
    n, last = 0, b"\n"
    with open(path, "rb") as f:
        while chunk := f.read(block):
            n, last = n + chunk.count(b"\n"), chunk[-1:]
    return n + (last != b"\n")


def check_last_row(path: Path, n_fields: int, rows: int, block: int = 1 << 16) -> None:
    """Refuse a CSV cut short inside its last row (fewer fields than the header), which pandas
    would fill with NaN. Only the file's last block is read."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        f.seek(max(size - block, 0))
        lines = f.read().rstrip(b"\r\n").rsplit(b"\n", 1)
    if rows < 1 or (len(lines) < 2 and size > block):
        return  # no data row, or a last line too long to judge
    try:
        fields = next(csv.reader([lines[-1].decode("utf-8")]), [])
    except (UnicodeDecodeError, csv.Error):
        return  # the parser reports it
    if 0 < len(fields) < n_fields:
        raise refuse(path, "truncated", f"row {rows - 1}: {len(fields)} of the header's "
                     f"{n_fields} fields: the file looks cut short", "copy it again, or drop "
                     "the incomplete last row")


def read_csv_limited(path: Path, config: ValidationConfig | None = None,
                     progress: Progress | None = None, **kw) -> pd.DataFrame:
    """A CSV within the size and row limits, read in chunks; every failure names the file."""
    cfg = config or ValidationConfig()
    check_file_size(path, cfg)
    rows = max(count_lines(path) - 1, 0)  # an upper bound: blank lines are skipped
    check_rows(path, rows, cfg)
    try:
        header = read_csv_exact(path, header=None, nrows=1, dtype=str, keep_default_na=False)
        names = [str(c) for c in header.iloc[0]] if len(header) else []
        check_unique(path, names)
        check_last_row(path, len(names), rows)
        _report(progress, path, 0, rows)
        chunks, done = [], 0
        with read_csv_chunks(path, CHUNK_ROWS, **kw) as reader:
            for chunk in reader:
                chunks.append(chunk)
                done += len(chunk)
                _report(progress, path, done, rows)
        if len(chunks) != 1:  # none: a header without rows
            return pd.concat(chunks, ignore_index=True) if chunks else read_csv_exact(path, **kw)
        return chunks[0]
    except LogValidationError:
        raise
    except (ValueError, OverflowError) as exc:  # ParserError, UnicodeDecodeError among them
        raise refuse(path, "unreadable", f"not a readable CSV table ({_reason(exc)})",
                     "save it as comma-separated UTF-8 text with one header row "
                     "(docs/flight_logs.md)") from exc


def read_parquet_limited(path: Path, config: ValidationConfig | None = None,
                         progress: Progress | None = None, key: bytes = b"cnmhe.meta"
                         ) -> tuple[pd.DataFrame, bytes | None]:
    """(table, the value of the metadata `key` or None) of a Parquet file within the limits."""
    cfg = config or ValidationConfig()
    size = check_file_size(path, cfg)
    fix = "write it again, or copy it again if it was cut short"
    with open(path, "rb") as f:
        f.seek(max(size - 8, 0))
        tail = f.read(8)
    if size < 12 or tail[4:] != b"PAR1":
        raise refuse(path, "unreadable", "not a Parquet file (it does not end with the Parquet "
                     "marker 'PAR1': truncated, or another format)", fix)
    check_meta_size(path, struct.unpack("<I", tail[:4])[0], "the Parquet footer", cfg)
    try:
        pf = pq.ParquetFile(path)
        check_rows(path, pf.metadata.num_rows, cfg)
        schema = pf.schema_arrow
        check_unique(path, schema.names)
        embedded = (schema.metadata or {}).get(key)
        total, done, batches = pf.metadata.num_rows, 0, []
        _report(progress, path, 0, total)
        for batch in pf.iter_batches(batch_size=CHUNK_ROWS):
            batches.append(batch)
            done += batch.num_rows
            _report(progress, path, done, total)
        frame = pa.Table.from_batches(batches, schema=schema).to_pandas()
    except LogValidationError:
        raise
    except (pa.ArrowException, OSError, ValueError, TypeError) as exc:
        raise refuse(path, "unreadable", f"not a readable Parquet file ({_reason(exc)})",
                     fix) from exc
    return frame, embedded
