"""The two learnable weight sources: the WeightNet (NeuroMHE) and a constant theta (the
fixed-weight MHE, learned once and state-independent). Both map features (6,) to the raw
output o (25,) that the WeightMap turns into theta."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from cnmhe.estimation import WeightMap, check_theta, default_theta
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


def as_weightnet(net, features: str = "paper"):
    """`net` as a WeightNet that gives the same raw output o for any input: a ConstantNet
    becomes hidden layers and last weights of zero and last bias z (o = (0 h + z) scale, the
    same bits). Its last bias's gradient is then the gradient in z. A fixed theta and a network
    with the same `features` thus fly and differentiate one compiled program. A WeightNet is
    returned as it is."""
    if not isinstance(net, ConstantNet):
        return net
    w = WeightNet(jax.random.key(0), out_scale=net.scale, features=features)
    w = jax.tree.map(jnp.zeros_like, w)
    return eqx.tree_at(lambda m: m.layers[2].bias, w, net.z)


def constant_part(grads):
    """The ConstantNet-shaped part of an `as_weightnet` carrier's gradient: its last bias."""
    return grads.layers[2].bias


def build_net(kind: str, key, wm: WeightMap, dt: float = 0.02, *, theta0=None,
              features: str = "paper"):
    """A network of `kind` ("weightnet" or "fixed") that starts at theta0 (default the
    hand-tuned theta), whatever its input; a weightnet reads the feature set `features`.

    The raw-output scale is always that of the hand-tuned theta, so that a model file's
    skeleton (built without theta0) has the same static fields as the trained network."""
    raw_hand = np.asarray(wm.raw(default_theta(dt)))
    scale = np.maximum(np.abs(raw_hand), 1.0)
    start = default_theta(dt) if theta0 is None else check_theta(theta0)
    if kind == "fixed":
        return ConstantNet(jnp.asarray(wm.raw(start) / scale), tuple(float(x) for x in scale))
    if kind == "weightnet":
        return WeightNet(key, start, wm, out_scale=scale, features=features)
    raise ValueError(f"unknown network kind {kind!r}; allowed: weightnet, fixed")


def skeleton_from_meta(meta: dict, wm: WeightMap, dt: float = 0.02):
    """The network skeleton a model file's metadata describes (its weights are loaded into it)."""
    spec = meta["net"]
    return build_net(spec["kind"], jax.random.key(0), wm, dt,
                     features=spec.get("features", "paper"))


def net_spec(kind: str, features: str = "paper") -> dict:
    """What a model file records to rebuild the network's skeleton."""
    if kind == "fixed":
        return {"kind": "fixed", "outputs": 25}
    return {"kind": "weightnet", "inputs": 6, "hidden": [30, 30], "outputs": 25,
            "activation": "relu", "features": features}
