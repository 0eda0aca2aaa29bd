"""Training one context's NeuroMHE model (Algorithm 1, inner loop), with checkpoints.

An episode flies the context's five straight-line training samples one after another, each in
closed loop with the disturbance-aware controller fed by the learning NeuroMHE; the network and
the Adam state carry from flight to flight and from episode to episode (one optimiser for the
whole run). Training stops when the episode's mean loss changes by less than `tol` (relative to
the previous episode; the paper's 1e-3), or after `max_episodes`. After every episode a
checkpoint is written atomically, so an interrupted run resumes with `resume=True`.

Seeds: training sample s of context c uses seed TRAIN_SEED_BASE + 100 c + s; evaluation flights
use seeds from EVAL_SEED_BASE on, so training never sees an evaluation flight.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import equinox as eqx
import jax
import numpy as np
import optax

from cnmhe.estimation._mhe import MHEConfig
from cnmhe.estimation._weights import WeightMap
from cnmhe.io import process_alive
from cnmhe.learning._artifact import load_model, save_model
from cnmhe.learning._losses import LossConfig
from cnmhe.learning._nets import build_net, net_spec
from cnmhe.learning._online import LearningNeuroMHE
from cnmhe.sim import (
    LoopConfig,
    sim_keys,
    simulate,
    stack_estimators,
    stack_scenarios,
    training_scenario,
)
from cnmhe.world import context_by_name

TRAIN_SEED_BASE = 0
EVAL_SEED_BASE = 10_000
TRAIN_FRAMES = 600  # 12 s: the 11 s training line and its hold, a whole number of chunks
CHUNK = 300


@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters of one context's training (paper defaults where it gives them)."""

    lr: float = 1e-4  # paper: Adam, learning rate 1e-4
    tol: float = 1e-3  # paper: stop when the mean loss changes by less than 1e-3 (relative)
    max_episodes: int = 20  # the reference code's cap
    min_episodes: int = 2
    samples: int = 5  # paper: five training flights per context
    clip_norm: float = 1.0
    loss: LossConfig = field(default_factory=LossConfig)
    net: str = "weightnet"  # "weightnet" (NeuroMHE) or "fixed" (state-independent theta)
    init_seed: int = 0
    horizon: int = 10

    def __post_init__(self):
        if isinstance(self.max_episodes, int) and self.min_episodes > self.max_episodes >= 1:
            # the floor of the stopping test, not a demand: a cap below it simply wins
            object.__setattr__(self, "min_episodes", self.max_episodes)
        checks = {"lr": self.lr > 0, "tol": self.tol >= 0, "max_episodes": self.max_episodes >= 1,
                  "min_episodes": 1 <= self.min_episodes <= self.max_episodes,
                  "samples": self.samples >= 1, "clip_norm": self.clip_norm > 0,
                  "horizon": self.horizon >= 1}
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"TrainConfig.{name} = {getattr(self, name)!r} is out of range")
        if self.net not in ("weightnet", "fixed"):
            raise ValueError(f"TrainConfig.net = {self.net!r}; allowed: weightnet, fixed")

    def as_dict(self) -> dict:
        d = asdict(self)
        d["loss"] = asdict(self.loss)
        return d


_OPTIMISERS: dict = {}


def optimiser(cfg: TrainConfig) -> optax.GradientTransformation:
    """Gradient clipping then Adam. One object per (clip, lr): the optimiser is a static part of
    the learning estimator, so a new object would recompile the training flight."""
    key = (cfg.clip_norm, cfg.lr)
    if key not in _OPTIMISERS:
        _OPTIMISERS[key] = optax.chain(optax.clip_by_global_norm(cfg.clip_norm),
                                       optax.adam(cfg.lr))
    return _OPTIMISERS[key]


def train_seed(context_index: int, sample: int) -> int:
    return TRAIN_SEED_BASE + 100 * context_index + sample


