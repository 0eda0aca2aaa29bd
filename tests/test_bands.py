"""Band rms, lag and force diagnostics against hand-derived answers: sinusoids on whole FFT bins
(rms A / sqrt(2) in their band), Parseval, delayed copies of a band-limited signal, the loop's
one-frame delay, and the refusals."""

import json
import math

import numpy as np
import pytest

from cnmhe.experiments._bands import (
    BAND_NAMES,
    BANDS_HZ,
    band_rms,
    estimate_lag,
    force_diagnostics,
    format_diagnostics,
)

DT = 0.02  # 50 Hz frames
T = 500  # 10 s: 0.2, 0.5, 1, 2 and 5 Hz all make whole numbers of periods


def _t(n=T):
    return np.arange(n) * DT


def _smooth(t, seed=0):
    """(len(t), 3) band-limited signal (0.3-1.3 Hz), defined at any time, fractional ones too."""
    rng = np.random.default_rng(seed)
    freqs = np.array([0.3, 0.7, 1.3])
    amp = rng.uniform(0.5, 1.5, (3, 3))
    phase = rng.uniform(0.0, 2 * np.pi, (3, 3))
    arg = 2 * np.pi * freqs[None, :, None] * np.asarray(t)[:, None, None] + phase[None]
    return np.sum(amp[None] * np.sin(arg), axis=1)


def test_bands_are_the_documented_ones():
    assert BAND_NAMES == ("low", "mid", "high")
    assert BANDS_HZ == ((0.0, 0.5), (0.5, 2.0), (2.0, math.inf))


def test_sinusoids_land_in_their_bands():
    t = _t()
    A = (0.03, 0.05, 0.02)  # N, on x, y, z
    err = np.stack([A[0] * np.sin(2 * np.pi * 0.2 * t + 0.3),
                    A[1] * np.sin(2 * np.pi * 1.0 * t + 1.1),
                    A[2] * np.cos(2 * np.pi * 5.0 * t)], axis=-1)
    got = band_rms(err, DT)
    for name, a in zip(BAND_NAMES, A, strict=True):
        assert got[name] == pytest.approx(a / np.sqrt(2), abs=1e-9)


def test_constant_offset_is_low():
    err = np.zeros((T, 3))
    err[:, 1] = -0.04
    got = band_rms(err, DT)
    assert got["low"] == pytest.approx(0.04, abs=1e-12)
    assert got["mid"] < 1e-12 and got["high"] < 1e-12


def test_bins_on_an_edge_go_to_the_band_above():
    t = _t()
    half = np.stack([np.sin(2 * np.pi * 0.5 * t), 0 * t, 0 * t], axis=-1)
    two = np.stack([0 * t, np.sin(2 * np.pi * 2.0 * t), 0 * t], axis=-1)
    assert band_rms(half, DT)["mid"] == pytest.approx(1 / np.sqrt(2), abs=1e-9)
    assert band_rms(half, DT)["low"] < 1e-9
    assert band_rms(two, DT)["high"] == pytest.approx(1 / np.sqrt(2), abs=1e-9)
    assert band_rms(two, DT)["mid"] < 1e-9


def test_nyquist_bin_counts_once():
    # (-1)^k at 25 Hz has rms A, not A / sqrt(2): the Nyquist bin has no mirror.
    err = np.zeros((T, 3))
    err[:, 2] = 0.01 * (-1.0) ** np.arange(T)
    assert band_rms(err, DT)["high"] == pytest.approx(0.01, abs=1e-12)


@pytest.mark.parametrize("shape", [(T, 3), (T + 1, 3), (4, 3), (3, 257, 3), (2, 200, 3)])
def test_parseval(shape):
    err = np.random.default_rng(1).normal(0.0, 0.05, shape) + 0.01
    got = band_rms(err, DT)
    direct = np.mean(np.sum(err**2, axis=-1))
    assert sum(v**2 for v in got.values()) == pytest.approx(direct, rel=1e-12)


def test_batch_pools_flights():
    rng = np.random.default_rng(2)
    e1, e2 = rng.normal(size=(T, 3)), rng.normal(size=(T, 3))
    both = band_rms(np.stack([e1, e2]), DT)
    one, two = band_rms(e1, DT), band_rms(e2, DT)
    for name in BAND_NAMES:
        assert both[name] ** 2 == pytest.approx((one[name] ** 2 + two[name] ** 2) / 2, rel=1e-12)


def test_whole_frame_delay():
    # est[k] = s((k - 7) dt) and true[k - 7] = s((k - 7) dt) come from the same times exactly.
    true = _smooth(np.arange(T) * DT)
    est = _smooth(np.arange(-7, T - 7) * DT)
    assert estimate_lag(est, true, DT) == pytest.approx(0.14, abs=1e-9)
    assert estimate_lag(true, true, DT) == 0.0


def test_fractional_delay():
    true = _smooth(_t())
    est = _smooth(_t() - 7.5 * DT)
    assert estimate_lag(est, true, DT) == pytest.approx(0.15, abs=0.01)


def test_lag_pools_flights():
    true = np.stack([_smooth(_t(), seed=s) for s in range(3)])
    est = np.stack([_smooth(_t() - 4.25 * DT, seed=s) for s in range(3)])
    assert estimate_lag(est, true, DT) == pytest.approx(0.085, abs=0.01)


def test_lag_beyond_the_search_is_clamped():
    # A slow signal delayed 40 frames: J still falls at the 30-frame limit, which is returned.
    t = _t()
    s = lambda t: np.stack([np.sin(2 * np.pi * 0.1 * t), np.cos(2 * np.pi * 0.25 * t),
                            np.sin(2 * np.pi * 0.2 * t + 1.0)], axis=-1)
    assert estimate_lag(s(t - 40 * DT), s(t), DT, max_lag_s=0.6) == pytest.approx(0.6, abs=1e-12)


