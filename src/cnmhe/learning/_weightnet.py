"""WeightNet: the network that maps measured [v_w, omega_b] to the MHE's 25 raw weights.

The paper's network (System Parameters): 6 -> 30 -> 30 -> 25, ReLU, fully connected. Its output
o goes through `WeightMap` (theta = eps + o^2, gamma = g_min + (1 - g_min) sigmoid(o)), so any
output is a valid set of weights. Deviations from the NeuroMHE reference, on purpose:
- no spectral normalisation of the layers (the paper does not mention it);
- the last layer's bias is set so that the network starts at a chosen theta0 (by default the
  hand-tuned fixed-weight MHE, `default_theta`) whatever its input, and its weights are drawn
  small (init_scale) so that every layer still gets a gradient from the first step;
- optional fixed scalings: the input is multiplied by in_scale and the raw output by out_scale.
  The paper feeds the raw measurement and uses unit out_scale; with SI units the raw weights
  span 1e1..1e5 (see `default_theta`), so out_scale = |raw(theta0)| makes one Adam step change
  every weight by a similar relative amount (`WeightNet.scaled`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from cnmhe._types import Array, Float
from cnmhe.estimation import WeightMap, check_features, check_theta, default_theta

N_IN, N_OUT, WIDTH = 6, 25, 30


def _as_scale(value, n: int, name: str) -> tuple[float, ...]:
    arr = np.broadcast_to(np.asarray(1.0 if value is None else value, dtype=float), (n,))
    if not (np.all(np.isfinite(arr)) and np.all(arr > 0)):
        raise ValueError(f"WeightNet.{name} must be {n} positive finite numbers, got "
                         f"{arr.tolist()}")
    return tuple(float(a) for a in arr)


class WeightNet(eqx.Module):
    """MLP 6 -> width -> width -> 25 with ReLU; input measured [v_w (m/s), omega_b (rad/s)].

    Attributes:
        layers: the three Linear layers.
        in_scale: (6,) fixed input multipliers (static).
        out_scale: (25,) fixed output multipliers (static).
    """

    layers: tuple[eqx.nn.Linear, eqx.nn.Linear, eqx.nn.Linear]
    in_scale: tuple[float, ...] = eqx.field(static=True)
    out_scale: tuple[float, ...] = eqx.field(static=True)
    features: str = eqx.field(static=True)

    def __init__(self, key, theta0=None, weightmap: WeightMap | None = None,
                 in_scale=None, out_scale=None, width: int = WIDTH, init_scale: float = 1e-2,
                 features: str = "paper"):
        """Build the network.

        Args:
            key: PRNG key of the layer initialisation.
            theta0: (25,) weights the untrained network outputs (default `default_theta()`).
            weightmap: the map its output goes through (default `WeightMap()`).
            in_scale, out_scale: fixed scalings (scalars or arrays of 6 / 25), default 1.
            width: hidden width (30 in the paper).
            init_scale: multiplier of the last layer's initial weights.
            features: the feature set it reads ("paper": measured [v_w, omega_b];
                "heading_free": see cnmhe.estimation._features), a static label that the
                estimators read.
        """
        if not isinstance(width, int) or width < 1:
            raise ValueError(f"WeightNet.width = {width!r} must be a positive integer")
        wm = WeightMap() if weightmap is None else weightmap
        theta0 = default_theta() if theta0 is None else check_theta(theta0)
        self.features = check_features(features)
        self.in_scale = _as_scale(in_scale, N_IN, "in_scale")
        self.out_scale = _as_scale(out_scale, N_OUT, "out_scale")
        k1, k2, k3 = jax.random.split(key, 3)
        l1 = eqx.nn.Linear(N_IN, width, key=k1)
        l2 = eqx.nn.Linear(width, width, key=k2)
        l3 = eqx.nn.Linear(width, N_OUT, key=k3)
        bias = jnp.asarray(wm.raw(theta0) / np.asarray(self.out_scale))
        l3 = eqx.tree_at(lambda m: (m.weight, m.bias), l3, (l3.weight * init_scale, bias))
        self.layers = (l1, l2, l3)

    @classmethod
    def scaled(cls, key, theta0=None, weightmap: WeightMap | None = None, **kw) -> WeightNet:
        """A WeightNet whose out_scale is |raw(theta0)| (floored at 1): raw outputs near +-1."""
        wm = WeightMap() if weightmap is None else weightmap
        theta0 = default_theta() if theta0 is None else check_theta(theta0)
        return cls(key, theta0, wm, out_scale=np.maximum(np.abs(wm.raw(theta0)), 1.0), **kw)

    def __call__(self, features: Float[Array, "6"]) -> Float[Array, "25"]:
        """Raw output o (25,) for measured [v_w, omega_b] (6,); theta = weightmap(o)."""
        h = features * jnp.asarray(self.in_scale)
        h = jax.nn.relu(self.layers[0](h))
        h = jax.nn.relu(self.layers[1](h))
        return self.layers[2](h) * jnp.asarray(self.out_scale)