@dataclass
class TrainResult:
    net: object
    curve: list  # one dict per episode: mean_loss, mean_grad_norm, updates, wall_s
    converged: bool
    wall_s: float
    meta: dict


def _learner(cfg: TrainConfig, mhe_cfg, wm, net, opt_state, loop: LoopConfig):
    params, static = eqx.partition(net, eqx.is_array)
    return LearningNeuroMHE(mhe_cfg, wm, params, static, opt_state, optimiser(cfg), cfg.loss,
                            delay=int(loop.downlink.latency_frames))


def train_contexts(contexts: list[str], cfg: TrainConfig | None = None, *,
                   checkpoint_dir: str | Path | None = None, resume: bool = False,
                   progress: Callable[[str, int, int], None] | None = None
                   ) -> dict[str, TrainResult]:
    """Train one model per context, all contexts at once (one batched flight per sample).

    Every context has its own network and optimiser state; the flights of an episode's sample s
    (one per context) are flown together as one vmapped batch. A context whose mean loss has
    converged keeps the network of that episode (later episodes still fly it, so the batch keeps
    its shape, but their result is not used).

    Args:
        contexts: context names (see `cnmhe contexts`).
        cfg: TrainConfig.
        checkpoint_dir: folder for per-episode checkpoints (one model file and one optimiser
            state per context, plus progress.json); `resume=True` continues from them.
        progress: called as progress(message, done, total) after each batched flight.
    Returns:
        context name -> TrainResult.
    """
    cfg = cfg or TrainConfig()
    ctxs = [context_by_name(c) for c in contexts]
    if len({c.name for c in ctxs}) != len(ctxs):
        raise ValueError(f"train_contexts: contexts repeat in {contexts}")
    mhe_cfg = MHEConfig(horizon=cfg.horizon)
    wm = WeightMap(horizon=cfg.horizon)
    loop = LoopConfig.default(disturbance_aware=True)
    opt = optimiser(cfg)
    nets = [build_net(cfg.net, jax.random.key(cfg.init_seed), wm, mhe_cfg.dt) for _ in ctxs]
    opt_states = [opt.init(eqx.filter(n, eqx.is_array)) for n in nets]
    curves: list[list] = [[] for _ in ctxs]
    done_net: list = [None] * len(ctxs)
    t_start = time.perf_counter()
    ckdir = Path(checkpoint_dir) if checkpoint_dir else None
    if resume and ckdir is not None and latest_checkpoint(ckdir) is not None:
        nets, opt_states, curves, done_net = _load_checkpoint(ckdir, ctxs, cfg, wm, mhe_cfg,
                                                             opt_states)
    scenarios = [stack_scenarios([training_scenario(c.name, n_frames=TRAIN_FRAMES) for c in ctxs])
                 for _ in range(cfg.samples)]
    total = cfg.max_episodes * cfg.samples
    for episode in range(len(curves[0]), cfg.max_episodes):
        if all(d is not None for d in done_net):
            break
        t0 = time.perf_counter()
        sums = np.zeros((len(ctxs), 3))  # loss, grad norm, updates
        for s in range(cfg.samples):
            est = stack_estimators([_learner(cfg, mhe_cfg, wm, n, o, loop)
                                    for n, o in zip(nets, opt_states, strict=True)])
            keys = sim_keys([train_seed(c.index, s) for c in ctxs])
            _, carry = simulate(loop, est, scenarios[s], keys, batched=True,
                                per_flight_estimator=True, chunk_frames=CHUNK,
                                return_carry=True)
            st = carry.est
            for i in range(len(ctxs)):
                take = lambda x, i=i: x[i]
                nets[i] = eqx.combine(jax.tree.map(take, st.params), est.static_net)
                opt_states[i] = jax.tree.map(take, st.opt_state)
            sums += np.stack([np.asarray(st.loss_sum), np.asarray(st.grad_norm_sum),
                              np.asarray(st.n_updates)], 1)
            if progress is not None:
                progress(f"episode {episode + 1}", episode * cfg.samples + s + 1, total)
        wall = time.perf_counter() - t0
        for i, c in enumerate(ctxs):
            n = int(sums[i, 2])
            mean = sums[i, 0] / max(n, 1)
            if done_net[i] is not None:
                continue
            curves[i].append({"episode": episode + 1, "mean_loss": float(mean),
                              "mean_grad_norm": float(sums[i, 1] / max(n, 1)), "updates": n,
                              "wall_s": wall})
            if n == 0 or not np.isfinite(mean):
                raise RuntimeError(f"training {c.name}: episode {episode + 1} produced no valid "
                                   f"update (mean loss {mean}); check the loss and the MHE")
            if len(curves[i]) >= max(2, cfg.min_episodes):
                prev = curves[i][-2]["mean_loss"]
                if abs(mean - prev) <= cfg.tol * abs(prev):
                    done_net[i] = nets[i]
        if ckdir is not None:
            _save_checkpoint(ckdir, ctxs, cfg, nets, opt_states, curves, done_net)
    wall = time.perf_counter() - t_start
    out = {}
    for i, c in enumerate(ctxs):
        converged = done_net[i] is not None
        net = done_net[i] if converged else nets[i]
        out[c.name] = TrainResult(net, curves[i], converged, wall,
                                  _meta(net, cfg, c, curves[i], converged, wall))
    return out


