"""The NeuroMHE training loss (Eq. 8) and its gradient by the chain rule of Eq. 9.

    L = sum_{k=0}^{N} (xhat_k - r_k)^T W (xhat_k - r_k)                        (Eq. 8)
    dL/dvarpi = sum_k dL/dxhat_k  dxhat_k/dtheta  dtheta/dvarpi                 (Eq. 9)

on the kinematic states (v_w, omega_b) against a target r (the reference, or the NeuroMHE
blend 0.6 reference + 0.4 measurement), or, supervised, on the disturbance states (d_f, d_t)
against a known disturbance. dxhat/dtheta is the MHE's analytic sensitivity X (N+1, 12, 25)
(`mhe_sensitivity`); autodiff is used only through the weight map and the network.
"""

from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp

from cnmhe._types import Array, Float

States = Literal["kinematic", "disturbance"]
STATES: tuple[str, ...] = ("kinematic", "disturbance")
_INDEX = {"kinematic": (0, 1, 2, 6, 7, 8), "disturbance": (3, 4, 5, 9, 10, 11)}


def _check_states(states: str) -> tuple[int, ...]:
    if states not in _INDEX:
        raise ValueError(f"states = {states!r}; allowed: {STATES}")
    return _INDEX[states]


def blend_target(reference: Float[Array, "n1 6"], measured: Float[Array, "n1 6"],
                 ref_weight: float = 0.6) -> Float[Array, "n1 6"]:
    """NeuroMHE's target: ref_weight * reference + (1 - ref_weight) * measurement ([v, omega])."""
    if not 0.0 <= ref_weight <= 1.0:
        raise ValueError(f"blend_target: ref_weight = {ref_weight!r} must lie in [0, 1]")
    return ref_weight * reference + (1.0 - ref_weight) * measured


def window_loss(xhat: Float[Array, "n1 12"], target: Float[Array, "n1 6"],
                W: Float[Array, "6"] | Float[Array, "6 6"],
                states: States = "kinematic") -> Float[Array, ""]:
    """Eq. 8 over one window.

    Args:
        xhat: (N+1, 12) the MHE's estimates.
        target: (N+1, 6) r_k: [v_w, omega_b] for "kinematic", [d_f, d_t] for "disturbance".
        W: (6,) diagonal or (6, 6) weight (choose it for the units: for disturbances, e.g.
            1 / (0.01 N)^2 and 1 / (1e-5 N m)^2).
        states: which states the loss compares.
    """
    e = xhat[:, jnp.array(_check_states(states))] - target
    W = jnp.asarray(W)
    if W.ndim == 1:
        return jnp.sum(e * e * W)
    return jnp.einsum("ki,ij,kj->", e, W, e)


def loss_and_grad(net, weightmap, features: Float[Array, "6"], sol, X: Float[Array, "n1 12 25"],
                  target: Float[Array, "n1 6"], W, states: States = "kinematic"):
    """L (Eq. 8) and dL/dnet (Eq. 9) for one MHE step.

    Args:
        net: the network (an Equinox module; e.g. `WeightNet`).
        weightmap: raw output -> theta (`WeightMap`).
        features: (6,) the network input the MHE step used (theta = weightmap(net(features))).
        sol: the step's `MHESolution` (its xhat (N+1, 12) is used).
        X: (N+1, 12, 25) dxhat/dtheta from `mhe_sensitivity` for that step.
        target, W, states: as in `window_loss`.
    Returns:
        (L, grads) with grads a pytree like net (its array leaves).
    """
    L, dL_dx = jax.value_and_grad(window_loss)(sol.xhat, target, W, states)
    dL_dtheta = jnp.einsum("kx,kxt->t", dL_dx, X)
    _, vjp = eqx.filter_vjp(lambda n: weightmap(n(features)), net)
    (grads,) = vjp(dL_dtheta)
    return L, grads
