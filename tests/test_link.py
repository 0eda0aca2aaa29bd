"""Radio link: exact latency, loss with fixed draws, hold on loss, pytrees, jit and vmap."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.sim._link import LinkConfig, link_init, link_step


class Pkt(NamedTuple):
    x: jnp.ndarray  # (3,)
    k: jnp.ndarray  # () int: the frame it was sent in
    flag: jnp.ndarray  # () bool


def pkt(k):
    k = jnp.asarray(k, jnp.int32)
    return Pkt(k.astype(float) * jnp.array([1.0, -1.0, 2.0]), k, k % 2 == 0)


@jax.jit
def run(cfg, u):
    """Send packet k in frame k for k = 0..F-1; return what the receiver holds in each frame."""
    F = u.shape[0]
    sent = jax.vmap(pkt)(jnp.arange(F))
    q = link_init(cfg, pkt(-1))

    def body(q, xs):
        p, uk = xs
        q, out, received = link_step(cfg, q, p, uk)
        return q, (out, received)

    return jax.lax.scan(body, q, (sent, u))[1]


def reference(latency, loss_prob, u):
    """Plain-Python model of the link: frame k delivers packet k - latency unless it was lost."""
    held, outs, recv = -1, [], []
    for k in range(len(u)):
        j = k - latency
        ok = j >= 0 and not u[j] < loss_prob
        held = j if ok else held
        outs.append(held)
        recv.append(ok)
    return np.array(outs), np.array(recv)


@pytest.mark.parametrize("latency", [0, 1, 3])
def test_packet_arrives_after_exactly_latency_frames(latency):
    F = 10
    out, received = run(LinkConfig(latency_frames=latency, loss_prob=0.0),
                        jnp.full(F, 0.0))  # u = 0 is never below loss_prob = 0
    k = np.asarray(out.k)
    np.testing.assert_array_equal(k[latency:], np.arange(F - latency))
    np.testing.assert_array_equal(k[:latency], -1)  # nothing has arrived yet: hold the init
    np.testing.assert_array_equal(received, np.arange(F) >= latency)
    np.testing.assert_array_equal(out.x[latency:], jax.vmap(pkt)(jnp.arange(F - latency)).x)


def test_zero_loss_never_drops():
    u = jax.random.uniform(jax.random.key(0), (200,))
    out, received = run(LinkConfig(latency_frames=2, loss_prob=0.0), u)
    assert np.all(received[2:])
    np.testing.assert_array_equal(out.k[2:], np.arange(198))


def test_fixed_draws_lose_the_expected_packets_and_hold_the_last():
    u = np.array([0.9, 0.1, 0.2, 0.7, 0.05, 0.6, 0.3, 0.8, 0.45, 0.5, 0.99, 0.0])
    cfg = LinkConfig(latency_frames=2, loss_prob=0.5)
    out, received = run(cfg, jnp.asarray(u))
    # Packets 1, 2, 4, 6, 8, 11 draw u < 0.5 and are lost; 11 is still in flight at the end.
    exp_k, exp_recv = reference(2, 0.5, u)
    np.testing.assert_array_equal(exp_k, [-1, -1, 0, 0, 0, 3, 3, 5, 5, 7, 7, 9])
    np.testing.assert_array_equal(out.k, exp_k)
    np.testing.assert_array_equal(received, exp_recv)
    # Every field of the held packet is the one from the last packet received.
    held = jax.vmap(pkt)(jnp.asarray(exp_k[2:]))
    np.testing.assert_array_equal(out.x[2:], held.x)
    np.testing.assert_array_equal(out.flag[2:], held.flag)


def test_loss_rate_matches_loss_prob():
    u = jax.random.uniform(jax.random.key(3), (4000,))
    _, received = run(LinkConfig(latency_frames=1, loss_prob=0.2), u)
    # Binomial(3999, 0.8): the std of the received fraction is about 0.006.
    assert float(np.mean(received[1:])) == pytest.approx(0.8, abs=0.03)


def test_link_vmaps_over_flights():
    u = jax.random.uniform(jax.random.key(5), (4, 16))
    probs = jnp.array([0.0, 0.2, 0.5, 0.9])
    cfgs = jax.vmap(lambda p: LinkConfig(latency_frames=2, loss_prob=p))(probs)
    out_b, recv_b = jax.vmap(run)(cfgs, u)
    for i in range(4):
        exp_k, exp_recv = reference(2, float(probs[i]), np.asarray(u[i]))
        np.testing.assert_array_equal(out_b.k[i], exp_k)
        np.testing.assert_array_equal(recv_b[i], exp_recv)


def test_from_seconds_rounds_to_whole_frames():
    assert LinkConfig.from_seconds(0.0).latency_frames == 0
    assert LinkConfig.from_seconds(0.009).latency_frames == 0
    assert LinkConfig.from_seconds(0.01).latency_frames == 1  # halves round up
    assert LinkConfig.from_seconds(0.03).latency_frames == 2
    assert LinkConfig.from_seconds(0.049).latency_frames == 2
    cfg = LinkConfig.from_seconds(0.1, 0.05, frame_dt=0.01)
    assert cfg.latency_frames == 10 and float(cfg.loss_prob) == pytest.approx(0.05)


@pytest.mark.parametrize("kwargs, match", [
    (dict(loss_prob=1.0), "loss_prob"), (dict(loss_prob=-0.1), "loss_prob"),
    (dict(latency_frames=-1), "latency_frames"), (dict(latency_frames=1.0), "latency_frames"),
])
def test_config_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LinkConfig(**kwargs)


def test_from_seconds_rejects_bad_values():
    with pytest.raises(ValueError, match="latency_s"):
        LinkConfig.from_seconds(-0.01)
    with pytest.raises(ValueError, match="frame_dt"):
        LinkConfig.from_seconds(0.02, frame_dt=0.0)
