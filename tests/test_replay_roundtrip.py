"""Round trip: a simulated closed-loop flight (disturbance-aware, fixed-weight MHE off board)
exported to the log schema and replayed gives the live flight's estimates, to rounding."""

import numpy as np
import pytest

from cnmhe.estimation._ekf_dist import DisturbanceEKF
from cnmhe.estimation._mhe_estimators import FixedWeightMHE
from cnmhe.io import read_log, write_log
from cnmhe.logs._recorder import PacketRecorder, record_to_log, recorded_packets
from cnmhe.logs._replay import (
    log_to_packets,
    pad_packets,
    replay,
    replay_batch,
    stack_packets,
)
from cnmhe.sim import LoopConfig, sim_key, simulate, training_scenario

N_FRAMES = 150  # 3 s of the training line: one compiled chunk
CONTEXT = "left_crosswind_high"


@pytest.fixture(scope="module")
def flight():
    cfg = LoopConfig.default(disturbance_aware=True, loss_prob=0.1)
    est = FixedWeightMHE()
    sc = training_scenario(CONTEXT, n_frames=N_FRAMES)
    rec, carry = simulate(cfg, PacketRecorder(est, N_FRAMES), sc, sim_key(3),
                          chunk_frames=N_FRAMES, return_carry=True)
    assert not rec.crashed.any()
    return cfg, est, rec, recorded_packets(carry.est, N_FRAMES)


@pytest.mark.slow
def test_replayed_log_gives_the_live_estimates(flight, tmp_path):
    cfg, est, rec, packets = flight
    assert 0 < (~packets.meas.valid).sum() < N_FRAMES // 3  # lost packets are exercised
    log = record_to_log(rec, cfg.params, CONTEXT, packets=packets,
                        latency_frames=cfg.downlink.latency_frames)
    path = write_log(log, tmp_path / "flight.parquet")
    meas, info = log_to_packets(read_log(path))
    F, tau, tag = replay(est, meas, info)
    np.testing.assert_array_equal(tag, -1)  # a fixed-weight MHE has no context tag
    assert np.abs(rec.F_est_w).max() > 5e-3  # the estimates are not trivially zero
    np.testing.assert_allclose(F, rec.F_est_w, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tau, rec.tau_est_b, rtol=0, atol=1e-15)


@pytest.mark.slow
def test_packets_are_the_record_shifted_by_the_link(flight):
    """What the estimator saw = the on-board EKF's output L frames late, the commands of the
    frame before that, and the downlink's delivery flags; record_to_log without the recorder
    rebuilds exactly that, except attitude and rate (true values there, close to the EKF's)."""
    cfg, _, rec, packets = flight
    L = cfg.downlink.latency_frames
    m = packets.meas
    np.testing.assert_array_equal(m.valid, rec.downlink_ok)
    log = record_to_log(rec, cfg.params, CONTEXT, latency_frames=L)
    ok = m.valid
    for got, want in ((log.v_w, m.v_w), (log.p_w, packets.p_meas), (log.thrust, m.f),
                      (log.M_b, m.M_b)):
        np.testing.assert_array_equal(np.asarray(got)[ok], np.asarray(want)[ok])
    np.testing.assert_array_equal(log.valid, ok)
    assert np.max(np.abs(log.q_wb[ok] - m.q_wb[ok])) < 0.02
    assert np.max(np.abs(log.omega_b[ok] - m.omega_b[ok])) < 0.5
    # The measured residual force is the frame-mean aerodynamic force the packet spans.
    np.testing.assert_array_equal(log.F_res_w[L + 1:], rec.F_true_w[:-(L + 1)])


@pytest.mark.slow
def test_batched_replay_equals_one_by_one(flight):
    cfg, _, rec, packets = flight
    log = record_to_log(rec, cfg.params, CONTEXT, packets=packets)
    short = log.replace(**{k: getattr(log, k)[:97] for k in
                           ("t", "p_w", "v_w", "q_wb", "omega_b", "thrust", "M_b", "F_res_w",
                            "context", "valid")})
    items = [log_to_packets(log), log_to_packets(short)]
    ekf = DisturbanceEKF(cfg.params)
    batched = replay_batch(ekf, items, chunk=64)
    meas, info, lengths = stack_packets(items, chunk=64)
    assert meas.v_w.shape == (2, 192, 3) and list(lengths) == [N_FRAMES, 97]
    assert not meas.valid[1, 97:].any() and np.isnan(info.F_true_w[1, 97:]).all()
    F, tau, _ = replay(ekf, *items[0])
    np.testing.assert_allclose(batched[0][0], F, rtol=0, atol=1e-15)
    np.testing.assert_allclose(batched[0][1], tau, rtol=0, atol=1e-18)
    # The short log's estimates are the long one's first rows: replay is causal, and the
    # padding after a log changes nothing before it.
    np.testing.assert_allclose(batched[1][0], F[:97], rtol=0, atol=1e-15)
    np.testing.assert_allclose(batched[1][1], tau[:97], rtol=0, atol=1e-18)
    with pytest.raises(ValueError, match="shorter than the log"):
        pad_packets(*items[0], length=10)
