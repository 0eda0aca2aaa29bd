"""A context's training logs flown side by side: one learning NeuroMHE per log, one network.

Flown one after another (`fly_chunked`), 18 logs of 60 s are 54,000 sequential learning steps
per episode, each a small MHE solve, its sensitivity and an Adam step: a minute per episode on
a 2-core machine, whatever the compiler does. Flown side by side, packet k of every log is one
vmapped step: each log's MHE solves its own window with the shared network's theta, each gives
its gradient (Eq. 9), and the network takes one Adam step with their mean over the logs whose
update is valid at k (a mini-batch of logs instead of one log at a time). The batch is split
over the CPU devices (`shard_batch`), so both cores work, and the scans of TRAIN_CHUNK frames
compile once for every log length.

With a batch of one log this is the sequential step exactly (the mean of one gradient is that
gradient); with more, an episode takes one Adam step per packet of the longest log instead of
one per packet of every log, each on a less noisy gradient.

The logs are staggered (`stack_flights`, stagger=True): log b of B starts about b/B of the way
into its packets (at a chunk's start), runs to its end, and goes on from its first packet with
a fresh MHE (as at the log's start; the warm-up of N packets takes no update again; the
restart is applied before the chunk's scan, so the step itself is unchanged). Unstaggered,
packet k of every log is the same moment of the flight (logs of one context fly one route),
so the mean gradient follows the flight's phase and the network at an episode's end is
fitted to the end of the flight. Measured on 18 simulated 60 s logs of updraft_high (lr 1e-4),
the loss on the training logs of the network after each episode went 0.10 (the start) -> 0.26,
1.13, 0.30, 0.12, 0.09; staggered 0.10 -> 0.017, 0.013, 0.011 (docs/flight_logs.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from cnmhe.estimation import MHEState, features_of, mhe_step_and_sensitivity
from cnmhe.learning import LearningNeuroMHE, chain_rule
from cnmhe.logs._replay import _first_packet, pad_packets, padded_length
from cnmhe.runtime._devices import batch_devices, shard_batch


class BatchState(NamedTuple):
    """The batch's learning state: per log (leading axis B) the MHE and the target ring; shared
    the network's arrays, the optimiser state and the sums over logs and packets."""

    mhe: MHEState
    ring: jax.Array  # (B, N + 1 + delay, 6)
    params: Any
    opt_state: Any
    loss_sum: jax.Array
    n_updates: jax.Array
    grad_norm_sum: jax.Array


def _log_gradient(est: LearningNeuroMHE, mhe: MHEState, ring, params, meas, info):
    """One log's part of `LearningNeuroMHE.update`: its MHE step, its target ring, its
    gradient of the window loss with respect to the shared network (zero when the update is
    not valid), whether it is valid and its loss."""
    N = est.cfg.horizon
    ring = jnp.concatenate([ring[1:], est.loss.target_row(info)[None]], 0)
    rows = ring[: N + 1]
    kind = getattr(est.static_net, "features", "paper")
    features = features_of(est.cfg, kind, mhe, meas)
    theta, vjp = jax.vjp(lambda p: est.weightmap(eqx.combine(p, est.static_net)(features)),
                         params)
    mhe, sol, X = mhe_step_and_sensitivity(est.cfg, mhe, meas, theta)
    L, dL_dtheta, g = chain_rule(est.loss, sol.xhat, rows, sol.window.y, X, vjp)
    ok = (sol.good & (mhe.step > N + est.delay) & jnp.isfinite(L)
          & jnp.all(jnp.isfinite(rows)) & jnp.all(jnp.isfinite(dL_dtheta)))
    g = jax.tree.map(lambda a: jnp.where(ok, a, 0.0), g)
    return mhe, ring, g, ok, jnp.where(ok, L, 0.0)


def _batch_step(est: LearningNeuroMHE, st: BatchState, packet):
    meas, info = packet
    mhe, ring, g, ok, L = jax.vmap(_log_gradient, in_axes=(None, 0, 0, None, 0, 0))(
        est, st.mhe, st.ring, st.params, meas, info)
    n = jnp.sum(ok)
    w = ok / jnp.maximum(n, 1)
    mean = jax.tree.map(lambda a: jnp.tensordot(w, a, axes=1), g)
    updates, opt_state = est.optimiser.update(mean, st.opt_state, st.params)
    params = eqx.apply_updates(st.params, updates)
    keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(n > 0, a, b), new, old)
    params, opt_state = keep(params, st.params), keep(opt_state, st.opt_state)
    gnorm = jax.vmap(optax.tree.norm)(g)
    return BatchState(mhe, ring, params, opt_state, st.loss_sum + jnp.sum(L),
                      st.n_updates + n.astype(jnp.int32),
                      st.grad_norm_sum + jnp.sum(jnp.where(ok, gnorm, 0.0))), None


@eqx.filter_jit
def _batch_init(est: LearningNeuroMHE, meas) -> BatchState:
    one = jax.vmap(lambda m: est.init(_first_packet(m)))(meas)
    # strong dtypes (a weak 0.0 would come back strong from the first chunk: a second compile)
    zero = jnp.zeros((), jnp.result_type(float))
    return strong(BatchState(one.mhe, one.ring, est.params, est.opt_state, zero,
                             jnp.zeros((), jnp.int32), zero))


