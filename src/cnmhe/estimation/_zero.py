"""The estimator of the base controller: it estimates no disturbance at all."""

import equinox as eqx
import jax.numpy as jnp


class ZeroEstimator(eqx.Module):
    """Disturbance-unaware baseline: F_dist = 0, tau_dist = 0 at every frame."""

    def init(self, x0):
        return jnp.zeros(())

    def update(self, state, meas, info):
        z = jnp.zeros(3, dtype=meas.v_w.dtype)
        return state, z, z
