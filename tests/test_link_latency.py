"""Latency and loss are data of the compiled loop: packets arrive exactly `latency` frames late
for any latency up to the cap, one compile serves every latency and loss, a flight equals the
one the previous static-latency link gave, and a latency beyond the design one is flagged."""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cnmhe.sim._closed_loop as closed_loop
import cnmhe.sim._simulate as simulate_mod
from cnmhe._types import Array, Float
from cnmhe.experiments import base_method
from cnmhe.experiments._fly import fly
from cnmhe.sim import (
    DESIGN_LATENCY_S,
    MAX_LATENCY_FRAMES,
    LinkConfig,
    LoopConfig,
    environment_scenario,
    latency_warning,
    link_init,
    link_step,
    sim_key,
    simulate,
)


# The link before latency became data (commit 9737400): latency a static field, a buffer of
# exactly latency_frames slots. Kept as the reference the traced link must reproduce.
class StaticLinkConfig(eqx.Module):
    latency_frames: int = eqx.field(static=True, default=1)
    loss_prob: Float[Array, ""] = eqx.field(converter=lambda x: jnp.asarray(x, float),
                                            default=0.0)


class StaticQueue(NamedTuple):
    packets: object
    sent_ok: jax.Array
    head: jax.Array
    last: object


def static_link_init(cfg, packet):
    packet = jax.tree.map(jnp.asarray, packet)
    n = cfg.latency_frames
    packets = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), packet)
    return StaticQueue(packets, jnp.zeros(n, dtype=bool), jnp.asarray(0, dtype=jnp.int32), packet)


def static_link_step(cfg, queue, packet_in, u_loss):
    packet_in = jax.tree.map(jnp.asarray, packet_in)
    ok_now = jnp.asarray(u_loss) >= cfg.loss_prob
    n = cfg.latency_frames
    if n == 0:
        due, received = packet_in, ok_now
        packets, sent_ok, head = queue.packets, queue.sent_ok, queue.head
    else:
        h = queue.head
        due = jax.tree.map(lambda b: b[h], queue.packets)
        received = queue.sent_ok[h]
        packets = jax.tree.map(lambda b, x: b.at[h].set(x), queue.packets, packet_in)
        sent_ok = queue.sent_ok.at[h].set(ok_now)
        head = jnp.remainder(h + 1, n).astype(queue.head.dtype)
    out = jax.tree.map(lambda d, last: jnp.where(received, d, last), due, queue.last)
    return StaticQueue(packets, sent_ok, head, out), out, received


class Pkt(NamedTuple):
    x: jax.Array  # (2,) float
    k: jax.Array  # () int32: the frame it was sent in


def _send(cfg, u, init, step):
    """Send packet k (k = frame) in frames 0..F-1; what the receiver holds and `received`."""
    F = u.shape[0]
    ks = jnp.arange(F, dtype=jnp.int32)
    sent = Pkt(jnp.stack([jnp.sin(ks * 1.0), ks * 0.5], -1), ks)
    q = init(cfg, Pkt(jnp.zeros(2), jnp.asarray(-1, jnp.int32)))

    def body(q, xs):
        q, out, received = step(cfg, q, Pkt(*xs[:2]), xs[2])
        return q, (out, received)

    return jax.lax.scan(body, q, (sent.x, sent.k, u))[1]


run_traced = jax.jit(lambda cfg, u: _send(cfg, u, link_init, link_step))
run_static = jax.jit(lambda cfg, u: _send(cfg, u, static_link_init, static_link_step))


def test_packets_arrive_exactly_latency_frames_later_for_any_latency_in_one_compile():
    F = 150
    u = jnp.ones(F)  # no packet lost
    for L in (0, 1, 2, 7, 50, MAX_LATENCY_FRAMES):
        out, received = run_traced(LinkConfig(latency_frames=L, loss_prob=0.0), u)
        k = np.asarray(out.k)
        # frame f holds packet f - L once it has arrived, the init packet (-1) before
        np.testing.assert_array_equal(k, np.where(np.arange(F) >= L, np.arange(F) - L, -1))
        np.testing.assert_array_equal(received, np.arange(F) >= L)
    assert run_traced._cache_size() == 1  # six latencies, one compiled program