def train_context(context: str, cfg: TrainConfig | None = None, **kw) -> TrainResult:
    """Train one context's model (see `train_contexts`)."""
    return train_contexts([context], cfg, **kw)[context_by_name(context).name]


CHECKPOINT_PREFIX = "episode-"


def _save_checkpoint(ckdir: Path, ctxs, cfg, nets, opt_states, curves, done_net):
    """Write one episode's checkpoint as a unit: every file into a staging folder, then one
    rename makes it CKDIR/episode-NNNN; older episodes are removed after. A kill at any moment
    leaves either the previous checkpoint or this one, never a network of one episode beside
    the optimiser state of another."""
    ckdir.mkdir(parents=True, exist_ok=True)
    episodes = len(curves[0])
    final = ckdir / f"{CHECKPOINT_PREFIX}{episodes:04d}"
    staging = ckdir / f".staging-{os.getpid()}"
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir()
    try:
        _write_checkpoint_files(staging, ctxs, cfg, nets, opt_states, curves, done_net)
        if final.exists():  # the same episode again (a resumed run that redid it)
            shutil.rmtree(final)
        _publish(staging, final)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    _prune(ckdir, keep=final)


def _write_checkpoint_files(folder: Path, ctxs, cfg, nets, opt_states, curves, done_net):
    for i, c in enumerate(ctxs):
        save_model(folder / f"{c.name}.cnmhe", nets[i],
                   _meta(nets[i], cfg, c, curves[i], done_net[i] is not None))
        if done_net[i] is not None:
            save_model(folder / f"{c.name}.done.cnmhe", done_net[i],
                       _meta(done_net[i], cfg, c, curves[i], True))
        eqx.tree_serialise_leaves(folder / f"{c.name}.opt.eqx", opt_states[i])
    state = {"contexts": [c.name for c in ctxs], "episodes": len(curves[0]),
             "config": cfg.as_dict()}
    # progress.json last: a staging folder without it was cut short
    (folder / "progress.json").write_text(json.dumps(state, indent=1))


def _publish(staging: Path, final: Path) -> None:
    os.replace(staging, final)


def _prune(ckdir: Path, keep: Path) -> None:
    """Remove older episodes and the staging folders that killed runs left behind."""
    for old in ckdir.glob(f"{CHECKPOINT_PREFIX}*"):
        if old != keep and old.is_dir():
            shutil.rmtree(old, ignore_errors=True)
    for staging in ckdir.glob(".staging-*"):
        pid = staging.name.rsplit("-", 1)[-1]
        if pid.isdigit() and not process_alive(int(pid)):
            shutil.rmtree(staging, ignore_errors=True)


