"""Training from logs flown side by side (`cnmhe.logs._batch`): a batch of one log is the
sequential pass exactly, two unstaggered copies of a log are that log (the mean of equal
gradients), a staggered log is its two pieces flown from fresh starts, blank padding logs never
update, one compiled chunk serves every length, and the training source records how it
batched."""

import dataclasses

import equinox as eqx
import jax
import numpy as np
import pytest
from typer.testing import CliRunner

from cnmhe.cli import app
from cnmhe.estimation import MHEConfig, WeightMap
from cnmhe.learning import build_net, learner
from cnmhe.logs import (
    LogTraining,
    check_log_folder,
    default_log_config,
    load_log_set,
    log_loss,
    training_flights,
)
from cnmhe.logs._batch import _batch_chunk, fly_batch, stack_flights, stagger_offsets
from cnmhe.logs._train import TRAIN_CHUNK, fly_chunked
from flightfixtures import write_wind_logs

CFG = default_log_config(episodes=1)


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    d = tmp_path_factory.mktemp("batchlogs")
    write_wind_logs(d, contexts=(("gusty", 1.0),), seeds=(0, 1), seconds=3.0, sigma_v=0.02)
    ls = load_log_set(check_log_folder(d))
    idx = [0, 1]
    return training_flights([ls.preps[i] for i in idx], [ls.names[i] for i in idx]), ls.vehicle


def _learner(vehicle, lr=None):
    cfg = CFG if lr is None else default_log_config(episodes=1, lr=lr)
    net = build_net("weightnet", jax.random.key(0), WeightMap(horizon=10), 0.02,
                    features=cfg.features)
    opt = cfg.optimiser.init(eqx.filter(net, eqx.is_array))
    mhe = MHEConfig(horizon=10, dt=0.02, vehicle=vehicle)
    return learner(cfg, mhe, log_loss(cfg.loss), net, opt, delay=0)


def _leaves(tree):
    return [np.asarray(a) for a in jax.tree.leaves(tree)]


# Every batch below is two logs wide (a log and a blank, or two logs): one compile for all.

@pytest.mark.slow  # the sequential pass compiles a program of its own (about a minute)
def test_a_batch_of_one_log_is_the_sequential_pass(flights):
    fl, vehicle = flights
    est = _learner(vehicle)
    seq = fly_chunked(est, fl[0].meas, fl[0].info)
    bat = fly_batch(est, stack_flights(fl[:1], TRAIN_CHUNK, n_devices=2))
    assert int(bat.n_updates) == int(seq.n_updates) > 0
    assert float(bat.loss_sum) == pytest.approx(float(seq.loss_sum), rel=1e-10)
    for a, b in zip(_leaves(bat.params), _leaves(seq.params), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-14)


@pytest.mark.slow
def test_two_copies_of_a_log_learn_as_that_log_and_blanks_never_update(flights):
    fl, vehicle = flights
    est = _learner(vehicle)
    chunks = stack_flights(fl[:1], TRAIN_CHUNK, n_devices=2)  # the log and a blank
    meas, info, restart = chunks[0]
    assert meas.valid.shape[:2] == (2, TRAIN_CHUNK) and not np.any(np.asarray(meas.valid)[1])
    assert np.all(np.isnan(np.asarray(info.F_true_w)[1])) and not np.any(np.asarray(restart))
    one = fly_batch(est, chunks)
    two = fly_batch(est, stack_flights([fl[0], fl[0]], TRAIN_CHUNK, n_devices=2,
                                       stagger=False))
    assert int(two.n_updates) == 2 * int(one.n_updates) > 0
    assert float(two.loss_sum) == pytest.approx(2 * float(one.loss_sum), rel=1e-10)
    for a, b in zip(_leaves(two.params), _leaves(one.params), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-14)


def test_staggered_logs_start_evenly_spread_and_hold_every_packet_once(flights):
    assert stagger_offsets([30] * 18)[:4] == [0, 1, 3, 5] and stagger_offsets([2, 2]) == [0, 1]
    assert stagger_offsets([4, 7, 9]) == [0, 2, 6]  # log b at chunk b n_b // B
    fl, _ = flights
    T = len(fl[0].meas.valid)
    assert T == 2 * TRAIN_CHUNK  # 3 s at 50 Hz, padded to two chunks
    chunks = stack_flights([fl[0], fl[0]], TRAIN_CHUNK, n_devices=2)
    t = np.concatenate([np.asarray(c[1].t) for c in chunks], 1)
    restart = np.stack([np.asarray(c[2]) for c in chunks], 1)
    t0 = np.asarray(fl[0].info.t)
    np.testing.assert_array_equal(t[0], t0)  # the first log as it is
    np.testing.assert_array_equal(t[1], np.roll(t0, -TRAIN_CHUNK))  # the second from chunk 1
    np.testing.assert_array_equal(restart, [[False, False], [False, True]])


