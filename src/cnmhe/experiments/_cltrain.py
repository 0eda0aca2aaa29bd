"""Closed-loop training in the simulator: the estimator learns what the controller needs.

The default of `cnmhe train`. One sample of an episode flies every context's training route
(`cnmhe.sim.route_scenario`: through the context's jet in four headings, hovering inside it,
entering and leaving it) once with the current models, keeps the loop's carry at the start of
each window of `window_s` (`cnmhe.sim._windows`), re-flies every window with reverse mode on and
takes one Adam step per model with the mean gradient of its windows:

    L = mean over the windows of 1/T sum_k |p_k - r_k|^2 + tau_v^2 |v_k - v_ref,k|^2     (m^2)

the exact gradient of the rollout (plant, sensors, EKF, Lee controller, link, and the MHE by its
KKT recursion). Each update is clipped (global norm, then Adam) and capped so that no weight of
theta changes by more than `log_cap` in log (`cap_log_change`, at the windows' start features).
After each episode the same loss is measured on held-out flights (`stop_seed`, never the
evaluation's seeds) and a model stops at its first rise (the trainer's "held_out" rule).

A weight network with `start="fixed"` first trains one fixed theta (a `ConstantNet`) with the
same loss and starts there: the fixed theta is both the strongest fixed-weight baseline and the
network's starting point; its curve and theta go into the network's model file.

Force and torque decoupling: on the paper's camera path (the default lab) the torque estimate
reaches nothing (a position setpoint cannot carry it), so the loss's gradient in the rotational
block's weights is exactly zero and the shared forgetting factors are steered by the force
estimate alone. On the "direct" path the torque estimate enters the controller, and its effect on
tracking is what the gradient follows.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from cnmhe.estimation import DownlinkMeas, MHEConfig, NeuroMHE, WeightMap, features_of
from cnmhe.experiments._bands import force_diagnostics
from cnmhe.experiments._labloop import lab_loop
from cnmhe.experiments._seeds import stop_seed, train_seed
from cnmhe.learning import (
    ConstantNet,
    TrainConfig,
    TrainResult,
    as_weightnet,
    build_net,
    cap_log_change,
    constant_part,
    train,
)
from cnmhe.sim import (
    ROUTE_FRAMES,
    route_scenario,
    sim_keys,
    stack_estimators,
    stack_scenarios,
)
from cnmhe.sim._windows import fly_windows, window_starts, window_value_and_grad
from cnmhe.world import Context, Lab, default_lab


def theta_of_net(net, wm: WeightMap) -> np.ndarray:
    """The theta of a state-independent network (a ConstantNet): its output for any input."""
    return np.asarray(wm(net(jnp.zeros(6))))


def tracking_loss(rec, ref_v, tau_v: float) -> np.ndarray:
    """L (m^2) of whole flights, (B,) from a batched FlightRecord and its (B, T, 3) ref_v."""
    e_p = np.asarray(rec.p_w) - np.asarray(rec.p_ref)
    e_v = np.asarray(rec.v_w) - np.asarray(ref_v)
    return np.mean(np.sum(e_p**2, -1) + tau_v**2 * np.sum(e_v**2, -1), -1)


def _take(tree, idx):
    return jax.tree.map(lambda leaf: leaf[idx], tree)


def _trainable(est):
    """The partition spec of a (stacked) NeuroMHE: its network's arrays only."""
    spec = jax.tree.map(lambda _: False, est)
    return eqx.tree_at(lambda e: e.net, spec, replace=jax.tree.map(eqx.is_array, est.net))


@eqx.filter_jit
def _update(optimiser, wm, net, grads, opt_state, features, cap):
    params, static = eqx.partition(net, eqx.is_array)
    updates, opt_state = optimiser.update(grads, opt_state, params)

    def theta_of(p):
        return jax.vmap(lambda f: wm(eqx.combine(p, static)(f)))(features)

    updates, change = cap_log_change(theta_of, params, updates, cap)
    return eqx.combine(eqx.apply_updates(params, updates), static), opt_state, change


def _start_features(cfg: MHEConfig, kind: str, carry):
    """The network inputs at the windows' starts (the cap's reference points)."""
    d = carry.down_out
    meas = DownlinkMeas(d.nav.v_w, d.nav.omega_b, d.nav.q_wb, d.f, d.M_b,
                        jnp.ones(d.f.shape, bool))
    return jax.vmap(lambda s, m: features_of(cfg, kind, s, m))(carry.est, meas)


