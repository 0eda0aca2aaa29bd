"""The closed-loop tracking loss of a window of flight, a differentiable function of the
estimator.

A training flight is flown forward once with the current estimator (`window_starts`), keeping
the loop's whole carry at the start of each window of `frames` frames. A window's loss is then
re-flown from its carry (`window_loss`): the same plant, sensors, EKF, Lee controller, link and
estimator, the same noise (every draw derives from the flight's key and the global frame index),
so the loss is a deterministic function of the estimator's parameters and `jax.grad` of it is
the exact gradient of that rollout. Reverse mode runs through the plant's rotor model, the
sensors, the EKF and the controller as they are; the MHE's own derivative is its KKT recursion
(`cnmhe.estimation._mhe_vjp`), never its Gauss-Newton iterations; the ticks are recomputed in
the backward pass rather than stored (`run_frames(..., remat=True)`). The carry at a window's start
is a constant of that window (truncated back-propagation): what the parameters did before the
window is the previous window's business.

    L = 1/T sum_{k in window} |p_k - r_k|^2 + tau_v^2 |v_k - v_ref,k|^2      (m^2)

with the true position p and velocity v of frame k's start and the reference r, v_ref of that
frame; tau_v (s) turns the small velocity term into metres. `tracking_rms` is sqrt(L), in m.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from cnmhe.sim._closed_loop import LoopCarry, init_carry, run_frames
from cnmhe.sim._loop_types import LoopConfig, Scenario
from cnmhe.sim._simulate import _slice_refs, _strong

TAU_V = 0.1  # s: a velocity error of 1 cm/s counts as a position error of 1 mm


class Windows(NamedTuple):
    """The windows of a batch of flights, flattened to one axis (flight-major).

    Attributes:
        carry: the loop's carry at each window's start (leading axis n_flights * n_windows).
        scenario: each window's scenario (its reference rows only).
        k0: () int32 per window: its first global frame index.
        flight: which flight of the batch each window came from.
    """

    carry: LoopCarry
    scenario: Scenario
    k0: jax.Array
    flight: np.ndarray


_init = eqx.filter_jit(jax.vmap(init_carry, in_axes=(None, 0, 0, 0)))
_run = eqx.filter_jit(jax.vmap(run_frames, in_axes=(None, 0, 0, 0, None)))


def _fly(cfg: LoopConfig, estimator, sc: Scenario, keys: jax.Array, frames: int,
         n_windows: int, keep_records: bool):
    """The batch flown window by window: (carries at the windows' starts, their scenarios,
    k0s, the records of the whole flights (flight axis first) or None)."""
    if frames < 1 or n_windows < 1:
        raise ValueError(f"flying windows: frames = {frames} and n_windows = {n_windows} "
                         "must be >= 1")
    carry = _strong(_init(cfg, estimator, _slice_refs(sc, 0, frames, 1), keys))
    carries, scens, k0s, recs = [], [], [], []
    for j in range(n_windows):
        chunk = _slice_refs(sc, j * frames, (j + 1) * frames, 1)
        carries.append(carry)
        scens.append(chunk)
        k0s.append(j * frames)
        carry, rec = _run(cfg, estimator, chunk, carry, jnp.asarray(j * frames))
        if keep_records:
            recs.append(jax.tree.map(np.asarray, rec))
    rec = (jax.tree.map(lambda *xs: np.concatenate(xs, 1), *recs) if keep_records else None)
    return carries, scens, k0s, rec


def fly_windows(cfg: LoopConfig, estimator, sc: Scenario, keys: jax.Array, frames: int,
                n_windows: int):
    """The records (flight axis first) of the flights that `window_starts` flies: the same
    compiled program, so that held-out flights of a training's batch compile nothing more."""
    return _fly(cfg, estimator, sc, keys, frames, n_windows, True)[3]


def window_starts(cfg: LoopConfig, estimator, sc: Scenario, keys: jax.Array, frames: int,
                  n_windows: int) -> Windows:
    """Fly a batch of flights (one estimator per flight: its array leaves carry the flight
    axis) for n_windows windows of `frames` frames; the carries at the windows' starts."""
    carries, scens, k0s, _ = _fly(cfg, estimator, sc, keys, frames, n_windows, False)
    n_f = keys.shape[0]
    # flight-major: window j of flight i sits at i * n_windows + j
    flat = lambda *xs: jnp.stack(xs, 1).reshape((-1,) + xs[0].shape[1:])
    return Windows(jax.tree.map(flat, *carries), jax.tree.map(flat, *scens),
                   jnp.tile(jnp.asarray(k0s, jnp.int32), n_f),
                   np.repeat(np.arange(n_f), n_windows))


def window_loss(cfg: LoopConfig, estimator, sc: Scenario, carry: LoopCarry, k0,
                tau_v: float = TAU_V) -> jax.Array:
    """L (m^2) of one window re-flown from `carry` with `estimator` (no batch axis)."""
    _, rec = run_frames(cfg, estimator, sc, carry, k0, remat=True)
    e_p = rec.p_w - rec.p_ref
    e_v = rec.v_w - sc.ref_v
    return jnp.mean(jnp.sum(e_p * e_p, -1) + tau_v**2 * jnp.sum(e_v * e_v, -1))


def _loss_of(trainable, rest, cfg, sc, carry, k0, tau_v):
    return window_loss(cfg, eqx.combine(trainable, rest), sc, carry, k0, tau_v)


def _value_and_grad(trainable, rest, cfg, sc, carry, k0, tau_v):
    # The carry's float leaves are differentiated too, and their gradient dropped: every
    # carry of the loops then has a tangent from the start, so JAX linearises each loop body
    # once instead of once per step of its search for the carries that depend on the
    # parameters (3 passes of the frame, 5 of the tick). The gradient in the parameters is the
    # same, bit for bit; tracing takes a quarter less time, trace and compile a fifth less.
    floats, others = eqx.partition(carry, eqx.is_inexact_array)

    def loss(tr, floats):
        return _loss_of(tr, rest, cfg, sc, eqx.combine(floats, others), k0, tau_v)

    L, (g, _) = jax.value_and_grad(loss, argnums=(0, 1))(trainable, floats)
    return L, g


# Every window of a batch at once: the estimator's leaves carry the window axis.
_AXES = (eqx.if_array(0), eqx.if_array(0), None, eqx.if_array(0), eqx.if_array(0),
         eqx.if_array(0), None)
window_value_and_grad = eqx.filter_jit(eqx.filter_vmap(_value_and_grad, in_axes=_AXES))
window_values = eqx.filter_jit(eqx.filter_vmap(_loss_of, in_axes=_AXES))
