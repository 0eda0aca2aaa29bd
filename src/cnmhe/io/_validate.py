"""Flight-log validation, before anything runs on a log.

Every check reports *all* the problems it finds, each naming the file, the column, the first
offending row (0-based data row) and the fix. Errors raise one `LogValidationError` carrying the
whole list; fixable things (small gaps, ignored columns) become `LogValidationWarning`s.
Checks: missing columns; time order, duplicates, gaps and unit; NaN / inf; quaternion norm and
rotation matrices; implausible units (mm, degrees, deg/s, motor commands); the context being
constant; thrust against the mass; at least 2 rows marked valid.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from cnmhe.dynamics import GRAVITY
from cnmhe.io import _schema as S
from cnmhe.io._issues import (
    IssueCollector,
    LogIssue,
    LogValidationError,
    LogValidationWarning,
    ValidationConfig,
    raise_for_issues,
)
from cnmhe.io._meta import LogMeta

__all__ = ["LogIssue", "LogValidationError", "LogValidationWarning", "ValidationConfig",
           "check_angles", "check_columns", "raise_for_issues", "validate_columns",
           "validate_log"]


def _first(mask: np.ndarray) -> int | None:
    hits = np.flatnonzero(mask)
    return int(hits[0]) if len(hits) else None


def check_columns(cols: Mapping[str, np.ndarray], meta: LogMeta | None, source: str = "<memory>",
                  config: ValidationConfig | None = None) -> list[LogIssue]:
    """All problems of a table of schema columns (name -> (T,) array); raises nothing.

    Args:
        cols: columns as read (numeric columns as float arrays, context as strings, valid bool).
        meta: the log's metadata (None skips the checks that need the mass or the thrust map).
        source: file name used in the messages.
        config: thresholds (ValidationConfig() by default).
    """
    cfg = config or ValidationConfig()
    t = np.asarray(cols[S.TIME], float) if S.TIME in cols else None
    rep = IssueCollector(source, t)
    for c in cols:
        if c not in S.KNOWN:
            rep.add("unknown_column", "warning", "not a schema column, ignored",
                    "rename it to a schema column (docs/flight_logs.md) or drop it", column=c)
    _check_missing(cols, meta, rep)
    lengths = {c: len(v) for c, v in cols.items()}
    if len(set(lengths.values())) > 1:
        rep.add("length", "error", f"columns differ in length: {lengths}",
                "give every column one value per row")
        return rep.issues
    valid = np.asarray(cols[S.VALID], bool) if S.VALID in cols else None
    if valid is not None and len(valid) >= 2 and valid.sum() < 2:
        what = ("no valid row: every row has valid = 0" if not valid.any() else
                "only 1 valid row; a log needs at least 2")
        rep.add("no_valid_rows", "error", what, "set valid = 1 on the rows that hold data, or "
                "leave this file out", column=S.VALID)
    if t is not None:
        _check_time(t, cfg, rep)
    _check_finite(cols, valid, rep)
    _check_attitude(cols, valid, cfg, rep)
    _check_units(cols, meta, cfg, rep)
    _check_context(cols, meta, rep)
    if meta is not None and t is not None:
        _check_thrust(cols, meta, valid, cfg, rep)
    return rep.issues


def _check_missing(cols, meta, rep):
    for c in S.REQUIRED:
        if c not in cols:
            rep.add("missing_column", "error", "missing (required)",
                    f"add it; required columns are {list(S.REQUIRED)} plus an attitude group "
                    "(q_w..q_z or r_00..r_22) and thrust (or motor_1..motor_4)", column=c)
    has_q = [c in cols for c in S.QUATERNION]
    has_r = [c in cols for c in S.ROTATION]
    if not all(has_q) and not all(has_r):
        group, present = (S.ROTATION, has_r) if any(has_r) and not any(has_q) else (
            S.QUATERNION, has_q)
        for c, ok in zip(group, present, strict=True):
            if not ok:
                rep.add("missing_column", "error", "missing (attitude)",
                        "give all of q_w, q_x, q_y, q_z (scalar first, body to world) or all "
                        "of r_00 .. r_22 (rotation matrix body to world)", column=c)
    if S.THRUST not in cols:
        missing = [c for c in S.MOTORS if c not in cols]
        fix = ("give thrust (collective, N) or all of motor_1 .. motor_4 with a thrust map in "
               "the metadata")
        if len(missing) == len(S.MOTORS):
            rep.add("missing_column", "error", "missing (and no motor_1 .. motor_4)", fix,
                    column=S.THRUST)
        elif missing:
            for c in missing:
                rep.add("missing_column", "error", "missing (motor group incomplete, no "
                        "thrust)", fix, column=c)
        elif meta is not None and meta.thrust_map is None:
            rep.add("missing_metadata", "error", "motor commands without a thrust map",
                    "add thrust_map {'a', 'b', 'c0', 'command_max'} (F = a c^2 + b c + c0 per "
                    "motor) to the metadata, or give a thrust column", column="motor_1")
    for group in (S.MOMENT, S.RESIDUAL, S.ACCEL, *((S.MOTORS,) if S.THRUST in cols else ())):
        have = [c for c in group if c in cols]
        if have and len(have) < len(group):
            rep.add("partial_group", "warning", f"only {have} of {list(group)} present; the "
                    "group is ignored", "give all of its columns or none", column=have[0])


def _check_time(t, cfg, rep):
    if len(t) < 2:
        rep.add("too_short", "error", f"{len(t)} row(s)", "a log needs at least 2 samples",
                column=S.TIME)
        return
    dt = np.diff(t)
    back = _first(dt < 0)
    if back is not None:
        n = int(np.sum(dt < 0))
        rep.add("time_order", "error", f"time goes backwards (t = {t[back + 1]:.6g} s after "
                f"{t[back]:.6g} s; {n} such step(s))", "sort the rows by time or fix the "
                "clock (wrapped counter, merged files)", column=S.TIME, row=back + 1)
    dup = _first(dt == 0)
    if dup is not None:
        n = int(np.sum(dt == 0))
        rep.add("time_duplicate", "error", f"duplicated timestamp t = {t[dup]:.6g} s "
                f"({n} duplicate(s))", "drop repeated rows or merge them", column=S.TIME,
                row=dup + 1)
    pos = dt[dt > 0]
    if back is None and dup is None and len(pos):
        med = float(np.median(pos))
        gaps = np.flatnonzero(dt > cfg.gap_factor * med)
        long = gaps[dt[gaps] > cfg.max_gap_s]
        if len(long):
            k = int(long[0])
            rep.add("gap", "error", f"gap of {dt[k]:.6g} s after t = {t[k]:.6g} s (median step "
                    f"{med:.3g} s; {len(long)} gap(s) longer than max_gap_s = {cfg.max_gap_s} s)",
                    "split the flight at the gap into separate files", column=S.TIME, row=k + 1)
        short = np.setdiff1d(gaps, long)
        lo, hi = cfg.rate_range_hz
        if not lo <= 1.0 / med <= hi:
            rep.add("units_time", "error", f"median step {med:.6g} s is a rate of "
                    f"{1.0 / med:.6g} Hz, outside [{lo:g}, {hi:g}] Hz", "give t in seconds "
                    "(scale 0.001 for milliseconds, 1e-6 for microseconds)", column=S.TIME)
        if len(short):
            k = int(short[0])
            rep.add("gap", "warning", f"gap of {dt[k]:.6g} s after t = {t[k]:.6g} s (median "
                    f"step {med:.3g} s; {len(short)} gap(s) over {cfg.gap_factor} x median)",
                    "resample_log marks the samples inside gaps invalid", column=S.TIME,
                    row=k + 1)


def _check_finite(cols, valid, rep):
    for c in S.NUMERIC:
        if c not in cols:
            continue
        x = np.asarray(cols[c], float)
        bad = ~np.isfinite(x)
        if valid is not None and c != S.TIME:
            bad &= valid  # rows marked invalid hold NaN on purpose
        row = _first(bad)
        if row is not None:
            kind = "NaN" if np.isnan(x[row]) else "infinite"
            rep.add("non_finite", "error", f"{kind} value ({int(bad.sum())} bad row(s))",
                    "drop or repair those rows, or set valid = 0 on them", column=c, row=row)


def _used(valid, n):
    return np.ones(n, bool) if valid is None else valid


def _check_attitude(cols, valid, cfg, rep):
    if all(c in cols for c in S.QUATERNION):
        q = np.stack([np.asarray(cols[c], float) for c in S.QUATERNION], -1)
        with np.errstate(over="ignore", invalid="ignore"):  # an overflow is an error below
            err = np.abs(np.linalg.norm(q, axis=-1) - 1.0)
        # rows with non-finite entries are reported by the non-finite check; a finite one whose
        # norm overflows (components of 1e308) is far from 1 and reported here
        finite = np.all(np.isfinite(q), -1)
        row = _first((err > cfg.quat_tol) & _used(valid, len(q)) & finite)
        if row is not None:
            rep.add("quat_norm", "error", f"quaternion norm {np.linalg.norm(q[row]):.6g} is far "
                    f"from 1 (tolerance {cfg.quat_tol})", "check that q_w..q_z hold a unit "
                    "quaternion in w, x, y, z order (not Euler angles, not scaled)",
                    column="q_w", row=row)
    elif all(c in cols for c in S.ROTATION):
        R = np.stack([np.asarray(cols[c], float) for c in S.ROTATION], -1).reshape(-1, 3, 3)
        with np.errstate(over="ignore", invalid="ignore"):  # an overflow is an error below
            err = np.max(np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)), axis=(-1, -2))
            det = np.linalg.det(np.where(np.isfinite(R), R, 0.0))
        finite = np.all(np.isfinite(R), axis=(-1, -2))
        bad = ((err > cfg.rot_tol) | (det < 0)) & _used(valid, len(R)) & finite
        row = _first(bad)
        if row is not None:
            rep.add("rotation", "error", f"not a rotation matrix (max |R^T R - I| = "
                    f"{err[row]:.3g}, det = {det[row]:.3g})", "give r_ij = R_wb[i, j], "
                    "row-major, body to world", column="r_00", row=row)


def _check_range(cols, names, limit, what, fix, kind, rep):
    for c in names:
        if c in cols:
            x = np.asarray(cols[c], float)
            row = _first(np.abs(np.where(np.isfinite(x), x, 0.0)) > limit)
            if row is not None:
                rep.add(kind, "error", f"|{c}| = {abs(x[row]):.6g} exceeds {limit:.4g}, {what}",
                        fix, column=c, row=row)


def _check_units(cols, meta, cfg, rep):
    _check_range(cols, S.POSITION, cfg.position_limit_m, "which looks like millimetres",
                 "give positions in metres (scale 0.001 if the source is in mm)",
                 "units_position", rep)
    _check_range(cols, S.RATE, cfg.rate_limit_rad_s, "which looks like deg/s",
                 "give body rates in rad/s (scale pi/180 if the source is in deg/s)",
                 "units_rate", rep)
    tm = None if meta is None else meta.thrust_map
    if tm is not None and tm.command_max is not None and S.THRUST not in cols:
        for c in S.MOTORS:
            if c in cols:
                x = np.asarray(cols[c], float)
                bad = np.isfinite(x) & ((x < 0) | (x > tm.command_max * (1 + 1e-9)))
                row = _first(bad)
                if row is not None:
                    rep.add("units_motor", "error", f"command {x[row]:.6g} outside [0, "
                            f"command_max = {tm.command_max:.6g}]", "give commands in the "
                            "thrust map's unit or fix thrust_map.command_max", column=c, row=row)


def check_angles(angles: np.ndarray, column: str, source: str, t: np.ndarray | None = None,
                 config: ValidationConfig | None = None) -> list[LogIssue]:
    """Issues for Euler angles said to be in rad that look like degrees (|angle| > 2 pi)."""
    rep = IssueCollector(source, t)
    limit = (config or ValidationConfig()).angle_limit_rad
    _check_range({column: angles}, (column,), limit, "which looks like degrees",
                 "declare the angle unit as degrees (angle_unit='deg')", "units_angle", rep)
    return rep.issues


def _check_context(cols, meta, rep):
    if S.CONTEXT in cols:
        labels = np.asarray(cols[S.CONTEXT], object)
        row = _first(labels != labels[0]) if len(labels) else None
        if row is not None:
            rep.add("context", "error", f"context changes from {labels[0]!r} to "
                    f"{labels[row]!r}; the context is constant per flight",
                    "split the log into one file per context", column=S.CONTEXT, row=row)
        elif len(labels) and meta is not None and labels[0] != meta.context:
            rep.add("context", "error", f"context {labels[0]!r} differs from the metadata's "
                    f"{meta.context!r}", "make the column and the metadata agree",
                    column=S.CONTEXT, row=0)
    if S.CONTEXT_VALUE in cols:
        x = np.asarray(cols[S.CONTEXT_VALUE], float)
        row = _first(np.isfinite(x) & (x != x[0])) if len(x) else None
        if row is not None:
            rep.add("context", "error", "context_value is not constant per flight",
                    "split the log into one file per context", column=S.CONTEXT_VALUE, row=row)
        elif (len(x) and meta is not None and len(meta.context_value) == 1
              and x[0] != meta.context_value[0]):
            rep.add("context", "error", f"context_value {float(x[0])!r} differs from the "
                    f"metadata's {meta.context_value[0]!r}", "make the column and the metadata "
                    "agree",
                    column=S.CONTEXT_VALUE, row=0)


def _check_thrust(cols, meta, valid, cfg, rep):
    if S.THRUST in cols:
        f, column = np.asarray(cols[S.THRUST], float), S.THRUST
    elif all(c in cols for c in S.MOTORS) and meta.thrust_map is not None:
        motors = np.stack([np.asarray(cols[c], float) for c in S.MOTORS], -1)
        f, column = np.sum(meta.thrust_map(motors), -1), "motor_1"
    else:
        return
    if "p_z" not in cols:
        return
    z = np.asarray(cols["p_z"], float)
    ok = np.isfinite(z) & np.isfinite(f) & _used(valid, len(z))
    if not ok.any():
        return
    ground = cfg.ground_z if cfg.ground_z is not None else min(0.0, float(np.min(z[ok])))
    air = ok & (z > ground + cfg.airborne_height_m)
    if air.sum() < cfg.min_airborne_rows:
        return
    mg = meta.mass * GRAVITY
    ratio = float(np.mean(f[air])) / mg
    lo, hi = cfg.thrust_ratio
    if not lo <= ratio <= hi:
        rep.add("thrust_mass", "error", f"mean airborne thrust {ratio * mg:.4g} N is "
                f"{ratio:.3g} x m g (m = {meta.mass:.4g} kg, m g = {mg:.4g} N), outside "
                f"[{lo}, {hi}] x m g over {int(air.sum())} airborne rows from this one on",
                "give thrust in newtons (not grams, PWM or normalised), check the mass (kg) "
                "and the thrust map", column=column, row=_first(air))


def validate_columns(cols: Mapping[str, np.ndarray], meta: LogMeta | None,
                     source: str = "<memory>", config: ValidationConfig | None = None
                     ) -> list[LogIssue]:
    """`check_columns`, then raise on errors; returns (and warns) the warnings."""
    return raise_for_issues(check_columns(cols, meta, source, config))


def validate_log(log: S.FlightLog, source: str = "<memory>",
                 config: ValidationConfig | None = None) -> list[LogIssue]:
    """Validate a FlightLog (built in memory or by an importer); returns the warnings."""
    return validate_columns(log.columns(), log.meta, source, config)
