"""The optimiser of training as a value: gradient clipping by global norm, then Adam.

The optimiser is a static field of the learning estimator, so it is part of the key of every
compiled training flight. An optax chain compares by identity (a new one would recompile the
flight); `ClippedAdam` compares and hashes by its two numbers and builds the chain when asked, so
two trainings with the same settings share one compiled program.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import optax


@dataclass(frozen=True)
class ClippedAdam:
    """Clip the gradient to a global norm of at most clip_norm, then take an Adam step of rate lr.

    Calling it returns the optax transformation; `init` and `update` are its two functions.
    """

    lr: float = 1e-4
    clip_norm: float = 1.0

    def __post_init__(self):
        for name in ("lr", "clip_norm"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"ClippedAdam.{name} = {v!r} must be a positive number")

    def __call__(self) -> optax.GradientTransformation:
        return optax.chain(optax.clip_by_global_norm(self.clip_norm), optax.adam(self.lr))

    def init(self, params) -> optax.OptState:
        """The optimiser state of `params` (a pytree of arrays)."""
        return self().init(params)

    def update(self, grads, state: optax.OptState, params):
        """(updates, new state) for `grads` at `params`."""
        return self().update(grads, state, params)


def cap_log_change(theta_of, params, updates, cap: float, rounds: int = 2):
    """`updates` scaled down (never up) so that no weight of theta moves by more than `cap` in
    log, |log theta_new - log theta_old| <= cap, wherever `theta_of(params) -> (..., 25)` is
    evaluated (a fixed theta: one row; a network: its theta at a set of reference features).

    The log-change is not linear in the update, so each round aims 2 % below the cap and the
    scaling is repeated `rounds` times; a round can only shrink the step. Returns (updates, the
    largest log-change of the result).
    """
    import equinox as eqx  # local: this module is otherwise free of equinox
    import jax
    import jax.numpy as jnp

    log0 = jnp.log(theta_of(params))

    def change(u):
        return jnp.max(jnp.abs(jnp.log(theta_of(eqx.apply_updates(params, u))) - log0))

    for _ in range(rounds):
        r = change(updates)
        s = jnp.where(r > cap, 0.98 * cap / jnp.maximum(r, 1e-30), 1.0)
        updates = jax.tree.map(lambda u, s=s: u * s, updates)
    return updates, change(updates)
