"""Validation results and thresholds: `LogIssue`, `LogValidationError`, `ValidationConfig`.

Every message names the file, the column, the first offending row (0-based data row, with its
time) and the fix, in one format: "<file>: column 'c', row r (t = .. s): what. Fix: how".
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

Severity = Literal["error", "warning"]


@dataclass(frozen=True)
class LogIssue:
    """One problem found in a log. `message` is complete: file, column, row, fix."""

    kind: str
    severity: Severity
    message: str
    column: str | None = None
    row: int | None = None

    def __str__(self) -> str:
        return self.message


class LogValidationError(ValueError):
    """A log failed validation; `issues` holds every problem found (errors and warnings)."""

    def __init__(self, issues: Sequence[LogIssue]):
        self.issues = list(issues)
        errors = self.errors
        lines = [f"{len(errors)} problem(s) in the flight log:"] + [f"  - {i}" for i in errors]
        super().__init__("\n".join(lines))

    @property
    def errors(self) -> list[LogIssue]:
        return [i for i in self.issues if i.severity == "error"]


class LogValidationWarning(UserWarning):
    """A fixable problem in a log (for example a small gap that resampling will mark invalid)."""


@dataclass(frozen=True)
class ValidationConfig:
    """Thresholds of the checks (defaults suit a small quadrotor flying indoors).

    Attributes:
        gap_factor: a step dt > gap_factor * median dt is a gap.
        max_gap_s: gaps up to this long (s) are warnings (resampling marks them invalid);
            longer ones are errors (split the flight).
        quat_tol: allowed | |q| - 1 |.
        rot_tol: allowed max |R^T R - I| for rotation-matrix columns.
        position_limit_m: |p| beyond this looks like millimetres.
        angle_limit_rad: |Euler angle| beyond this looks like degrees.
        rate_limit_rad_s: |omega| beyond this looks like deg/s.
        thrust_ratio: allowed range of mean airborne thrust / (m g).
        airborne_height_m: a row is airborne when p_z > ground_z + airborne_height_m.
        ground_z: ground height in the world frame, m; None: min(0, lowest p_z), i.e. the
            take-off point at z = 0 as Crazyflie and PX4 origins are.
        min_airborne_rows: fewer airborne rows than this skip the thrust check.
        rate_range_hz: plausible (low, high) sample rate; a median step outside it means a
            wrong time unit (milliseconds read as seconds, or the reverse).
        max_rows: a log with more rows is refused before it is read (a Parquet file's row
            count comes from its footer, a CSV's from counting its lines); the default, about
            3 h at 100 Hz, takes about 1.4 GB of memory to read. CLI: --max-log-rows.
        max_mb: a log file larger than this (MB = 10^6 bytes) is refused before it is read.
            CLI: --max-log-mb.
        max_meta_mb: metadata (a sidecar, or a Parquet file's footer) larger than this is
            refused before it is parsed; a log's metadata is normally a few kB.
    """

    gap_factor: float = 5.0
    max_gap_s: float = 1.0
    quat_tol: float = 1e-2
    rot_tol: float = 1e-2
    position_limit_m: float = 100.0
    angle_limit_rad: float = 2 * math.pi
    rate_limit_rad_s: float = 35.0
    thrust_ratio: tuple[float, float] = (0.5, 2.0)
    airborne_height_m: float = 0.05
    ground_z: float | None = None
    min_airborne_rows: int = 10
    rate_range_hz: tuple[float, float] = (1.0, 10_000.0)
    max_rows: int = 1_000_000
    max_mb: float = 512.0
    max_meta_mb: float = 16.0

    def __post_init__(self):
        if isinstance(self.max_rows, bool) or not isinstance(self.max_rows, int) or \
                self.max_rows < 1:
            raise ValueError(f"ValidationConfig.max_rows must be a positive integer, "
                             f"got {self.max_rows!r}")
        for name in ("gap_factor", "max_gap_s", "quat_tol", "rot_tol", "position_limit_m",
                     "angle_limit_rad", "rate_limit_rad_s", "airborne_height_m", "max_mb",
                     "max_meta_mb"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"ValidationConfig.{name} must be a positive number, "
                                 f"got {value!r}")
        lo, hi = self.thrust_ratio
        if not 0 < lo < 1 < hi:
            raise ValueError(f"ValidationConfig.thrust_ratio = {self.thrust_ratio}; need "
                             "0 < low < 1 < high")


class IssueCollector:
    """Collects issues as '<file>: column 'c', row r (t = .. s): what. Fix: ..'."""

    def __init__(self, source: str, t: np.ndarray | None):
        self.source, self.t, self.issues = source, t, []

    def add(self, kind, severity, what, fix, column=None, row=None):
        where = [f"column '{column}'"] if column else []
        if row is not None:
            at = f"row {row}"
            if self.t is not None and 0 <= row < len(self.t) and np.isfinite(self.t[row]):
                at += f" (t = {self.t[row]:.6g} s)"
            where.append(at)
        head = f"{self.source}: " + (", ".join(where) + ": " if where else "")
        self.issues.append(LogIssue(kind, severity, f"{head}{what}. Fix: {fix}", column,
                                    None if row is None else int(row)))



def raise_for_issues(issues: Sequence[LogIssue], warn: bool = True) -> list[LogIssue]:
    """Raise LogValidationError if any issue is an error; else warn and return the warnings."""
    issues = list(issues)
    if any(i.severity == "error" for i in issues):
        raise LogValidationError(issues)
    if warn:
        for i in issues:
            warnings.warn(i.message, LogValidationWarning, stacklevel=3)
    return issues