def test_flat_truth_has_no_lag():
    true = np.full((T, 3), 0.2)
    est = _smooth(_t())
    assert math.isnan(estimate_lag(est, true, DT))
    assert math.isnan(estimate_lag(est, np.zeros((T, 3)), DT))


@pytest.mark.parametrize("shape", [(T,), (T, 2), (2, 3, T, 3), (T, 3, 1)])
def test_refuses_wrong_shapes(shape):
    with pytest.raises(ValueError, match=r"err must be \(T, 3\) or \(B, T, 3\).*got shape"):
        band_rms(np.zeros(shape), DT)


def test_refuses_short_records():
    with pytest.raises(ValueError, match=r"T >= 4.*got shape \(3, 3\)"):
        band_rms(np.zeros((3, 3)), DT)
    with pytest.raises(ValueError, match=r"true must be.*got shape \(2, 3, 3\)"):
        estimate_lag(np.zeros((2, 8, 3)), np.zeros((2, 3, 3)), DT)


def test_refuses_non_finite():
    err = np.zeros((T, 3))
    err[3, 0] = np.nan
    err[10, 2] = np.inf
    with pytest.raises(ValueError, match="err has 2 non-finite entries"):
        band_rms(err, DT)
    with pytest.raises(ValueError, match="est has 2 non-finite entries"):
        estimate_lag(err, np.zeros((T, 3)), DT)
    with pytest.raises(ValueError, match="F_est has 2 non-finite entries"):
        force_diagnostics(err, np.zeros((T, 3)), DT)


def test_refuses_bad_arguments():
    x = _smooth(_t())
    with pytest.raises(ValueError, match="frame_dt must be a positive.*got 0"):
        band_rms(x, 0)
    with pytest.raises(ValueError, match="max_lag_s must be.*got -0.1"):
        estimate_lag(x, x, DT, max_lag_s=-0.1)
    with pytest.raises(ValueError, match="est and true must have one shape"):
        estimate_lag(x, x[:-1], DT)
    with pytest.raises(ValueError, match="delay_frames must be a whole number.*got 1.5"):
        force_diagnostics(x, x, DT, delay_frames=1.5)
    with pytest.raises(ValueError, match="delay_frames must be.*got -1"):
        force_diagnostics(x, x, DT, delay_frames=-1)
    with pytest.raises(ValueError, match="warmup_s must be.*got -1"):
        force_diagnostics(x, x, DT, warmup_s=-1.0)
    with pytest.raises(ValueError, match="500 frames leave 0 after warmup_s=10.0"):
        force_diagnostics(x, x, DT, warmup_s=10.0)


def test_one_frame_loop_delay_aligns_to_zero():
    F_true = 0.1 * _smooth(_t())
    F_est = np.empty_like(F_true)
    F_est[1:] = F_true[:-1]  # the estimator at frame k has seen the force of frame k - 1
    F_est[0] = 5.0  # no truth to compare with: must be dropped
    diag = force_diagnostics(F_est, F_true, DT, delay_frames=1)
    assert diag["rms"] < 1e-15
    assert all(diag[name] < 1e-15 for name in BAND_NAMES)
    assert diag["lag_s"] == 0.0
    unaligned = force_diagnostics(F_est, F_true, DT)
    assert unaligned["lag_s"] == pytest.approx(DT, abs=1e-9)
    assert unaligned["rms"] > 1e-3


def test_diagnostics_are_json_ready_and_add_up():
    rng = np.random.default_rng(3)
    F_true = 0.1 * np.stack([_smooth(_t(), seed=s) for s in range(2)])
    F_est = F_true + rng.normal(0.0, 0.005, F_true.shape)
    diag = force_diagnostics(F_est[None], F_true[None], DT, warmup_s=0.5)  # (1, 2, T, 3)
    assert json.loads(json.dumps(diag, allow_nan=False)) == diag
    assert diag["units"] == "N" and diag["warmup_s"] == 0.5 and diag["delay_frames"] == 0
    bands = band_rms(F_est[:, 25:] - F_true[:, 25:], DT)
    assert {k: diag[k] for k in BAND_NAMES} == bands
    assert diag["rms"] ** 2 == pytest.approx(sum(v**2 for v in bands.values()), rel=1e-12)
    assert diag["lag_s"] == pytest.approx(0.0, abs=0.005)
    flat = force_diagnostics(F_est[0], np.full((T, 3), 0.3), DT)
    assert flat["lag_s"] is None


def test_format_line():
    diag = {"rms": 6.10e-3, "low": 1.21e-3, "mid": 3.15e-3, "high": 4.13e-3, "lag_s": 0.14,
            "units": "N", "warmup_s": 1.0, "delay_frames": 1}
    line = format_diagnostics(diag)
    assert line == ("force error rms 6.10 mN: < 0.5 Hz 1.21, 0.5-2 Hz 3.15, > 2 Hz 4.13 mN; "
                    "lag 140 ms")
    assert len(line) <= 100
    assert format_diagnostics({**diag, "lag_s": None}, unit_scale=1.0, unit="N").endswith(
        "> 2 Hz 0.00 N; lag n/a")
    with pytest.raises(ValueError, match=r"diag lacks \['lag_s'\]"):
        format_diagnostics({k: v for k, v in diag.items() if k != "lag_s"})
    with pytest.raises(ValueError, match="unit_scale must be a positive.*got 0"):
        format_diagnostics(diag, unit_scale=0)