@pytest.mark.slow  # a learner of its own learning rate: a program of its own
def test_a_staggered_log_learns_as_its_two_pieces_from_fresh_starts(flights):
    # With a vanishing learning rate the network stays put, so each window's loss depends only
    # on the packets before it since the log (re)started: the staggered copy of a log (chunk 1,
    # then chunk 0 with a fresh MHE) must give the losses of those two pieces flown alone.
    fl, vehicle = flights
    est = _learner(vehicle, lr=1e-300)
    f = fl[0]
    piece = lambda a, b: dataclasses.replace(
        f, meas=jax.tree.map(lambda x: x[a:b], f.meas), info=jax.tree.map(lambda x: x[a:b], f.info))
    C = TRAIN_CHUNK
    whole = fly_batch(est, stack_flights([f], C, n_devices=2))
    staggered = fly_batch(est, stack_flights([f, f], C, n_devices=2))
    pieces = fly_batch(est, stack_flights([piece(C, 2 * C), piece(0, C)], C, n_devices=2,
                                          stagger=False))
    assert 0 < int(pieces.n_updates) < int(whole.n_updates)  # the restart's warm-up learns not
    assert int(staggered.n_updates) == int(whole.n_updates) + int(pieces.n_updates)
    assert float(staggered.loss_sum) == pytest.approx(
        float(whole.loss_sum) + float(pieces.loss_sum), rel=1e-10)


@pytest.mark.slow
def test_one_compiled_chunk_serves_every_log_length(flights):
    fl, vehicle = flights
    est = _learner(vehicle)
    fly_batch(est, stack_flights(fl, TRAIN_CHUNK, n_devices=2))
    n = _batch_chunk._cached._cache_size()
    longer = [dataclasses.replace(f, meas=jax.tree.map(lambda a: np.concatenate([a, a]), f.meas),
                                  info=jax.tree.map(lambda a: np.concatenate([a, a]), f.info),
                                  n_frames=2 * f.n_frames) for f in fl]
    chunks = stack_flights(longer, TRAIN_CHUNK, n_devices=2)
    assert len(chunks) == 2 * len(stack_flights(fl, TRAIN_CHUNK, n_devices=2))
    fly_batch(est, chunks)
    assert _batch_chunk._cached._cache_size() == n


def test_the_source_flies_all_logs_side_by_side_by_default_and_says_how(flights):
    fl, vehicle = flights
    src = LogTraining(fl, "gusty", CFG, vehicle)
    assert src.batch == 2 and src.n_samples == 1 and src.meta(0)["training"]["batch"] == 2
    one = LogTraining(fl, "gusty", CFG, vehicle, batch=1)
    assert one.batch == 1 and one.n_samples == 2 and one.meta(0)["training"]["batch"] == 1
    assert LogTraining(fl, "gusty", CFG, vehicle, batch=5).batch == 2
    with pytest.raises(ValueError, match="batch = 0"):
        LogTraining(fl, "gusty", CFG, vehicle, batch=0)


def test_cli_refuses_a_log_batch_below_one(tmp_path):
    r = CliRunner().invoke(app, ["train", "--logs", str(tmp_path), "--context", "x",
                                 "--log-batch", "0", "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "--log-batch 0: give a number of logs >= 1" in r.output
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(("extra", "message"), [
    (["--resume"], "--resume: training from logs keeps no checkpoints"),
    (["--windows", "3"], "--windows 3: the 2 s windows are the closed loop's"),
    (["--lab", "paper_direct"], "--lab paper_direct: a lab is the simulator's world")])
def test_cli_refuses_closed_loop_options_with_logs(tmp_path, extra, message):
    r = CliRunner().invoke(app, ["train", "--logs", str(tmp_path), "--context", "x",
                                 "--out", str(tmp_path / "o"), *extra])
    assert r.exit_code == 2 and message in r.output
    assert not (tmp_path / "o").exists()


def test_features_reach_training_from_logs_and_default_to_the_papers(tmp_path, monkeypatch):
    from cnmhe.cli import _models
    from cnmhe.cli._logs import _log_config

    assert _log_config(1, "weightnet", None, None).features == "paper"
    assert _log_config(1, "weightnet", None, None, "heading_free").features == "heading_free"
    seen = []
    monkeypatch.setattr(_models, "train_from_log_folder", lambda *a, **kw: seen.append(kw))
    for extra in ([], ["--features", "heading_free"]):
        r = CliRunner().invoke(app, ["train", "--logs", str(tmp_path), "--context", "x",
                                     "--out", str(tmp_path / "o"), *extra])
        assert r.exit_code == 0, r.output
    assert [kw["features"] for kw in seen] == [None, "heading_free"]
