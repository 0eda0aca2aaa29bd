"""Resampling: exact on signals the interpolants reproduce, gaps marked invalid, honest report."""

import json

import numpy as np
import pytest

from cnmhe.io import FlightLog, read_log, resample_log, write_log
from test_io_synthetic import meta, synthetic_log

AXIS = np.array([1.0, 2.0, 2.0]) / 3.0
RATE = 0.7  # rad/s about AXIS


def quat(t):
    h = 0.5 * RATE * t
    return np.concatenate([np.cos(h)[:, None], np.sin(h)[:, None] * AXIS], -1)


def linear_log(t, valid=None, labels=None):
    """Every vector linear in time and a constant-rate rotation: the exact answers are known."""
    n = len(t)
    lin = lambda a, b: np.asarray(a) + np.outer(t, b)  # noqa: E731
    return FlightLog(t=t, p_w=lin([0, 0, 1.0], [0.3, -0.2, 0.05]),
                     v_w=np.tile([0.3, -0.2, 0.05], (n, 1)), q_wb=quat(t),
                     omega_b=np.tile(RATE * AXIS, (n, 1)), thrust=0.28 + 0.01 * t,
                     M_b=lin([0, 0, 0], [1e-4, 2e-4, -1e-4]), meta=meta(),
                     context=labels, valid=valid)


@pytest.fixture(scope="module")
def uneven():
    rng = np.random.default_rng(0)
    t = np.arange(300) * 0.01 + rng.uniform(-0.003, 0.003, 300)
    t[0] = 0.0
    t[150:] += 0.2  # a 0.21 s gap after t[149]
    return t


def test_uneven_log_resampled_exactly_with_gap_invalid(uneven):
    labels = np.where(uneven < 1.0, "a", "b").astype(object)
    log = linear_log(uneven, labels=labels)
    out, rep = resample_log(log, rate_hz=50.0)
    t = np.arange(len(out)) / 50.0
    np.testing.assert_allclose(out.t, t, atol=1e-15)
    assert out.t[-1] <= uneven[-1] < out.t[-1] + 0.02
    in_gap = (t > uneven[149]) & (t < uneven[150])
    assert in_gap.sum() == 10 and np.array_equal(~out.valid, in_gap)
    ref = linear_log(t)
    ok = out.valid
    for name in ("p_w", "v_w", "omega_b", "thrust", "M_b"):
        np.testing.assert_allclose(getattr(out, name)[ok], getattr(ref, name)[ok], atol=1e-14)
        assert np.all(np.isnan(getattr(out, name)[~ok]))  # not fabricated
    np.testing.assert_allclose(out.q_wb[ok], ref.q_wb[ok], atol=1e-14)  # slerp is exact here
    # Labels are held: the label of the last sample at or before each grid time.
    last = np.searchsorted(uneven, t, side="right") - 1
    assert list(out.context) == list(labels[last])
    assert rep.resampled and rep.reason.startswith("uneven steps")
    assert (rep.n_in, rep.n_out, rep.n_invalid, rep.n_in_unused) == (300, len(t), 10, 0)
    assert rep.gaps == ((uneven[149], uneven[150]),)
    assert rep.methods == {"p_w": "linear", "v_w": "linear", "omega_b": "linear",
                           "thrust": "linear", "M_b": "linear", "q_wb": "slerp",
                           "context": "hold"}
    assert "10 output sample(s) marked invalid" in rep.summary()
    assert json.loads(rep.to_json())["n_invalid"] == 10
    assert out.meta.notes["resample"]["n_out"] == len(t)


def test_invalid_source_samples_are_not_used(uneven):
    valid = np.ones(len(uneven), bool)
    valid[40] = False
    log = linear_log(uneven, valid=valid)
    p = np.array(log.p_w)
    p[40] = np.nan
    out, rep = resample_log(log.replace(p_w=p))
    t = out.t
    touching = (t > uneven[39]) & (t < uneven[41])
    in_gap = (t > uneven[149]) & (t < uneven[150])
    assert np.array_equal(~out.valid, touching | in_gap)
    assert rep.n_in_unused == 1 and rep.n_invalid == int((touching | in_gap).sum())
    # A quaternion sign flip in the source (q and -q are one rotation) changes nothing.
    q = np.array(log.q_wb)
    q[::2] *= -1
    flipped, _ = resample_log(log.replace(q_wb=q))
    dots = np.abs(np.sum(flipped.q_wb[flipped.valid] * out.q_wb[out.valid], -1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-14)


def test_uniform_logs():
    log = linear_log(np.arange(100) / 50.0)
    same, rep = resample_log(log, 50.0)
    assert same is log and not rep.resampled and rep.n_invalid == 0
    fast = linear_log(np.arange(200) / 100.0)
    out, rep = resample_log(fast, 50.0)
    assert rep.resampled and rep.reason == "rate 100 Hz -> 50 Hz" and len(out) == 100
    np.testing.assert_allclose(out.p_w, fast.p_w[::2], atol=1e-15)
    np.testing.assert_allclose(np.abs(np.sum(out.q_wb * fast.q_wb[::2], -1)), 1, atol=1e-15)


def test_slerp_differs_from_componentwise_lerp():
    # Two samples 2 rad apart: slerp keeps the constant rate, a normalised lerp would not.
    t = np.array([0.0, 2.0 / RATE * 1.0, 4.0 / RATE])
    out, _ = resample_log(linear_log(t), rate_hz=10.0, gap_factor=100.0)
    np.testing.assert_allclose(out.q_wb, quat(out.t), atol=1e-13)
    k = int(np.argmin(np.abs(out.t - t[1] / 4)))  # a quarter of the way, where lerp is off
    w = out.t[k] / t[1]
    lerp = (1 - w) * quat(t[:1])[0] + w * quat(t[1:2])[0]
    assert np.abs(lerp / np.linalg.norm(lerp) - out.q_wb[k]).max() > 1e-3


def test_resampled_log_round_trips_with_invalid_rows(uneven, tmp_path):
    out, _ = resample_log(synthetic_log(t=uneven))
    back = read_log(write_log(out, tmp_path / "r.parquet"))
    np.testing.assert_array_equal(back.valid, out.valid)
    np.testing.assert_array_equal(back.p_w, out.p_w)
    assert back.meta.notes["resample"]["n_invalid"] == int((~out.valid).sum())


def test_arguments_are_checked(uneven):
    log = linear_log(uneven)
    with pytest.raises(ValueError, match="rate_hz must be a positive number, got 0"):
        resample_log(log, rate_hz=0)
    with pytest.raises(ValueError, match="gap_factor must be a number above 1"):
        resample_log(log, gap_factor=0.5)
