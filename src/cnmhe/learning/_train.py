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
from cnmhe.learning._artifact import load_model, save_model
from cnmhe.learning._losses import LossConfig
from cnmhe.learning._nets import build_net, net_spec
from cnmhe.learning._online import LearningNeuroMHE
from cnmhe.sim import LoopConfig, sim_key, simulate, training_scenario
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


def optimiser(cfg: TrainConfig) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(cfg.clip_norm), optax.adam(cfg.lr))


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
                            delay=loop.downlink.latency_frames)


def train_context(context: str, cfg: TrainConfig | None = None, *,
                  checkpoint: str | Path | None = None, resume: bool = False,
                  progress: Callable[[str, int, int], None] | None = None) -> TrainResult:
    """Train a NeuroMHE (or fixed-weight) model on one context's training flights.

    Args:
        context: a context name (see `cnmhe contexts`).
        cfg: TrainConfig.
        checkpoint: file for the per-episode checkpoint (a model file plus optimiser state).
        resume: continue from the checkpoint if it exists.
        progress: called as progress(message, done, total) after each flight.
    """
    cfg = cfg or TrainConfig()
    ctx = context_by_name(context)
    mhe_cfg = MHEConfig(horizon=cfg.horizon)
    wm = WeightMap(horizon=cfg.horizon)
    loop = LoopConfig.default(disturbance_aware=True)
    net = build_net(cfg.net, jax.random.key(cfg.init_seed), wm, mhe_cfg.dt)
    opt = optimiser(cfg)
    opt_state = opt.init(eqx.filter(net, eqx.is_array))
    curve: list = []
    t_start = time.perf_counter()
    ckpt = Path(checkpoint) if checkpoint else None
    if resume and ckpt is not None and ckpt.exists():
        net, meta = load_model(ckpt, lambda m: build_net(m["net"]["kind"], jax.random.key(0), wm,
                                                         mhe_cfg.dt))
        opt_state = _load_opt_state(ckpt.with_suffix(".opt.eqx"), opt_state)
        curve = meta["training"]["curve"]
    scenarios = [training_scenario(ctx.name, n_frames=TRAIN_FRAMES) for _ in range(cfg.samples)]
    converged = False
    total = cfg.max_episodes * cfg.samples
    for episode in range(len(curve), cfg.max_episodes):
        t0 = time.perf_counter()
        loss_sum = grad_sum = 0.0
        n = 0
        for s, sc in enumerate(scenarios):
            est = _learner(cfg, mhe_cfg, wm, net, opt_state, loop)
            _, carry = simulate(loop, est, sc, sim_key(train_seed(ctx.index, s)),
                                chunk_frames=CHUNK, return_carry=True)
            st = carry.est
            net = eqx.combine(st.params, est.static_net)
            opt_state = st.opt_state
            loss_sum += float(st.loss_sum)
            grad_sum += float(st.grad_norm_sum)
            n += int(st.n_updates)
            if progress is not None:
                progress(f"{ctx.name} episode {episode + 1}", episode * cfg.samples + s + 1, total)
        mean = loss_sum / max(n, 1)
        curve.append({"episode": episode + 1, "mean_loss": mean,
                      "mean_grad_norm": grad_sum / max(n, 1), "updates": n,
                      "wall_s": time.perf_counter() - t0})
        if not np.isfinite(mean) or n == 0:
            raise RuntimeError(f"training {ctx.name}: episode {episode + 1} produced no valid "
                               f"update (mean loss {mean}); check the loss and the MHE status")
        if ckpt is not None:
            _save(ckpt, net, cfg, ctx, curve, False, opt_state)
        if len(curve) >= max(2, cfg.min_episodes):
            prev = curve[-2]["mean_loss"]
            if abs(mean - prev) <= cfg.tol * abs(prev):
                converged = True
                break
    wall = time.perf_counter() - t_start
    meta = _meta(net, cfg, ctx, curve, converged, wall)
    return TrainResult(net, curve, converged, wall, meta)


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


def _save(path: Path, net, cfg, ctx, curve, converged, opt_state):
    save_model(path, net, _meta(net, cfg, ctx, curve, converged))
    tmp = path.with_suffix(".opt.tmp")
    eqx.tree_serialise_leaves(tmp, opt_state)
    tmp.replace(path.with_suffix(".opt.eqx"))


def _load_opt_state(path: Path, like):
    if not path.exists():
        raise ValueError(f"checkpoint optimiser state {path} is missing; start without --resume")
    return eqx.tree_deserialise_leaves(path, like)


def save_trained(path: str | Path, result: TrainResult) -> Path:
    """Write the trained model file (see learning/_artifact.py)."""
    return save_model(path, result.net, result.meta)


def curve_json(result: TrainResult) -> str:
    return json.dumps(result.curve, indent=1)
