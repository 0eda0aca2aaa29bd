"""Training contexts' NeuroMHE models in the simulator (the sources of `cnmhe.learning.train`).

The closed-loop loss (the default) is trained by `_cltrain.py`. The window losses (the paper's
Eq. 8, the blend, the supervised force and torque) learn online: a sample of an episode flies
every context's training route (`cnmhe.sim.route_scenario`, the same route as the closed loop's)
once in closed loop, with the disturbance-aware controller fed by the learning NeuroMHE, which
takes an Adam step per frame; the flights of all contexts are one vmapped batch, each with its
own network and optimiser state. An episode is `samples` such flights (the paper's five). The
episode loop, the stop, the checkpoints and the model files are the trainer's.

Seeds: training sample s of context c flies `train_seed(c, s)` (`_seeds.py`: no other flight of
the experiments uses those seeds).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import cast

import equinox as eqx
import jax
import numpy as np

from cnmhe.estimation import MHEConfig
from cnmhe.experiments._cltrain import train_closed_loop
from cnmhe.experiments._labloop import lab_loop
from cnmhe.experiments._seeds import train_seed
from cnmhe.learning import LearnState, TrainConfig, TrainResult, learner, train
from cnmhe.sim import (
    ROUTE_FRAMES,
    route_scenario,
    sim_keys,
    simulate,
    stack_estimators,
    stack_scenarios,
)
from cnmhe.world import Context, Lab, default_lab

TRAIN_FRAMES = 600  # 12 s: the straight training line and its hold (the recognition study)
CHUNK = 300


class SimTraining:
    """The simulator as a `TrainingSource`: sample s is one batched training flight per context.

    Args:
        contexts: the contexts, one model each (no repeats).
        cfg: the TrainConfig (samples, horizon and loss are used here).
        lab: whose training lines are flown (default the paper's lab).
    """

    label = ""
    no_update_hint = "check the loss and the MHE"
    data = None

    def __init__(self, contexts: list[Context], cfg: TrainConfig, lab: Lab | None = None):
        self.contexts = list(contexts)
        self.cfg = cfg
        self.names = tuple(c.name for c in self.contexts)
        self.mhe = MHEConfig(horizon=cfg.horizon)
        self.n_samples = cfg.samples
        self.loop = lab_loop(lab, disturbance_aware=True)
        self.loss = cfg.loss.as_loss()
        self.scenario = stack_scenarios([route_scenario(c.name, n_frames=ROUTE_FRAMES, lab=lab)
                                         for c in self.contexts])

    def run(self, sample: int, nets: list, opt_states: list, active: list[bool]
            ) -> tuple[list, list, np.ndarray]:
        # Every model learns inside one batched flight: a stopped one (`active` False) is flown
        # anyway, so that the compiled flight keeps its batch.
        delay = int(self.loop.downlink.latency_frames)
        est = stack_estimators([learner(self.cfg, self.mhe, self.loss, n, o, delay)
                                for n, o in zip(nets, opt_states, strict=True)])
        keys = sim_keys([train_seed(c.index, sample) for c in self.contexts])
        out = simulate(self.loop, est, self.scenario, keys, batched=True,
                       per_flight_estimator=True, chunk_frames=CHUNK, return_carry=True)
        st = cast(LearnState, out[1].est)  # (records, final carry): the learner's state
        nets, opt_states = [], []
        for i in range(len(self.contexts)):
            take = lambda x, i=i: x[i]
            nets.append(eqx.combine(jax.tree.map(take, st.params), est.static_net))
            opt_states.append(jax.tree.map(take, st.opt_state))
        sums = np.stack([np.asarray(st.loss_sum), np.asarray(st.grad_norm_sum),
                         np.asarray(st.n_updates)], 1)
        return nets, opt_states, sums

    def meta(self, i: int) -> dict:
        c = self.contexts[i]
        return {"context_index": c.index,
                "training": {"seeds": [train_seed(c.index, s) for s in range(self.n_samples)]}}


def train_contexts(contexts: list[str], cfg: TrainConfig | None = None, *,
                   checkpoint_dir: str | Path | None = None, resume: bool = False,
                   progress: Callable[[str, int, int], None] | None = None,
                   lab: Lab | None = None) -> dict[str, TrainResult]:
    """Train one model per context, all contexts at once (one batched flight per sample).

    Every context has its own network and optimiser state. A context whose mean loss has
    converged keeps the network of that episode (later episodes still fly it, so the batch keeps
    its shape, but their result is not used).

    Args:
        contexts: context names (see `cnmhe contexts`).
        cfg: TrainConfig (default `TrainConfig()`).
        checkpoint_dir: folder for per-episode checkpoints (one model file and one optimiser
            state per context, plus progress.json); `resume=True` continues from them.
        progress: called as progress(message, done, total) after each batched flight.
        lab: whose training lines are flown (default the paper's lab).
    Returns:
        context name -> TrainResult.
    """
    cfg = cfg or TrainConfig()
    lab = lab or default_lab()
    ctxs = [lab.context_by_name(c) for c in contexts]
    if len({c.name for c in ctxs}) != len(ctxs):
        raise ValueError(f"train_contexts: contexts repeat in {contexts}")
    if cfg.loss.closed_loop:
        results, starts = train_closed_loop(ctxs, cfg, checkpoint_dir=checkpoint_dir,
                                            resume=resume, progress=progress, lab=lab)
        for r, s in zip(results, starts, strict=False):
            r.start = s
    else:
        results = train(SimTraining(ctxs, cfg, lab), cfg, checkpoint_dir=checkpoint_dir,
                        resume=resume, progress=progress)
    return {c.name: r for c, r in zip(ctxs, results, strict=True)}


def training_summary(r: TrainResult) -> str:
    """One line on how a training run went (episodes, loss, the stop, held-out tracking)."""
    last = r.curve[-1]
    text = f"{len(r.curve)} episodes, final mean loss {last['mean_loss']:.4g}"
    if "held_out" in last:
        kept = next((c["kept"] for c in r.curve if "kept" in c), None)
        first = r.curve[0]["held_out_before"]
        best = min([first] + [c["held_out"] for c in r.curve])
        text += (f", held-out tracking rms {1e3 * first ** 0.5:.1f} -> {1e3 * best ** 0.5:.1f} "
                 "mm")
        text += (f", stopped at the first rise (kept episode {kept})" if kept is not None
                 else ", episode cap reached")
        return text
    return text + (", converged" if r.converged else ", episode cap reached")


def train_context(context: str, cfg: TrainConfig | None = None, **kw) -> TrainResult:
    """Train one context's model (see `train_contexts`)."""
    return train_contexts([context], cfg, **kw)[default_lab().context_by_name(context).name]
