"""The two learnable weight sources: the WeightNet (NeuroMHE) and a constant theta (the
fixed-weight MHE, learned once and state-independent). Both map features (6,) to the raw
output o (25,) that the WeightMap turns into theta."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from cnmhe.estimation import WeightMap, default_theta
from cnmhe.learning._weightnet import WeightNet


class ConstantNet(eqx.Module):
    """o = z * scale, whatever the features: a fixed-weight MHE whose weights can be trained.

    scale = |raw(theta0)| (static), as in `WeightNet.scaled`, so that an Adam step changes every
    weight by a similar relative amount.
    """

    z: jax.Array
    scale: tuple[float, ...] = eqx.field(static=True)

    def __call__(self, features):
        return self.z * jnp.asarray(self.scale)


def build_net(kind: str, key, wm: WeightMap, dt: float = 0.02):
    """A network of `kind` ("weightnet" or "fixed") that starts at the hand-tuned theta."""
    raw0 = np.asarray(wm.raw(default_theta(dt)))
    scale = np.maximum(np.abs(raw0), 1.0)
    if kind == "fixed":
        return ConstantNet(jnp.asarray(raw0 / scale), tuple(float(x) for x in scale))
    if kind == "weightnet":
        return WeightNet.scaled(key, default_theta(dt), wm)
    raise ValueError(f"unknown network kind {kind!r}; allowed: weightnet, fixed")


def net_spec(kind: str) -> dict:
    """What a model file records to rebuild the network's skeleton."""
    if kind == "fixed":
        return {"kind": "fixed", "outputs": 25}
    return {"kind": "weightnet", "inputs": 6, "hidden": [30, 30], "outputs": 25,
            "activation": "relu"}
