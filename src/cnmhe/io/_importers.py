"""Machinery shared by the importers: reading foreign tables, aligning timelines, finishing.

Every importer turns a foreign log into schema columns in SI units and our frames, then calls
`finish`, which validates them (the same checks as `read_log`, plus the importer's own issues)
and builds the FlightLog. Conversions are explicit arguments of each importer, never guessed.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from cnmhe.io import _schema as S
from cnmhe.io._frames import align_hemisphere, interp_linear
from cnmhe.io._limits import read_csv_limited
from cnmhe.io._meta import LogMeta
from cnmhe.io._validate import LogIssue, ValidationConfig, check_columns, raise_for_issues


def read_table(path: str | os.PathLike, config: ValidationConfig | None = None) -> pd.DataFrame:
    """A foreign CSV as read (floats at full precision, column names stripped of spaces),
    within `config`'s size limits (checked before it is parsed)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no log file at {str(path)!r}")
    frame = read_csv_limited(path, config, skipinitialspace=True)
    frame.columns = [str(c).strip() for c in frame.columns]
    return frame


def missing_issues(present: Iterable[object], needed: Sequence[str], source: str, why: str
                   ) -> list[LogIssue]:
    """One error per needed source column absent from `present` (the columns there are)."""
    present = [str(c) for c in present]
    have = ", ".join(present[:12]) + (" ..." if len(present) > 12 else "")
    return [LogIssue("missing_column", "error", f"{source}: column '{c}': missing ({why}). "
                     f"Fix: log it, or pick the option that matches your columns (present: "
                     f"{have})", c) for c in needed if c not in present]


def numeric(frame: pd.DataFrame, name: str, scale: float = 1.0) -> np.ndarray:
    """A source column as float64 (text cells become NaN and fail validation), times scale."""
    return np.asarray(pd.to_numeric(frame[name], errors="coerce"), dtype=float) * scale


def align(base_t: np.ndarray, others: Sequence[tuple[np.ndarray, Mapping[str, np.ndarray]]]
          ) -> tuple[np.ndarray, list[dict[str, np.ndarray]], int]:
    """Put several streams on the base stream's times, inside the span they all cover.

    Args:
        base_t: (T,) times of the base stream, s.
        others: (times (N,), {name: (N, ...) values}) per other stream; quaternion values
            (names starting with "q") are made sign-continuous before the linear
            interpolation, and every stream is interpolated linearly. Other streams are
            sorted by time and a repeated timestamp keeps its first sample.

    Returns:
        (kept base times, the other streams interpolated onto them, number of base rows
        dropped for lying outside the common span).
    """
    lo = max([base_t[0]] + [t[0] for t, _ in others])
    hi = min([base_t[-1]] + [t[-1] for t, _ in others])
    keep = (base_t >= lo) & (base_t <= hi)
    t = base_t[keep]
    out = []
    for ts, values in others:
        # Sorted, and a repeated timestamp keeps its first sample: interpolating across a zero
        # step would divide by zero.
        ts, order = np.unique(ts, return_index=True)
        streams = {}
        for name, v in values.items():
            v = np.asarray(v, float)[order]
            if name.startswith("q") and v.ndim == 2 and v.shape[1] == 4:
                v = align_hemisphere(v)
            streams[name] = interp_linear(ts, v, t)
        out.append(streams)
    return t, out, int((~keep).sum())


def finish(cols: dict[str, np.ndarray], meta: LogMeta, source: str,
           config: ValidationConfig | None = None, issues: Sequence[LogIssue] = ()
           ) -> S.FlightLog:
    """Validate imported schema columns (all problems at once), normalise q, build the log."""
    found = list(issues) + check_columns(cols, meta, source, config)
    raise_for_issues(found)
    if all(c in cols for c in S.QUATERNION):
        # Sources store float32 quaternions; normalising after the norm check is safe.
        q = np.stack([cols[c] for c in S.QUATERNION], -1)
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
        cols = {**cols, **{c: q[:, k] for k, c in enumerate(S.QUATERNION)}}
    return S.FlightLog.from_columns(cols, meta)


def put(cols: dict[str, np.ndarray], names: Sequence[str], values: np.ndarray) -> None:
    """Store the (T, k) array `values` as the k columns `names`."""
    for k, c in enumerate(names):
        cols[c] = np.asarray(values[:, k], float)
