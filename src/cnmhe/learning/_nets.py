"""The two learnable weight sources: the WeightNet (NeuroMHE) and a constant theta (the
fixed-weight MHE, learned once and state-independent). Both map features (6,) to the raw
output o (25,) that the WeightMap turns into theta."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from cnmhe.estimation._weights import WeightMap, default_theta


class ConstantNet(eqx.Module):
    """o = raw, whatever the features: a fixed-weight MHE whose weights can still be trained."""

    raw: jax.Array

    def __call__(self, features):
        return self.raw


def build_net(kind: str, key, wm: WeightMap, dt: float = 0.02):
    """A network of `kind` ("weightnet" or "fixed") that starts at the hand-tuned theta."""
    raw0 = jnp.asarray(wm.raw(default_theta(dt)))
    if kind == "fixed":
        return ConstantNet(raw0)
    if kind == "weightnet":
        from cnmhe.learning._weightnet import WeightNet

        return WeightNet(key, raw_bias=raw0)
    raise ValueError(f"unknown network kind {kind!r}; allowed: weightnet, fixed")


def net_spec(kind: str) -> dict:
    """What a model file records to rebuild the network's skeleton."""
    if kind == "fixed":
        return {"kind": "fixed", "outputs": 25}
    return {"kind": "weightnet", "inputs": 6, "hidden": [30, 30], "outputs": 25,
            "activation": "relu"}