def strong(tree):
    """`tree` with every weakly typed leaf made strong (its own dtype): a scan's carry that
    starts weak comes back strong, and the next call would compile again."""
    return jax.tree.map(lambda a: jnp.asarray(a, a.dtype) if getattr(a, "weak_type", False)
                        else a, tree)


@eqx.filter_jit
def _batch_chunk(est: LearningNeuroMHE, st: BatchState, meas, info, restart) -> BatchState:
    """The chunk's packets as one scan; first, the logs marked by `restart` (B,) start again
    at the chunk's first packet: a fresh MHE and target ring, as `_batch_init` gives."""
    fresh = jax.vmap(lambda m: est.init(_first_packet(m)))(meas)
    pick = lambda f, o: jnp.where(restart.reshape((-1,) + (1,) * (o.ndim - 1)), f, o)
    st = st._replace(mhe=jax.tree.map(lambda f, o: pick(f, o).astype(o.dtype), fresh.mhe, st.mhe),
                     ring=pick(fresh.ring, st.ring))
    tm = lambda x: jnp.swapaxes(x, 0, 1)  # (B, T, ...) -> (T, B, ...) for the scan
    st, _ = jax.lax.scan(lambda s, p: _batch_step(est, s, p), st,
                         (jax.tree.map(tm, meas), jax.tree.map(tm, info)))
    return st


def stagger_offsets(n_chunks: Sequence[int]) -> list[int]:
    """The chunk each of B logs starts at when staggered: log b of n_b chunks at chunk
    b n_b // B (the first at its start), so that the batch's logs are at B evenly spread
    moments of their flights at every step."""
    B = len(n_chunks)
    return [b * int(n) // B for b, n in enumerate(n_chunks)]


def _rotated(f, offset: int, chunk: int):
    """(meas, info, restart) of log `f` (padded to a multiple of `chunk`) started at its chunk
    `offset`: its chunks [offset, n) then [0, offset), and per chunk whether the log restarts
    there (its chunk 0, when offset > 0; the padding of its last chunk comes just before)."""
    T = len(f.meas.valid)
    n = T // chunk
    order = np.roll(np.arange(T), -offset * chunk)
    take = lambda a: np.asarray(a)[order]
    restart = np.zeros(n, bool)
    if offset:
        restart[n - offset] = True
    return jax.tree.map(take, f.meas), jax.tree.map(take, f.info), restart


def stack_flights(flights: Sequence, chunk: int, n_devices: int | None = None,
                  stagger: bool = True) -> list:
    """`flights` (`LogFlight`s, each padded to a multiple of `chunk`) side by side, cut into
    chunks: [(meas, info, restart)] with leaves of shape (B', chunk, ...) and restart (B',).
    With `stagger` each log starts at its `stagger_offsets` chunk and restarts from its first
    one where restart is set (module docstring). The logs are padded to the longest with lost
    packets, and the batch to a B' that the CPU devices divide with blank logs (every packet
    lost, no reference force: they never update); each chunk is split over the devices
    (`shard_batch`). Every chunk of every batch of B' logs has the same shapes: one compile."""
    n_devices = n_devices or len(batch_devices())
    for f in flights:
        if len(f.meas.valid) % chunk:
            raise ValueError(f"log {f.name}: {len(f.meas.valid)} packets is not a multiple of "
                             f"chunk = {chunk} (pad it with `training_flights`)")
    L = padded_length([len(f.meas.valid) for f in flights], chunk)
    offsets = (stagger_offsets([len(f.meas.valid) // chunk for f in flights]) if stagger
               else [0] * len(flights))
    items = []
    for f, o in zip(flights, offsets, strict=True):
        meas, info, restart = _rotated(f, o, chunk)
        meas, info = pad_packets(meas, info, L)
        items.append((meas, info, np.concatenate([restart, np.zeros(L // chunk - len(restart),
                                                                    bool)])))
    blank_m, blank_i, _ = items[0]
    blank = (blank_m._replace(valid=np.zeros_like(np.asarray(blank_m.valid))),
             blank_i._replace(F_true_w=np.full_like(np.asarray(blank_i.F_true_w), np.nan)),
             np.zeros(L // chunk, bool))
    items += [blank] * (-len(items) % n_devices)
    stacked = jax.tree.map(lambda *a: np.stack([np.asarray(x) for x in a]), *items)
    packets, restart = stacked[:2], stacked[2]
    cut = lambda a: jax.tree.map(lambda x: x[:, a * chunk:(a + 1) * chunk], packets)
    return [shard_batch((*cut(a), restart[:, a])) for a in range(L // chunk)]


def fly_batch(est: LearningNeuroMHE, chunks: Sequence) -> BatchState:
    """One learning pass over a batch of logs (`stack_flights`' chunks), as scans of one chunk
    each carrying the batch's state (one compiled program for every log length)."""
    st = _batch_init(est, chunks[0][0])
    # the per-log state split over the devices as the chunks leave it (else a second compile)
    st = st._replace(mhe=shard_batch(st.mhe), ring=shard_batch(st.ring))
    for meas, info, restart in chunks:
        st = _batch_chunk(est, st, meas, info, restart)
    return st
