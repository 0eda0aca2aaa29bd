"""Argument checks shared by the trajectory constructors: ValueErrors that name the field."""

from __future__ import annotations

import numpy as np

Point = tuple[float, float, float]


def as_point(x, field: str) -> Point:
    """A finite 3-vector as a tuple of floats; ValueError naming `field` otherwise."""
    arr = np.asarray(x, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{field} must be a finite 3-vector (x, y, z) in m, got {x!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def as_bounds(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """Flight-space bounds as two (3,) arrays with hi > lo on every axis."""
    lo, hi = np.asarray(as_point(lo, "bounds_lo")), np.asarray(as_point(hi, "bounds_hi"))
    if np.any(hi <= lo):
        raise ValueError(f"bounds_hi = {hi.tolist()} must exceed bounds_lo = {lo.tolist()} "
                         "on every axis")
    return lo, hi


def check_range(field: str, value, low: float, high: float, *, low_open: bool = True,
                high_open: bool = False) -> float:
    """`value` as a float inside (low, high] (ends open or closed as asked)."""
    number = isinstance(value, int | float | np.integer | np.floating) and not isinstance(
        value, bool) and np.isfinite(value)
    ok = number and (value > low if low_open else value >= low) and (
        value < high if high_open else value <= high)
    if not ok:
        lb, hb = "(" if low_open else "[", ")" if high_open else "]"
        raise ValueError(f"{field} = {value!r} is outside the allowed range {lb}{low}, {high}{hb}")
    return float(value)
