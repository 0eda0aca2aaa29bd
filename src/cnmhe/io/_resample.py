"""Resampling a log onto the estimator's fixed rate (50 Hz by default, the paper's MHE rate).

Vectors are interpolated linearly, quaternions by slerp, labels held (zero-order hold). A grid
time that falls inside a gap of the source, or next to an invalid source sample, is *not*
fabricated: its values are NaN and its `valid` flag False, so the estimator predicts through it
as it does through a lost packet. The report says what was done, for the caller to print or save.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cnmhe.io._frames import bracket, interp_linear, interp_quat
from cnmhe.io._schema import FlightLog

_LINEAR = ("p_w", "v_w", "omega_b", "thrust", "motors", "M_b", "F_res_w", "acc_b")
_HOLD = ("context", "context_value")
_EXACT = 1e-9  # grid weights closer than this to a sample count as hitting it


@dataclass(frozen=True)
class ResampleReport:
    """What `resample_log` did.

    Attributes:
        rate_hz: target rate.
        resampled: False when the log was already uniform at rate_hz (returned unchanged).
        reason: why it was (or was not) resampled.
        n_in, n_out: sample counts before and after.
        dt_in: (min, median, max) source step, s.
        n_in_unused: source samples not used because invalid or non-finite.
        n_invalid: output samples marked invalid (inside gaps or next to unused samples).
        gaps: (t_start, t_end) of each source gap (step > gap_factor x median step), s.
        methods: field -> "linear" | "slerp" | "hold".
    """

    rate_hz: float
    resampled: bool
    reason: str
    n_in: int
    n_out: int
    dt_in: tuple[float, float, float]
    n_in_unused: int
    n_invalid: int
    gaps: tuple[tuple[float, float], ...] = ()
    methods: dict[str, str] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["gaps"] = [list(g) for g in self.gaps]
        d["dt_in"] = list(self.dt_in)
        return d

    def to_json(self) -> str:
        return json.dumps(self.as_dict(), indent=2)

    def summary(self) -> str:
        """A few human-readable lines."""
        lo, med, hi = self.dt_in
        head = (f"resampled to {self.rate_hz:g} Hz" if self.resampled
                else f"not resampled (already uniform at {self.rate_hz:g} Hz)")
        lines = [f"{head}: {self.reason}",
                 f"  samples: {self.n_in} in -> {self.n_out} out; source step min/median/max "
                 f"{lo:.4g}/{med:.4g}/{hi:.4g} s",
                 f"  {self.n_in_unused} source sample(s) unused (invalid or non-finite), "
                 f"{self.n_invalid} output sample(s) marked invalid",
                 f"  {len(self.gaps)} gap(s)" + "".join(f"; {a:.4g}-{b:.4g} s"
                                                       for a, b in self.gaps[:5])]
        if self.methods:
            lines.append("  methods: " + ", ".join(f"{k} {v}" for k, v in self.methods.items()))
        return "\n".join(lines)


def _usable(log: FlightLog) -> np.ndarray:
    ok = np.array(log.valid, bool)
    for name in (*_LINEAR, "q_wb"):
        x = getattr(log, name)
        if x is not None:
            ok &= np.all(np.isfinite(x.reshape(len(log), -1)), axis=-1)
    return ok


def resample_log(log: FlightLog, rate_hz: float = 50.0, gap_factor: float = 5.0,
                 rtol: float = 1e-6) -> tuple[FlightLog, ResampleReport]:
    """Resample `log` onto t0 + k / rate_hz, k = 0 .. floor((t_end - t0) rate_hz).

    Args:
        log: the flight (times increasing).
        rate_hz: target rate, Hz.
        gap_factor: a source step longer than gap_factor x median step is a gap.
        rtol: a log whose steps all equal 1 / rate_hz within rtol (relative), with every sample
            valid, is returned unchanged.

    Returns:
        (new log, report). The new log's meta.notes["resample"] holds the report.
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"resample_log: rate_hz must be a positive number, got {rate_hz!r}")
    if not (math.isfinite(gap_factor) and gap_factor > 1):
        raise ValueError(f"resample_log: gap_factor must be a number above 1, got {gap_factor!r}")
    t = log.t
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise ValueError(f"resample_log: times must increase; row {k} has t = {t[k]:.6g} s "
                         f"after {t[k - 1]:.6g} s (validate the log first)")
    med = float(np.median(dt))
    dt_in = (float(dt.min()), med, float(dt.max()))
    usable = _usable(log)
    step = 1.0 / rate_hz
    uniform = bool(np.all(np.abs(dt - step) <= rtol * step))
    gap_rows = np.flatnonzero(dt > gap_factor * med)
    gaps = tuple((float(t[k]), float(t[k + 1])) for k in gap_rows)
    if uniform and usable.all():
        report = ResampleReport(rate_hz, False, f"steps equal 1/{rate_hz:g} s within {rtol:g}",
                                len(t), len(t), dt_in, 0, 0, gaps)
        return log, report

    n_out = int(math.floor((t[-1] - t[0]) * rate_hz + _EXACT)) + 1
    t_new = t[0] + np.arange(n_out) * step
    i, u = bracket(t, t_new)
    at_lo, at_hi = u < _EXACT, u > 1 - _EXACT
    in_gap = np.zeros(len(t) - 1, bool)
    in_gap[gap_rows] = True
    valid = np.where(at_lo, usable[i], np.where(at_hi, usable[i + 1],
                                                usable[i] & usable[i + 1] & ~in_gap[i]))
    held = np.where(at_hi, i + 1, i)  # zero-order hold: the last sample at or before t_new

    methods: dict[str, str] = {}
    changes: dict[str, Any] = {"t": t_new, "valid": valid}
    with np.errstate(invalid="ignore"):  # NaN in unused samples lands only in invalid rows
        for name in _LINEAR:
            x = getattr(log, name)
            if x is not None:
                y = interp_linear(t, np.where(usable.reshape((-1,) + (1,) * (x.ndim - 1)),
                                              x, 0.0), t_new)
                changes[name] = np.where(valid.reshape((-1,) + (1,) * (x.ndim - 1)), y, np.nan)
                methods[name] = "linear"
        q = np.where(usable[:, None], log.q_wb, np.array([1.0, 0.0, 0.0, 0.0]))
        changes["q_wb"] = np.where(valid[:, None], interp_quat(t, q, t_new), np.nan)
        methods["q_wb"] = "slerp"
    for name in _HOLD:
        x = getattr(log, name)
        if x is not None:
            changes[name] = x[held]
            methods[name] = "hold"

    even = bool(np.all(np.abs(dt - med) <= rtol * med))
    reason = (f"uneven steps ({dt_in[0]:.4g} to {dt_in[2]:.4g} s)" if not even
              else f"rate {1 / med:.4g} Hz -> {rate_hz:g} Hz" if not uniform
              else "invalid source samples")
    report = ResampleReport(rate_hz, True, reason, len(t), n_out, dt_in,
                            int((~usable).sum()), int((~valid).sum()), gaps, methods)
    meta = dataclasses.replace(log.meta, notes={**log.meta.notes, "resample": report.as_dict()})
    return dataclasses.replace(log, meta=meta, **changes), report