class ClosedLoopTraining:
    """The simulator as a `TrainingSource` of the closed-loop loss (module docstring).

    Args:
        contexts: the contexts, one model each (no repeats).
        cfg: the TrainConfig (samples, horizon, window_s, log_cap, stop_flights, loss.tau_v).
        lab: whose routes and loop are flown (default the paper's lab).
    """

    label = ""
    no_update_hint = "every window's loss or gradient was not finite: check the lab's loop"
    data = None

    def __init__(self, contexts: list[Context], cfg: TrainConfig, lab: Lab | None = None):
        self.contexts = list(contexts)
        self.cfg = cfg
        self.names = tuple(c.name for c in self.contexts)
        # The estimator as it is deployed (2 iterations, tolerance 1e-6): with the gradient's
        # tight tolerance more steps of a turbulent flight are flagged unconverged and hold the
        # last estimate, a slower estimator than the one the models will fly with. The custom
        # derivative is exact to the solve's own accuracy (the finite-difference test uses
        # this setting).
        self.mhe = MHEConfig.deployed(horizon=cfg.horizon)
        self.wm = WeightMap(horizon=cfg.horizon)
        self.n_samples = cfg.samples
        self.loop = lab_loop(lab, disturbance_aware=True)
        self.frames = max(1, round(cfg.window_s / self.loop.frame_dt))
        self.n_windows = math.ceil(ROUTE_FRAMES / self.frames)
        if cfg.windows is not None:  # a quick trial: the routes' first windows only
            self.n_windows = min(self.n_windows, cfg.windows)
        n = self.n_windows * self.frames
        routes = [route_scenario(c.name, lab=lab, n_frames=n) for c in self.contexts]
        self.scenario = stack_scenarios(routes)
        k = cfg.stop_flights
        self.stop_scenario = stack_scenarios([r for r in routes for _ in range(k)])
        # Held-out flight j of every context, a batch like the training flights' (below).
        self.stop_keys = [sim_keys([stop_seed(c.index, j) for c in self.contexts])
                          for j in range(k)]
        self.last_change = np.zeros(len(self.contexts))

    def flown(self, net):
        """The network as it flies: a fixed theta as the WeightNet of the same output
        (`as_weightnet`), so that both stages share their compiled flights and gradient."""
        return as_weightnet(net, self.cfg.features)

    def estimators(self, nets: list):
        return stack_estimators([NeuroMHE(self.mhe, self.wm, self.flown(n)) for n in nets])

    def run(self, sample: int, nets: list, opt_states: list, active: list[bool]
            ) -> tuple[list, list, np.ndarray]:
        est = self.estimators(nets)
        keys = sim_keys([train_seed(c.index, sample) for c in self.contexts])
        wins = window_starts(self.loop, est, self.scenario, keys, self.frames, self.n_windows)
        kind = getattr(nets[0], "features", "paper")
        sums = np.zeros((len(nets), 3))
        new_nets, new_states = list(nets), list(opt_states)
        for i in range(len(nets)):
            # A stopped model's gradient would be thrown away: skip it (the flight above keeps
            # every model, so that its batch, and its compiled program, stay the same).
            if not active[i]:
                continue
            # One model's windows per call: the compiled gradient has the same batch (one
            # route's windows) however many contexts train together.
            mine = np.flatnonzero(wins.flight == i)
            pick = partial(_take, idx=mine)
            per_window = stack_estimators([NeuroMHE(self.mhe, self.wm, self.flown(nets[i]))]
                                          * mine.size)
            tr, rest = eqx.partition(per_window, _trainable(per_window))
            L, g = window_value_and_grad(tr, rest, self.loop, pick(wins.scenario),
                                         pick(wins.carry), wins.k0[mine], self.cfg.loss.tau_v)
            L, grads = np.asarray(L), g.net
            if isinstance(nets[i], ConstantNet):  # its z is the carrier's last bias
                grads = eqx.tree_at(lambda n: n.z, nets[i], constant_part(grads))
            finite = np.isfinite(L) & np.all(np.stack(
                [np.all(np.isfinite(np.asarray(a)).reshape(a.shape[0], -1), 1)
                 for a in jax.tree.leaves(grads)]), 0)
            sel = np.flatnonzero(finite)
            if sel.size == 0:
                continue
            gi = jax.tree.map(lambda a, sel=sel: jnp.mean(a[sel], 0), grads)
            feats = _start_features(self.mhe, kind, pick(wins.carry))
            new_nets[i], new_states[i], change = _update(
                self.cfg.optimiser, self.wm, nets[i], gi, opt_states[i], feats,
                self.cfg.log_cap)
            self.last_change[i] = float(change)
            gnorm = math.sqrt(sum(float(jnp.sum(a * a)) for a in jax.tree.leaves(gi)))
            sums[i] = (float(np.mean(L[sel])), gnorm, 1.0)
        return new_nets, new_states, sums

    def fly_stop_flights(self, nets: list):
        """The held-out flights (stop_flights per context) with these models: the record,
        context-major (flight j of context i at i * stop_flights + j). They fly as batches of
        one flight per context, through the training flights' own program (`fly_windows`):
        nothing more to compile."""
        est = self.estimators(nets)
        recs = [fly_windows(self.loop, est, self.scenario, keys, self.frames, self.n_windows)
                for keys in self.stop_keys]
        return jax.tree.map(lambda *xs: np.stack(xs, 1).reshape((-1,) + xs[0].shape[1:]),
                            *recs)

    def held_out(self, nets: list) -> np.ndarray:
        """The held-out closed-loop loss of each model (m^2, mean over its flights)."""
        rec = self.fly_stop_flights(nets)
        L = tracking_loss(rec, self.stop_scenario.ref_v, self.cfg.loss.tau_v)
        return L.reshape(len(nets), self.cfg.stop_flights).mean(1)

    def diagnostics(self, nets: list) -> list[dict]:
        """Each model's force-estimate error bands and lag on its held-out flights (the loop's
        one-frame downlink: the estimate of frame k is compared with the force of frame k-1)."""
        rec = self.fly_stop_flights(nets)
        k = self.cfg.stop_flights
        F_est = np.asarray(rec.F_est_w).reshape((len(nets), k) + rec.F_est_w.shape[1:])
        F_true = np.asarray(rec.F_true_w).reshape(F_est.shape)
        L = tracking_loss(rec, self.stop_scenario.ref_v, self.cfg.loss.tau_v).reshape(-1, k)
        out = []
        for i in range(len(nets)):
            d = force_diagnostics(F_est[i], F_true[i], self.loop.frame_dt, delay_frames=1)
            d["tracking_rms_m"] = float(np.sqrt(L[i].mean()))
            d["flights"] = "held-out training routes (early-stop seeds)"
            out.append(d)
        return out

    def meta(self, i: int) -> dict:
        c = self.contexts[i]
        return {"context_index": c.index,
                "training": {"seeds": [train_seed(c.index, s) for s in range(self.n_samples)],
                             "stop_seeds": [stop_seed(c.index, j)
                                            for j in range(self.cfg.stop_flights)],
                             "route_frames": int(self.scenario.ref_p.shape[1]),
                             "window_frames": self.frames, "rate": self.cfg.rate}}


