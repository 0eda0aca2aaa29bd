"""Chunked rollouts: any flight length reuses one compiled chunk of frames.

The scan length is part of a compiled function's shape, so flying a 11 s hover and a 27 s figure-8
through one `lax.scan` each would compile twice. Here a flight is cut into chunks of
`chunk_frames` frames (the reference padded by holding its last row), each chunk is one call of
the same compiled function, and the carry goes from call to call. A progress callback gets the
frames done after each chunk.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Literal, overload

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from cnmhe.runtime import batch_devices, shard_batch
from cnmhe.sim._closed_loop import LoopCarry, init_carry, run_frames
from cnmhe.sim._loop_types import FlightRecord, LoopConfig, Scenario, cast_floats

# The simulator's keys are threefry keys, JAX's default: a flight's noise then depends on its
# seed alone. "rbg" keys (XLA's RngBitGenerator) were faster, but under vmap JAX draws the whole
# batch's bits from one key of the batch (its batching rule, jax PR 20094), so a flight's noise
# depended on which flights shared its batch: the same seed flew differently alone and in the
# evaluation grid. Threefry cost 10-25 % of the loop's speed when measured against rbg (batch
# 64, camera path, a shared machine).
PRNG_IMPL = "threefry2x32"


def sim_key(seed: int) -> jax.Array:
    """The PRNG key of a simulated flight."""
    return jax.random.key(int(seed), impl=PRNG_IMPL)


def sim_keys(seeds) -> jax.Array:
    """A batch of flight keys, one per seed."""
    return jnp.stack([sim_key(s) for s in np.asarray(seeds).ravel()])


_REF_FIELDS = ("ref_p", "ref_v", "ref_a", "ref_j", "ref_yaw", "ref_yaw_rate")

_init_single = eqx.filter_jit(init_carry)
_run_single = eqx.filter_jit(run_frames)
_init_batch = eqx.filter_jit(jax.vmap(init_carry, in_axes=(None, None, 0, 0)))
_run_batch = eqx.filter_jit(jax.vmap(run_frames, in_axes=(None, None, 0, 0, None)))
# One estimator per flight: every array leaf of the estimator carries the flight axis too.
_init_batch_est = eqx.filter_jit(jax.vmap(init_carry, in_axes=(None, 0, 0, 0)))
_run_batch_est = eqx.filter_jit(jax.vmap(run_frames, in_axes=(None, 0, 0, 0, None)))


def compiled_programs() -> int:
    """How many programs `simulate`'s compiled functions hold so far (all batch modes).

    A new value of any array leaf (a latency, a loss probability, a wind) reuses a program;
    a new structure (estimator type, chunk length, fan count) adds one. Tests and sweeps
    compare this count before and after a flight to prove a value did not recompile.
    """
    fns = (_init_single, _run_single, _init_batch, _run_batch, _init_batch_est, _run_batch_est)
    return sum(f._cached._cache_size() for f in fns)


def stack_estimators(estimators: list):
    """One estimator pytree whose array leaves have a leading flight axis (same structure)."""
    arrays = [eqx.filter(e, eqx.is_array) for e in estimators]
    static = eqx.filter(estimators[0], eqx.is_array, inverse=True)
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *arrays)
    return eqx.combine(stacked, static)


def _strong(carry):
    """The carry with every weakly typed array made strong (same dtype and values).

    A chunk returns strongly typed leaves; if the carry going into the first chunk had a weak
    one (an estimator's `init` writing jnp.asarray(0.0), say), the second chunk would not match
    the first one's program and the chunk would compile twice.
    """
    def fix(x):
        if isinstance(x, jax.Array) and getattr(x, "weak_type", False):
            return jnp.asarray(x, dtype=x.dtype)
        return x

    return jax.tree.map(fix, carry)


def _slice_refs(sc: Scenario, a: int, b: int, axis: int) -> Scenario:
    def cut(x):
        n = x.shape[axis]
        idx = np.minimum(np.arange(a, b), n - 1)  # past the end: hold the last row
        return jnp.take(x, idx, axis=axis)

    return sc._replace(**{f: cut(getattr(sc, f)) for f in _REF_FIELDS})


@overload
def simulate(cfg: LoopConfig, estimator, sc: Scenario, key, *, batched: bool = False,
             chunk_frames: int = 250, progress: Callable[[int, int], None] | None = None,
             return_carry: Literal[False] = False, per_flight_estimator: bool = False
             ) -> FlightRecord: ...
@overload
def simulate(cfg: LoopConfig, estimator, sc: Scenario, key, *, batched: bool = False,
             chunk_frames: int = 250, progress: Callable[[int, int], None] | None = None,
             return_carry: Literal[True], per_flight_estimator: bool = False
             ) -> tuple[FlightRecord, LoopCarry]: ...
def simulate(cfg: LoopConfig, estimator, sc: Scenario, key, *, batched: bool = False,
             chunk_frames: int = 250, progress: Callable[[int, int], None] | None = None,
             return_carry: bool = False, per_flight_estimator: bool = False
             ) -> FlightRecord | tuple[FlightRecord, LoopCarry]:
    """Fly a scenario (or a batch of them) and return the record as NumPy arrays.

    Args:
        cfg, estimator: as for `rollout`.
        sc: one scenario, or a stacked batch (leading flight axis) when `batched`.
        key: a PRNG key, or a batch of keys (one per flight) when `batched`.
        chunk_frames: frames per compiled call (the compile is reused for any length).
        progress: called as progress(frames_done, frames_total) after each chunk.
        per_flight_estimator: with `batched`, the estimator's array leaves carry the flight
            axis (see `stack_estimators`): every flight runs its own estimator (for example
            thirteen contexts trained at once).
        return_carry: also return the final LoopCarry (the estimator's final state is in
            carry.est: a learning estimator's trained network, for example).
    With cfg.precision "float32", the scenario and the vehicle's configs are cast to float32
    here; the record's vehicle-side fields come back in float32.
    Returns:
        FlightRecord with NumPy leaves, (T, ...) or (B, T, ...); with return_carry,
        (record, carry).
    """
    axis = 1 if batched else 0
    n = sc.ref_p.shape[axis]
    if chunk_frames < 1:
        raise ValueError(f"chunk_frames must be >= 1, got {chunk_frames}")
    if per_flight_estimator and not batched:
        raise ValueError("per_flight_estimator needs batched=True")
    if cfg.precision != "float64":  # the vehicle's side in float32 (LoopConfig.precision)
        cfg = cfg.with_precision(cfg.precision)
        sc = cast_floats(sc, cfg.dtype)
    if per_flight_estimator:
        init, run = _init_batch_est, _run_batch_est
    elif batched:
        init, run = _init_batch, _run_batch
    else:
        init, run = _init_single, _run_single
    B = int(key.shape[0]) if batched else 1
    if batched:  # tiles of the batch, each split over the CPU cores (no-op on one device)
        flights = []
        for idx in batch_tiles(B, len(batch_devices())):
            whole = len(idx) == B  # one tile of the batch as it is: nothing to gather
            pick = (lambda tree: tree) if whole else functools.partial(_pick, idx=idx)
            est = estimator
            if per_flight_estimator:
                arrays, static = eqx.partition(pick(estimator), eqx.is_array)
                est = eqx.combine(shard_batch(arrays), static)
            flights.append((est, shard_batch(pick(sc)), shard_batch(pick(key))))
    else:
        flights = [(estimator, sc, key)]
    carries = [_strong(init(cfg, est, _slice_refs(s_, 0, chunk_frames, axis), k_))
               for est, s_, k_ in flights]
    parts = [[] for _ in flights]  # each tile's chunks
    for a in range(0, n, chunk_frames):
        for t, (est, s_, _) in enumerate(flights):
            carries[t], rec = run(cfg, est, _slice_refs(s_, a, a + chunk_frames, axis),
                                  carries[t], jnp.asarray(a))
            parts[t].append(jax.tree.map(np.asarray, rec))
        if progress is not None:
            progress(min(a + chunk_frames, n), n)
    tiles = [jax.tree.map(lambda *xs: np.concatenate(xs, axis=axis), *p) for p in parts]
    rec = jax.tree.map(lambda *xs: np.concatenate(xs)[:B] if batched else xs[0], *tiles)
    rec = jax.tree.map(lambda x: np.take(x, np.arange(n), axis=axis), rec)
    if not return_carry:
        return rec
    carry = carries[0] if not batched else jax.tree.map(
        lambda *xs: jnp.concatenate(xs)[:B], *carries)
    return rec, carry


def _pick(tree, idx):
    """The flights `idx` of a batched tree (every array leaf indexed on its leading axis)."""
    return jax.tree.map(lambda x: x[idx] if eqx.is_array(x) else x, tree)


# Flights per compiled call of a batch at most: a larger batch is flown in tiles of equal size,
# one after another, so one call's buffers stay bounded. Its speed does not depend on the tile
# here: at 1024 flights, tiles of 128, 256 and 1024 ran within the machine's noise (+-15 %,
# on a 2-core machine, 2026-12-18). What pays is the padding to the device count: a batch
# of 13 hand-MHE flights ran on one core, padded to 14 on both, 1.3 x faster (3 padded to 4:
# 1.28 x). Padding costs its extra flights' work, which is lost when the other cores are busy
# anyway (two test workers, say), so small batches, where it would cost a third or more, are
# not padded.
BATCH_TILE = 1024
PAD_FROM = 8  # flights: a batch this large is padded to the device count (<= 1/8 more work)


def batch_tiles(B: int, n_devices: int = 1, tile: int = BATCH_TILE) -> list[np.ndarray]:
    """The flight indices of each tile of a batch of B: as few tiles as `tile` allows, of
    equal size, from PAD_FROM flights on a multiple of `n_devices` (so that every tile is
    split over the cores); the last is padded by repeating the batch's last flight, whose
    copies are dropped afterwards."""
    if B < 1:
        raise ValueError(f"a batch needs at least one flight, got {B}")
    n = -(-B // tile)
    size = -(-B // n)
    if B >= PAD_FROM:
        size = -(-size // n_devices) * n_devices
    return [np.minimum(np.arange(a, a + size), B - 1) for a in range(0, n * size, size)]
