"""NeuroMHE trained online inside the closed loop (the paper's Algorithm 1, inner loop).

`LearningNeuroMHE` is an off-board estimator (the protocol of estimation/_protocol.py) that also
learns: at every 50 Hz frame it solves the MHE with theta = weightmap(net(features)), computes the
analytic dxhat/dtheta (auxiliary MHE), the loss of the window against its target, the gradient
by the chain rule of Eq. 9 (analytic through the MHE, autodiff only through the network), clips
it and takes one Adam step. The network and the optimiser state live in the estimator's state,
so a whole training flight is one compiled rollout, and the next flight continues from them
(one optimiser for the whole run).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import optax

from cnmhe.estimation import (
    IDF,
    IDT,
    MHEConfig,
    MHEState,
    WeightMap,
    features_of,
    mhe_init,
    mhe_step_and_sensitivity,
)
from cnmhe.learning._loss import WindowLoss, chain_rule
from cnmhe.learning._optim import ClippedAdam


class LearnState(NamedTuple):
    mhe: MHEState
    params: Any  # the network's array leaves
    opt_state: Any
    ring: jax.Array  # (N + 1 + delay, 6) targets aligned with the window
    loss_sum: jax.Array
    n_updates: jax.Array
    grad_norm_sum: jax.Array


class LearningNeuroMHE(eqx.Module):
    """NeuroMHE that takes an Adam step per frame.

    Attributes:
        cfg: MHE configuration. weightmap: raw output -> theta.
        params: the network's array leaves to start from; static_net: its static part.
        opt_state: the optimiser state to start from (carried across flights).
        optimiser: `ClippedAdam` (a value: equal settings share one compiled flight).
        loss: the window loss (`WindowLoss`: which states, which target, W).
        delay: frames between the reference/truth the loop sees and the newest packet (the
            downlink latency in frames).
        learn: take optimiser steps (False: evaluate the same network without learning).
    """

    cfg: MHEConfig
    weightmap: WeightMap
    params: Any
    static_net: Any = eqx.field(static=True)
    opt_state: Any
    optimiser: ClippedAdam = eqx.field(static=True)
    loss: WindowLoss = eqx.field(static=True)
    delay: int = eqx.field(static=True, default=1)
    learn: bool = eqx.field(static=True, default=True)

    @property
    def net(self):
        return eqx.combine(self.params, self.static_net)

    def init(self, x0=None) -> LearnState:
        N = self.cfg.horizon
        return LearnState(mhe_init(self.cfg, x0), self.params, self.opt_state,
                          jnp.full((N + 1 + self.delay, 6), jnp.nan), jnp.asarray(0.0),
                          jnp.asarray(0, jnp.int32), jnp.asarray(0.0))

    def update(self, st: LearnState, meas, info):
        N = self.cfg.horizon
        target_now = self.loss.target_row(info)
        ring = jnp.concatenate([st.ring[1:], target_now[None]], 0)
        rows = ring[: N + 1]  # ring[N] is `delay` frames old: the newest packet's time

        kind = getattr(self.static_net, "features", "paper")
        features = features_of(self.cfg, kind, st.mhe, meas)

        def theta_of(params):
            return self.weightmap(eqx.combine(params, self.static_net)(features))

        theta, vjp = jax.vjp(theta_of, st.params)
        mhe, sol, X = mhe_step_and_sensitivity(self.cfg, st.mhe, meas, theta)
        # Eq. 9: dL/dparams = dL/dxhat . X . dtheta/dparams (the last by autodiff).
        L, dL_dtheta, g = chain_rule(self.loss, sol.xhat, rows, sol.window.y, X, vjp)
        # Learn only from full windows whose solve was accepted and whose targets are known.
        known = jnp.all(jnp.isfinite(rows))
        ok = (sol.good & (mhe.step > N + self.delay) & jnp.isfinite(L) & known
              & jnp.all(jnp.isfinite(dL_dtheta)))
        if self.learn:
            updates, opt_state = self.optimiser.update(g, st.opt_state, st.params)
            params = eqx.apply_updates(st.params, updates)
            keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, old)
            params, opt_state = keep(params, st.params), keep(opt_state, st.opt_state)
        else:
            params, opt_state = st.params, st.opt_state
        gnorm = optax.tree.norm(g)
        new = LearnState(mhe, params, opt_state, ring,
                         st.loss_sum + jnp.where(ok, L, 0.0),
                         st.n_updates + ok.astype(jnp.int32),
                         st.grad_norm_sum + jnp.where(ok, gnorm, 0.0))
        return new, sol.x_new[IDF], sol.x_new[IDT]