def latest_checkpoint(ckdir: Path) -> Path | None:
    """The newest complete checkpoint folder in CKDIR, or None."""
    done = sorted(p for p in Path(ckdir).glob(f"{CHECKPOINT_PREFIX}*")
                  if p.is_dir() and p.name[len(CHECKPOINT_PREFIX):].isdigit())
    return done[-1] if done else None


def _resumable(config: dict) -> dict:
    # The episode cap may change on resume: a run is extended with more episodes.
    return {k: v for k, v in config.items() if k not in ("max_episodes", "min_episodes")}


def _load_checkpoint(ckdir: Path, ctxs, cfg, wm, mhe_cfg, opt_like):
    folder = latest_checkpoint(ckdir)
    damaged = (f"the checkpoint in {ckdir} is damaged ({{}}); delete that folder to start over, "
               "or run without --resume")
    try:
        state = json.loads((folder / "progress.json").read_text())
        saved = [str(c) for c in state["contexts"]]
        saved_cfg = state["config"]
        int(state["episodes"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(damaged.format(f"{folder.name}/progress.json: {exc}")) from exc
    if saved != [c.name for c in ctxs]:
        raise ValueError(f"the checkpoint in {ckdir} is for contexts {saved}, not "
                         f"{[c.name for c in ctxs]}; use another --out or run without --resume")
    if _resumable(saved_cfg) != _resumable(json.loads(json.dumps(cfg.as_dict()))):
        diff = sorted(k for k in set(saved_cfg) | set(cfg.as_dict())
                      if k not in ("max_episodes", "min_episodes")
                      and saved_cfg.get(k) != json.loads(json.dumps(cfg.as_dict())).get(k))
        raise ValueError(f"the checkpoint in {ckdir} was made with other training options "
                         f"({', '.join(diff)} differ); resume with the same options (only "
                         "--episodes may change), or run without --resume")
    skeleton = lambda m: build_net(m["net"]["kind"], jax.random.key(0), wm, mhe_cfg.dt)
    nets, opts, curves, done = [], [], [], []
    try:
        for i, c in enumerate(ctxs):
            net, meta = load_model(folder / f"{c.name}.cnmhe", skeleton)
            nets.append(net)
            curves.append(meta["training"]["curve"])
            opts.append(eqx.tree_deserialise_leaves(folder / f"{c.name}.opt.eqx", opt_like[i]))
            d = folder / f"{c.name}.done.cnmhe"
            done.append(load_model(d, skeleton)[0] if d.exists() else None)
    except (OSError, ValueError, KeyError, RuntimeError) as exc:
        raise ValueError(damaged.format(exc)) from exc
    return nets, opts, curves, done


def _meta(net, cfg: TrainConfig, ctx, curve, converged, wall=None) -> dict:
    return {"kind": "neuromhe" if cfg.net == "weightnet" else "fixed",
            "context": ctx.name, "context_index": ctx.index,
            "net": net_spec(cfg.net), "weightmap": {"horizon": cfg.horizon},
            "mhe": {"horizon": cfg.horizon, "dt": 0.02},
            "training": {"config": cfg.as_dict(), "curve": curve, "converged": converged,
                         "wall_s": wall,
                         "seeds": [train_seed(ctx.index, s) for s in range(cfg.samples)]},
            "versions": {"jax": jax.__version__, "equinox": eqx.__version__,
                         "optax": optax.__version__}}


def save_trained(path: str | Path, result: TrainResult) -> Path:
    """Write the trained model file (see learning/_artifact.py)."""
    return save_model(path, result.net, result.meta)


def curve_json(result: TrainResult) -> str:
    return json.dumps(result.curve, indent=1)