def train_closed_loop(contexts: list[Context], cfg: TrainConfig, *,
                      checkpoint_dir: str | Path | None = None, resume: bool = False,
                      progress: Callable[[str, int, int], None] | None = None,
                      lab: Lab | None = None) -> tuple[list[TrainResult], list[TrainResult]]:
    """Train one model per context with the closed-loop loss, all contexts in one batch.

    Returns (models, fixed starts): with a weight network and start="fixed", the fixed thetas
    trained first (the network's starting points, and the fixed-weight baseline); otherwise an
    empty list. Every model's meta gains "diagnostics" (bands and lag on its held-out flights).
    """
    lab = lab or default_lab()
    ck = Path(checkpoint_dir) if checkpoint_dir else None
    starts: list[TrainResult] = []
    init = None
    wm = WeightMap(horizon=cfg.horizon)
    if cfg.net == "weightnet" and cfg.start == "fixed":
        cfg_f = replace(cfg, net="fixed")
        src_f = ClosedLoopTraining(contexts, cfg_f, lab)
        tell = None if progress is None else (lambda m, d, t: progress(f"fixed theta: {m}", d, t))
        starts = train(src_f, cfg_f, checkpoint_dir=ck / "fixed" if ck else None, resume=resume,
                       progress=tell)
        for r, d in zip(starts, src_f.diagnostics([r.net for r in starts]), strict=True):
            r.meta["diagnostics"] = d
        init = [build_net("weightnet", jax.random.key(cfg.init_seed), wm, theta0=theta_of_net(
            r.net, wm), features=cfg.features) for r in starts]
    source = ClosedLoopTraining(contexts, cfg, lab)
    results = train(source, cfg, checkpoint_dir=(ck / "net" if starts else ck) if ck else None,
                    resume=resume, progress=progress, init_nets=init)
    for r, d in zip(results, source.diagnostics([r.net for r in results]), strict=True):
        r.meta["diagnostics"] = d
    for r, s in zip(results, starts, strict=False):
        r.meta["training"]["start"] = {"kind": "fixed", "theta": theta_of_net(s.net, wm).tolist(),
                                       "curve": s.curve, "converged": s.converged}
    return results, starts