@pytest.mark.parametrize("L", [0, 1, 3, 6])
def test_traced_link_equals_the_static_link_bit_for_bit(L):
    u = jax.random.uniform(jax.random.key(L), (120,))
    for p in (0.0, 0.3, 0.7):
        new = run_traced(LinkConfig(latency_frames=L, loss_prob=p), u)
        old = run_static(StaticLinkConfig(latency_frames=L, loss_prob=p), u)
        for a, b in zip(jax.tree.leaves(new), jax.tree.leaves(old), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_latency_beyond_the_cap_is_refused_naming_the_cap():
    with pytest.raises(ValueError, match=r"latency_frames = 65 .*max_latency_frames = 64 "
                                         r"\(1.28 s\)"):
        LinkConfig(latency_frames=65)
    with pytest.raises(ValueError, match="max_latency_frames = 64"):
        LoopConfig.default(uplink_latency_s=1.5)
    big = LinkConfig(latency_frames=100, max_latency_frames=128)  # a bigger cap: allowed
    assert int(big.latency_frames) == 100
    with pytest.raises(ValueError, match="max_latency_frames must be an int >= 0"):
        LinkConfig(max_latency_frames=-1)


def test_latency_warning_names_the_link_and_the_design_latency():
    assert latency_warning(LoopConfig.default()) is None
    assert latency_warning(LoopConfig.default(uplink_latency_s=DESIGN_LATENCY_S)) is None
    w = latency_warning(LoopConfig.default(uplink_latency_s=1.0, downlink_latency_s=1.0))
    assert w is not None and "uplink 1.00 s, downlink 1.00 s" in w and "0.1 s" in w
    w = latency_warning(LoopConfig.default(downlink_latency_s=0.12))
    assert "downlink 0.12 s" in w and "uplink" not in w


N_FRAMES, CHUNK = 100, 50  # 2 s of a hover in two chunks: one compile for every flight here


@pytest.fixture(scope="module")
def hover():
    return environment_scenario(2, "hover", n_frames=N_FRAMES)


def _compiled() -> tuple[int, int]:
    """How many programs the single-flight init and chunk functions have compiled so far."""
    return (simulate_mod._init_single._cached._cache_size(),
            simulate_mod._run_single._cached._cache_size())


def _cfg(latency_frames, loss):
    return LoopConfig.default(uplink_latency_s=0.02 * latency_frames,
                              downlink_latency_s=0.02 * latency_frames, loss_prob=loss)


@pytest.mark.slow
def test_two_latencies_and_losses_share_one_compile_and_match_the_static_link(hover, monkeypatch):
    est = base_method().estimator
    start = _compiled()
    a = simulate(_cfg(1, 0.0), est, hover, sim_key(3), chunk_frames=CHUNK)
    compiled = _compiled()
    # two chunks, one program for the chunk (a weakly typed initial carry used to compile the
    # second chunk again)
    assert all(c - s <= 1 for c, s in zip(compiled, start, strict=True))
    b = simulate(_cfg(4, 0.3), est, hover, sim_key(3), chunk_frames=CHUNK)
    assert _compiled() == compiled  # a new latency and a new loss: no new compile
    assert not np.array_equal(a.p_w, b.p_w)  # the latency and the loss did change the flight
    np.testing.assert_array_equal(b.downlink_ok[:4], False)  # nothing arrives before frame 4
    assert 0.5 < b.downlink_ok[4:].mean() < 0.9 and 0.5 < b.uplink_ok[4:].mean() < 0.9
    # The same flight with the previous, static-latency link (compiled for latency 4 alone).
    monkeypatch.setattr(closed_loop, "link_init", static_link_init)
    monkeypatch.setattr(closed_loop, "link_step", static_link_step)
    old_link = StaticLinkConfig(latency_frames=4, loss_prob=0.3)
    old_cfg = eqx.tree_at(lambda c: (c.uplink, c.downlink), _cfg(4, 0.3), (old_link, old_link))
    old = simulate(old_cfg, est, hover, sim_key(3), chunk_frames=CHUNK)
    for name, x, y in zip(b._fields, b, old, strict=True):
        np.testing.assert_array_equal(x, y, err_msg=name)


@pytest.mark.slow
def test_a_flight_beyond_the_design_latency_is_flagged_in_its_metrics(hover):
    m = base_method()
    res = fly(m, hover, seed=0, cfg=_cfg(50, 0.0))  # 1 s each way
    compiled = _compiled()
    assert res.metrics["latency_beyond_design"] is True
    assert res.metrics["uplink_latency_frames"] == res.metrics["downlink_latency_frames"] == 50
    assert "1.00 s" in res.metrics["warnings"][0]
    ok = fly(m, hover, seed=0, cfg=_cfg(1, 0.0)).metrics
    assert ok["latency_beyond_design"] is False and ok["warnings"] == []
    assert _compiled() == compiled  # 1 s and 20 ms: one compiled loop


@pytest.mark.slow
def test_cli_fly_warns_about_a_1_s_latency_and_records_it(tmp_path):
    import json

    from typer.testing import CliRunner

    from cnmhe.cli import app

    runner = CliRunner()
    out = tmp_path / "late"
    r = runner.invoke(app, ["fly", "--env", "2", "--trajectory", "hover", "--latency", "1.0",
                            "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "warning:" in r.output and "uplink 1.00 s, downlink 1.00 s is beyond the 0.1 s" \
        in " ".join(r.output.split())
    m = json.loads((out / "metrics.json").read_text())
    assert m["latency_beyond_design"] is True and m["downlink_latency_frames"] == 50
    assert "beyond the 0.1 s" in m["warnings"][0]
    r = runner.invoke(app, ["fly", "--latency", "1.5", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "max_latency_frames = 64 (1.28 s)" in " ".join(r.output.split())
