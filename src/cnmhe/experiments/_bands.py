"""Frequency bands of the disturbance-force error, and the estimate's lag.

The error e_k = F̂_w,k - F_w,k (N, one row per 50 Hz frame) is split into three bands: below
0.5 Hz, where tracking depends on how far the estimate lags the force; 0.5-2 Hz; and above 2 Hz,
which the position loop of the quadrotor filters out. A small force rms can hide a large
low-frequency part, and a large one can be harmless high-frequency noise; the bands tell the two
apart. NumPy only: these run on finished flight records, outside `jit`.
"""

from __future__ import annotations

import math

import numpy as np

BAND_NAMES = ("low", "mid", "high")
BANDS_HZ = ((0.0, 0.5), (0.5, 2.0), (2.0, math.inf))  # [lo, hi) in Hz, in BAND_NAMES' order

# A bin within this fraction of a band edge lies on the edge: k / (T dt) in floating point can
# miss 0.5 Hz by one ulp, and a bin on an edge belongs to the band above it.
_EDGE_RTOL = 1e-9
# true varies too little to time anything when its variance is below this fraction of its mean
# square (an rms variation under 1e-6 of its size, or true identically zero).
_FLAT_RTOL = 1e-12
# A best integer delay whose residual rms is below this fraction of true's rms variation is an
# exact match: the mean square cannot go lower, so it is not refined.
_EXACT_RTOL = 1e-12


def _check_dt(frame_dt) -> float:
    dt = float(frame_dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"frame_dt must be a positive, finite number of seconds; got {frame_dt!r}")
    return dt


