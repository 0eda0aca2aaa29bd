"""The deployed contextual estimator: one MHE window, several trained networks, and the rule
that picks which network sets the weights at every frame (the paper's "Weight Usage").

The window, the warm start and the arrival cost are shared: switching models changes the weights
theta of the next solve, never resets the estimator. Modes (static):
- "recognise": the online recogniser (`_recognizer.py`) names the context; V's best model for it
  sets theta (Contextual NeuroMHE with a K-model bank);
- "map": the environment's quadrant label of the measured position names the context;
- "oracle": the true context (FullContext; simulation only);
- "single": the model V's best_model gives context 0 (OneContext: fill best_model with the one
  model's index).
The mode is data (mode_id), so every mode runs the same compiled loop.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from cnmhe.contextual._recognizer import (
    RecognizerConfig,
    RecState,
    quadrant_context,
    rec_init,
    rec_step,
    window_force,
)
from cnmhe.estimation import (
    IDF,
    IDT,
    MHEConfig,
    MHEState,
    WeightMap,
    features_of,
    mhe_init,
    mhe_step,
)

MODES = ("recognise", "map", "oracle", "single")
SOURCES = ("estimate", "window")  # the force the recogniser reads (see _recognizer.py)


class BankState(NamedTuple):
    mhe: MHEState
    rec: RecState
    context: jnp.ndarray  # () the context the weights were chosen for
    model: jnp.ndarray  # () the model that set them


class BankEstimator(eqx.Module):
    """K trained networks behind one MHE, switched by context.

    Attributes:
        cfg, weightmap: the MHE and its weight map (shared by every model).
        params: the networks' array leaves stacked along a leading model axis (K, ...).
        static_net: the networks' common static part.
        best_model: (n_contexts,) index of V's best model for each context.
        rec: the recogniser's configuration.
        quadrants, bounds_lo, bounds_hi: the environment's labels (mode "map").
        mode_id: index into MODES.
        context_names: the contexts' names in index order (static; for logs and plots).
        recognise_from: "estimate" (the bank's own force estimate) or "window" (the MHE
            window's model residual, `window_force`), static.
    """

    cfg: MHEConfig
    weightmap: WeightMap
    params: object
    static_net: object = eqx.field(static=True)
    best_model: jnp.ndarray
    rec: RecognizerConfig
    quadrants: jnp.ndarray
    bounds_lo: jnp.ndarray
    bounds_hi: jnp.ndarray
    mode_id: jnp.ndarray  # () index into MODES: data, so every mode shares one compiled loop
    context_names: tuple[str, ...] = eqx.field(static=True, default=())
    recognise_from: str = eqx.field(static=True, default="estimate")

    def __check_init__(self):
        if self.recognise_from not in SOURCES:
            raise ValueError(f"BankEstimator recognise_from = {self.recognise_from!r}; allowed: "
                             f"{SOURCES}")

    @classmethod
    def from_nets(cls, nets: list, best_model, rec: RecognizerConfig, *, mode="recognise",
                  cfg: MHEConfig | None = None, weightmap: WeightMap | None = None,
                  quadrants=(0, 0, 0, 0), bounds=((0, 0, 0), (1.5, 1.5, 1.0)),
                  context_names=(), recognise_from: str = "estimate") -> BankEstimator:
        if not nets:
            raise ValueError("BankEstimator needs at least one trained network")
        best = np.asarray(best_model, np.int32)
        if best.min() < 0 or best.max() >= len(nets):
            raise ValueError(f"best_model indices {best.tolist()} do not fit {len(nets)} models")
        parts = [eqx.partition(n, eqx.is_array) for n in nets]
        statics = {id(type(p[1])) for p in parts}
        if len(statics) != 1:
            raise ValueError("every network of a bank must have the same architecture")
        stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *[p[0] for p in parts])
        # Deployed, never differentiated: the deployed solver setting. With the gradient's tight
        # tolerance more steps of a turbulent flight are flagged unconverged and hold the last
        # estimate (tailwind_high route, hand-tuned theta, 4 flights: 0.204 vs 0.190 m RMS).
        cfg = cfg or MHEConfig.deployed()
        if mode not in MODES:
            raise ValueError(f"BankEstimator mode = {mode!r}; allowed: {MODES}")
        return cls(cfg, weightmap or WeightMap(horizon=cfg.horizon), stacked, parts[0][1],
                   jnp.asarray(best), rec, jnp.asarray(quadrants, jnp.int32),
                   jnp.asarray(bounds[0], float), jnp.asarray(bounds[1], float),
                   jnp.asarray(MODES.index(mode), jnp.int32), tuple(context_names),
                   recognise_from)

    def init(self, x0=None) -> BankState:
        z = jnp.asarray(self.rec.initial, jnp.int32)
        return BankState(mhe_init(self.cfg, x0), rec_init(self.rec), z, self.best_model[z])

    def _context(self, st: BankState, info):
        by_mode = jnp.stack([
            st.rec.current,
            quadrant_context(self.quadrants, self.bounds_lo, self.bounds_hi, info.p_meas),
            jnp.clip(jnp.asarray(info.context, jnp.int32), 0, self.best_model.shape[0] - 1),
            jnp.asarray(0, jnp.int32)]).astype(jnp.int32)
        return by_mode[self.mode_id]

    def update(self, st: BankState, meas, info):
        ctx = self._context(st, info)
        model = self.best_model[ctx].astype(jnp.int32)
        params = jax.tree.map(lambda p: p[model], self.params)
        net = eqx.combine(params, self.static_net)
        kind = getattr(net, "features", "paper")
        theta = self.weightmap(net(features_of(self.cfg, kind, st.mhe, meas)))
        mhe, sol = mhe_step(self.cfg, st.mhe, meas, theta)
        F, tau = sol.x_new[IDF], sol.x_new[IDT]
        if self.recognise_from == "window":
            F_rec, ok = window_force(self.cfg.vehicle.mass, self.cfg.dt, mhe.y[:, :3], mhe.f,
                                     mhe.q_wb, mhe.mask)
        else:
            F_rec, ok = F, sol.good
        rec = rec_step(self.rec, st.rec, meas.v_w, F_rec, meas.valid & ok)
        return BankState(mhe, rec, ctx, model), F, tau

    def tag(self, st: BankState):
        """The context the weights were chosen for (logged as est_tag)."""
        return st.context