def _as_flights(x, name: str) -> np.ndarray:
    """x as a float64 (B, T, 3) array; (T, 3) becomes one flight."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[-1] != 3 or a.shape[1] < 4 or a.shape[0] < 1:
        raise ValueError(
            f"{name} must be (T, 3) or (B, T, 3) with T >= 4 frames and B >= 1 flights; "
            f"got shape {np.shape(x)}"
        )
    bad = int(np.count_nonzero(~np.isfinite(a)))
    if bad:
        raise ValueError(f"{name} has {bad} non-finite entries (NaN or inf) of {a.size}")
    return a


def _edge_bin(f_hz: float, n_frames: int, dt: float) -> float:
    """The (fractional) rfft bin index of frequency f_hz, snapped to a whole bin when on one."""
    x = f_hz * n_frames * dt
    if not math.isfinite(x):
        return x
    r = round(x)
    return float(r) if abs(x - r) <= _EDGE_RTOL * max(1.0, x) else x


def band_rms(err, frame_dt: float) -> dict[str, float]:
    """Rms of an error signal in each band of BANDS_HZ.

    Each axis of each flight is transformed with a real FFT (no window: a window would break the
    identity below), X_j = sum_k e_k exp(-2 pi i j k / T), and bin j, at j / (T frame_dt) Hz,
    goes to the band [lo, hi) that holds it; 0 Hz (the mean) goes to "low", a bin at exactly
    0.5 Hz to "mid" and one at exactly 2 Hz to "high". By Parseval,

        low^2 + mid^2 + high^2 = (1 / (B T)) sum_b sum_k |e_b,k|^2,

    the mean over frames and flights of the squared error summed over the three axes, so the
    total rms is sqrt(low^2 + mid^2 + high^2). A sinusoid of amplitude A on a whole bin has rms
    A / sqrt(2) in its band.

    Args:
        err: (T, 3) or (B, T, 3) error F̂_w - F_w, N, one row per frame; B flights of equal
            length are pooled (their powers averaged). T >= 4.
        frame_dt: frame period, s (0.02 at 50 Hz).
    Returns:
        {"low": .., "mid": .., "high": ..}: rms of each band, in the unit of err (plain floats).
    Raises:
        ValueError: err not (T, 3) or (B, T, 3) with T >= 4, non-finite entries, or a frame_dt
            that is not a positive, finite number.
    """
    e = _as_flights(err, "err")
    dt = _check_dt(frame_dt)
    n = e.shape[1]
    X = np.fft.rfft(e, axis=1)  # (B, n // 2 + 1, 3)
    # One-sided spectrum: every bin but 0 Hz and (n even) the Nyquist bin also stands for its
    # mirror at negative frequency, so it counts twice.
    w = np.full(X.shape[1], 2.0)
    w[0] = 1.0
    if n % 2 == 0:
        w[-1] = 1.0
    power = w * np.mean(np.sum(np.abs(X) ** 2, axis=-1), axis=0) / n**2  # (bins,), N^2
    j = np.arange(X.shape[1])
    out = {}
    for name, (lo, hi) in zip(BAND_NAMES, BANDS_HZ, strict=True):
        inside = (j >= _edge_bin(lo, n, dt)) & (j < _edge_bin(hi, n, dt))
        out[name] = float(np.sqrt(np.sum(power[inside])))
    return out


def estimate_lag(est, true, frame_dt: float, max_lag_s: float = 0.6) -> float:
    """How far est lags true, s: the delay d >= 0 that minimises

        J(d) = (1 / (B (T - d))) sum_b sum_{k=d}^{T-1} |est_b,k - true_b,k-d|^2,

    the mean square of est(t) - true(t - d) over the frames where both exist, flights pooled.
    J is evaluated at whole frames d = 0 .. D, D = floor(max_lag_s / frame_dt) but at most T // 2
    (so every candidate compares at least half the record), and refined by the vertex of the
    parabola through J(d* - 1), J(d*), J(d* + 1) around the best whole frame d*. A best d* at
    either end of the search range is returned as it is (a minimum at D is a bound, not a
    measurement), and so is an exact match (J(d*) zero to rounding: the residual rms below 1e-12
    of true's rms variation), which no parabola could improve. Elsewhere the record's ends make J
    slightly asymmetric about its minimum, which moves the vertex by about 1e-3 frame over 500.

    Returns nan when true has no variation to time: its variance about each flight's mean,
    summed over axes and pooled, is at most 1e-12 of its mean square (true identically zero
    included).

    Args:
        est: (T, 3) or (B, T, 3) estimate, e.g. F̂_w in N, one row per frame.
        true: the same shape, the signal est should follow (F_w).
        frame_dt: frame period, s.
        max_lag_s: the longest delay searched, s (>= 0).
    Returns:
        the delay in seconds (a plain float in [0, D frame_dt]), or nan as above.
    Raises:
        ValueError: shapes as in band_rms, or est and true of different shapes, non-finite
            entries, frame_dt not positive or max_lag_s negative.
    """
    a = _as_flights(est, "est")
    b = _as_flights(true, "true")
    if a.shape != b.shape:
        raise ValueError(f"est and true must have one shape; got {np.shape(est)} and "
                         f"{np.shape(true)}")
    dt = _check_dt(frame_dt)
    if not (math.isfinite(float(max_lag_s)) and max_lag_s >= 0.0):
        raise ValueError(f"max_lag_s must be a finite number of seconds >= 0; got {max_lag_s!r}")
    n = b.shape[1]
    var = float(np.mean(np.sum((b - b.mean(axis=1, keepdims=True)) ** 2, axis=-1)))
    if var <= _FLAT_RTOL * float(np.mean(np.sum(b**2, axis=-1))):
        return math.nan
    # The 1e-9 keeps 0.14 / 0.02 = 6.999... from losing its last frame.
    top = min(int(math.floor(max_lag_s / dt + 1e-9)), n // 2)
    J = np.array([np.mean(np.sum((a[:, d:] - b[:, : n - d]) ** 2, axis=-1))
                  for d in range(top + 1)])
    i = int(np.argmin(J))
    if i == 0 or i == top or J[i] <= _EXACT_RTOL**2 * var:
        return float(i * dt)
    jm, j0, jp = J[i - 1], J[i], J[i + 1]
    curv = jm - 2.0 * j0 + jp  # >= 0: J[i] is the smallest of the three
    shift = 0.5 * (jm - jp) / curv if curv > 0.0 else 0.0
    return float(min(max(i + shift, 0.0), top) * dt)


def force_diagnostics(F_est, F_true, frame_dt: float, delay_frames: int = 0,
                      warmup_s: float = 1.0) -> dict:
    """Error of a disturbance-force estimate: total rms, its bands and the remaining lag.

    The estimate of frame k is compared with the truth of frame k - delay_frames: in the
    simulated loop the estimator at frame k has seen the force only up to frame k - 1, so
    delay_frames=1 removes the delay the loop itself imposes and lag_s measures the estimator's
    own. Pairs whose estimate frame k is below warmup_s / frame_dt (rounded) are dropped, and so
    are the first delay_frames, which have no truth to compare with.

    Args:
        F_est: (..., T, 3) estimate F̂_w, N, one row per frame; leading axes are flights.
        F_true: the same shape, the true disturbance force F_w, N.
        frame_dt: frame period, s.
        delay_frames: whole frames by which the truth is shifted before comparing (>= 0).
        warmup_s: seconds dropped at the start of every flight (>= 0).
    Returns:
        {"rms", "low", "mid", "high"} in N (band_rms of the aligned error; rms is the total,
        sqrt of the mean over frames and flights of |F̂_w - F_w|^2), "lag_s" (estimate_lag of
        the aligned pair, s; None where estimate_lag gives nan), "units": "N", and the
        "warmup_s" and "delay_frames" used; plain Python values, ready for JSON.
    Raises:
        ValueError: shapes differ or are not (..., T, 3); delay_frames not a whole number >= 0;
            warmup_s negative; fewer than 4 frames left; and band_rms's refusals.
    """
    a, b = np.asarray(F_est, dtype=np.float64), np.asarray(F_true, dtype=np.float64)
    if a.shape != b.shape or a.ndim < 2 or a.shape[-1] != 3:
        raise ValueError(f"F_est and F_true must have one shape (..., T, 3); got {a.shape} and "
                         f"{b.shape}")
    dt = _check_dt(frame_dt)
    if isinstance(delay_frames, bool) or int(delay_frames) != delay_frames or delay_frames < 0:
        raise ValueError(f"delay_frames must be a whole number of frames >= 0; got "
                         f"{delay_frames!r}")
    if not (math.isfinite(float(warmup_s)) and warmup_s >= 0.0):
        raise ValueError(f"warmup_s must be a finite number of seconds >= 0; got {warmup_s!r}")
    for name, x in (("F_est", a), ("F_true", b)):
        bad = int(np.count_nonzero(~np.isfinite(x)))
        if bad:
            raise ValueError(f"{name} has {bad} non-finite entries (NaN or inf) of {x.size}")
    delay = int(delay_frames)
    a, b = a.reshape(-1, *a.shape[-2:]), b.reshape(-1, *b.shape[-2:])
    n = a.shape[1]
    start = max(int(round(warmup_s / dt)), delay)
    if n - start < 4:
        raise ValueError(f"{n} frames leave {max(n - start, 0)} after warmup_s={warmup_s} and "
                         f"delay_frames={delay}; at least 4 are needed")
    est, true = a[:, start:], b[:, start - delay: n - delay]
    bands = band_rms(est - true, dt)
    lag = estimate_lag(est, true, dt)
    return {
        "rms": float(np.sqrt(np.mean(np.sum((est - true) ** 2, axis=-1)))),
        **bands,
        "lag_s": None if math.isnan(lag) else lag,
        "units": "N",
        "warmup_s": float(warmup_s),
        "delay_frames": delay,
    }


def _band_label(lo: float, hi: float) -> str:
    if lo == 0.0:
        return f"< {hi:g} Hz"
    if math.isinf(hi):
        return f"> {lo:g} Hz"
    return f"{lo:g}-{hi:g} Hz"


def format_diagnostics(diag: dict, unit_scale: float = 1e3, unit: str = "mN") -> str:
    """One line from force_diagnostics' dict, e.g.

        force error rms 6.10 mN: < 0.5 Hz 1.21, 0.5-2 Hz 3.15, > 2 Hz 4.13 mN; lag 140 ms

    Args:
        diag: force_diagnostics' dict (rms, low, mid, high in N; lag_s in s or None).
        unit_scale: factor from N to the unit shown (1e3 for mN).
        unit: the unit's name.
    Returns:
        the line (under 100 columns for forces below 1e4 of the unit); "lag n/a" where lag_s is
        None or nan.
    Raises:
        ValueError: a key missing from diag, or unit_scale not positive and finite.
    """
    missing = [k for k in ("rms", *BAND_NAMES, "lag_s") if k not in diag]
    if missing:
        raise ValueError(f"diag lacks {missing}; pass the dict force_diagnostics returns")
    if not (math.isfinite(float(unit_scale)) and unit_scale > 0.0):
        raise ValueError(f"unit_scale must be a positive, finite number; got {unit_scale!r}")
    parts = ", ".join(f"{_band_label(lo, hi)} {diag[name] * unit_scale:.2f}"
                      for name, (lo, hi) in zip(BAND_NAMES, BANDS_HZ, strict=True))
    lag = diag["lag_s"]
    lag_txt = "n/a" if lag is None or math.isnan(lag) else f"{lag * 1e3:.0f} ms"
    return f"force error rms {diag['rms'] * unit_scale:.2f} {unit}: {parts} {unit}; lag {lag_txt}"
