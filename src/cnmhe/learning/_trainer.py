"""The trainer of NeuroMHE models (the paper's Algorithm 1, inner loop), whatever the data.

An episode runs every "sample" of a `TrainingSource` once, in order: a batched closed-loop flight
per sample in the simulator (`cnmhe.experiments`), one open-loop pass over a flight log per
sample on logs (`cnmhe.logs`). Inside a sample the learning NeuroMHE takes one Adam step per
frame (`LearningNeuroMHE`); the networks and the Adam states carry from sample to sample and from
episode to episode (one optimiser for the whole run). Several models may train together (one per
context): each has its own network, optimiser state, curve and stop.

A model stops when its episode's mean loss changes by less than `tol` relative to the previous
episode (the paper's 1e-3) after at least `min_episodes`, or at `max_episodes`; it keeps the
network of the episode it converged in; a source that batches its models still runs a stopped
one (so that the batch keeps its shape), one that computes them one by one skips it.
An episode without a valid update, or with a non-finite mean loss, stops the run with an error.
After every episode a checkpoint is written atomically (`_checkpoint.py`), so an interrupted run
resumes with `resume=True`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol

import equinox as eqx
import jax
import numpy as np
import optax

from cnmhe.estimation import MHEConfig, WeightMap, check_features
from cnmhe.learning._artifact import save_model
from cnmhe.learning._checkpoint import Progress, latest_checkpoint, load_checkpoint, save_checkpoint
from cnmhe.learning._loss import LossConfig, WindowLoss
from cnmhe.learning._nets import build_net, net_spec, skeleton_from_meta
from cnmhe.learning._online import LearningNeuroMHE
from cnmhe.learning._optim import ClippedAdam

ProgressFn = Callable[[str, int, int], None]


PAPER_LR = 1e-4  # the paper's Adam rate: the window losses' default
# The closed-loop loss's default rates (measured better than 1e-4, which moves a weight by about
# 2e-4 in log per update: 100 updates could not leave the hand-tuned weights; see the README).
CLOSED_LOOP_LR = {"fixed": 0.05, "weightnet": 0.01}
STOP_RULES: tuple[str, ...] = ("held_out", "loss_change")
STARTS: tuple[str, ...] = ("fixed", "hand")


@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters of a training run (the paper's values where it gives them).

    The loss defaults to "closed_loop", as the command line's `--loss` does. Fields left None
    follow the loss: `lr` (PAPER_LR for the window losses, CLOSED_LOOP_LR for the closed loop)
    and `stop` ("held_out": stop at the first rise of the held-out closed-loop loss and keep the
    model before it, for the closed loop; "loss_change": the paper's relative change below
    `tol`, for the window losses). Closed-loop only: `window_s` (the re-flown windows),
    `log_cap` (the largest change of any weight's log per update), `start` ("fixed": a weight
    network starts at a fixed theta trained first with the same loss; "hand": at the hand-tuned
    theta), `stop_flights` (held-out flights per context per episode) and `windows` (train
    and stop on the first `windows` windows of each route only: a quick trial; None: the
    whole route).
    """

    lr: float | None = None
    tol: float = 1e-3  # paper: stop when the mean loss changes by less than 1e-3 (relative)
    max_episodes: int = 20  # the reference code's cap
    min_episodes: int = 2
    samples: int = 5  # paper: five training flights per context
    clip_norm: float = 1.0
    loss: LossConfig = field(default_factory=LossConfig)
    net: str = "weightnet"  # "weightnet" (NeuroMHE) or "fixed" (state-independent theta)
    init_seed: int = 0
    horizon: int = 10
    features: str = "heading_free"  # a weightnet's inputs ("paper": measured [v_w, omega_b])
    stop: str | None = None
    window_s: float = 2.0
    log_cap: float = 0.25
    start: str = "fixed"
    stop_flights: int = 2
    windows: int | None = None

    @property
    def rate(self) -> float:
        """The Adam learning rate in use (`lr`, or the loss's default)."""
        if self.lr is not None:
            return float(self.lr)
        return CLOSED_LOOP_LR[self.net] if self.loss.closed_loop else PAPER_LR

    @property
    def stop_rule(self) -> str:
        if self.stop is not None:
            return self.stop
        return "held_out" if self.loss.closed_loop else "loss_change"

    def __post_init__(self):
        if isinstance(self.max_episodes, int) and self.min_episodes > self.max_episodes >= 1:
            # the floor of the stopping test, not a demand: a cap below it simply wins
            object.__setattr__(self, "min_episodes", self.max_episodes)
        checks = {"lr": self.lr is None or self.lr > 0, "tol": self.tol >= 0,
                  "max_episodes": self.max_episodes >= 1,
                  "min_episodes": 1 <= self.min_episodes <= self.max_episodes,
                  "samples": self.samples >= 1, "clip_norm": self.clip_norm > 0,
                  "horizon": self.horizon >= 1, "window_s": self.window_s > 0,
                  "log_cap": self.log_cap > 0, "stop_flights": self.stop_flights >= 1,
                  "windows": self.windows is None or self.windows >= 1}
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"TrainConfig.{name} = {getattr(self, name)!r} is out of range")
        if self.net not in ("weightnet", "fixed"):
            raise ValueError(f"TrainConfig.net = {self.net!r}; allowed: weightnet, fixed")
        check_features(self.features)
        if self.stop is not None and self.stop not in STOP_RULES:
            raise ValueError(f"TrainConfig.stop = {self.stop!r}; allowed: {', '.join(STOP_RULES)}")
        if self.start not in STARTS:
            raise ValueError(f"TrainConfig.start = {self.start!r}; allowed: {', '.join(STARTS)}")

    @property
    def optimiser(self) -> ClippedAdam:
        """Gradient clipping at clip_norm, then Adam at `rate`."""
        return ClippedAdam(self.rate, self.clip_norm)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["loss"] = asdict(self.loss)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        """The inverse of `as_dict` (a manifest's or a job's recorded configuration)."""
        return cls(**{**d, "loss": LossConfig(**d["loss"])})


@dataclass
class TrainResult:
    """One trained model: its network, curve (one dict per episode: mean_loss, mean_grad_norm,
    updates, wall_s; with the held-out stop also held_out, and kept where it stopped), whether
    it stopped before the cap, the run's wall time (s), its model-file meta and, for a
    closed-loop network started at a trained fixed theta, that fixed model."""

    net: object
    curve: list
    converged: bool
    wall_s: float
    meta: dict
    start: TrainResult | None = None  # a closed-loop network's fixed-theta start


class TrainingSource(Protocol):
    """What differs between the simulator and flight logs, behind one call per sample.

    Attributes:
        names: one per model trained (the contexts); checkpoint files are named by them.
        mhe: the MHE configuration the models learn in (its dt and horizon go into the files).
        n_samples: samples per episode (training flights, or logs).
        label: prefix of the progress messages ("" or "CONTEXT: ").
        no_update_hint: what to check when an episode takes no valid update.
        data: what the run trains on, recorded in checkpoints and compared on resume (or None).
    """

    @property
    def names(self) -> tuple[str, ...]: ...
    @property
    def mhe(self) -> MHEConfig: ...
    @property
    def n_samples(self) -> int: ...
    @property
    def label(self) -> str: ...
    @property
    def no_update_hint(self) -> str: ...
    @property
    def data(self) -> dict | None: ...

    def run(self, sample: int, nets: list, opt_states: list, active: list[bool]
            ) -> tuple[list, list, np.ndarray]:
        """Learn from sample `sample`, starting at `nets` and `opt_states` (one per model).

        `active[i]` is False once model i has stopped: the trainer ignores what the source
        returns for it, so a source whose models cost work one by one skips it (and returns
        its net and state as they came, with zero sums); a batched source may run it anyway.
        Returns the nets and optimiser states after it and sums (n_models, 3): the sum of the
        losses, the sum of the gradient norms and the number of updates taken."""
        ...

    def meta(self, i: int) -> dict:
        """The source's keys of model i's file (top level; "training" merges into its block)."""
        ...


def learner(cfg: TrainConfig, mhe: MHEConfig, loss: WindowLoss, net, opt_state,
            delay: int) -> LearningNeuroMHE:
    """The learning NeuroMHE of `cfg` that starts at `net` and `opt_state`.

    `delay`: frames between the truth the loop sees and the newest packet (1 in the simulated
    loop's downlink, 0 on a log whose reference row k belongs to its packet k)."""
    params, static = eqx.partition(net, eqx.is_array)
    return LearningNeuroMHE(mhe, WeightMap(horizon=cfg.horizon), params, static, opt_state,
                            cfg.optimiser, loss, delay=delay)


def model_meta(cfg: TrainConfig, mhe: MHEConfig, name: str, curve: list, converged: bool,
               wall: float | None = None, extra: dict | None = None) -> dict:
    """A trained model's metadata (see learning/_artifact.py): the network, the MHE it learned
    in (horizon and dt of `mhe`), the training configuration and curve, the library versions,
    and the source's `extra` keys ("training" merges into the training block)."""
    extra = dict(extra or {})
    training = {"config": cfg.as_dict(), "curve": curve, "converged": converged,
                "wall_s": wall, **extra.pop("training", {})}
    return {"kind": "neuromhe" if cfg.net == "weightnet" else "fixed", "context": name,
            "net": net_spec(cfg.net, cfg.features), "weightmap": {"horizon": cfg.horizon},
            "mhe": {"horizon": mhe.horizon, "dt": mhe.dt}, **extra, "training": training,
            "versions": {"jax": jax.__version__, "equinox": eqx.__version__,
                         "optax": optax.__version__}}


def _start(source: TrainingSource, cfg: TrainConfig, ckdir: Path | None, resume: bool,
           init_nets: list | None = None) -> Progress:
    wm = WeightMap(horizon=cfg.horizon)
    nets = list(init_nets) if init_nets is not None else [
        build_net(cfg.net, jax.random.key(cfg.init_seed), wm, source.mhe.dt,
                  features=cfg.features) for _ in source.names]
    opt_states = [cfg.optimiser.init(eqx.filter(n, eqx.is_array)) for n in nets]
    if resume and ckdir is not None and latest_checkpoint(ckdir) is not None:
        skeleton = lambda m: skeleton_from_meta(m, wm, source.mhe.dt)
        return load_checkpoint(ckdir, source.names, cfg.as_dict(), skeleton, opt_states,
                               source.data)
    return Progress(0, nets, opt_states, [[] for _ in nets], [None] * len(nets))


def _held_out_before(curve: list, before) -> float:
    """The held-out loss the newest episode is compared with: the previous episode's, or the
    one measured before the first episode."""
    if len(curve) >= 2:
        return curve[-2]["held_out"]
    return float(before) if before is not None else curve[0]["held_out_before"]


def train(source: TrainingSource, cfg: TrainConfig, *, checkpoint_dir: str | Path | None = None,
          resume: bool = False, progress: ProgressFn | None = None,
          init_nets: list | None = None) -> list[TrainResult]:
    """Train one model per `source.names` until each stops or the episode cap.

    Stop rules (`cfg.stop_rule`): "loss_change" stops a model when its episode's mean loss
    changed by less than `tol` (relative) after `min_episodes`; "held_out" (the source must
    have `held_out(nets) -> (n_models,)`) measures the held-out loss before the first episode
    and after every episode, and stops a model at the first rise, keeping the network of the
    episode before it (the start, if the first episode already made it worse).

    Args:
        source: the data (see `TrainingSource`). cfg: the TrainConfig.
        checkpoint_dir: folder of the per-episode checkpoints; `resume=True` continues from its
            newest one (the episode cap alone may differ).
        progress: called as progress(message, done, total) after each sample.
        init_nets: the networks to start from (one per name; default: built from cfg).
    Returns:
        one TrainResult per name, in order.
    """
    if source.mhe.horizon != cfg.horizon:
        raise ValueError(f"the source's MHE has horizon {source.mhe.horizon}, the TrainConfig "
                         f"{cfg.horizon}")
    names = list(source.names)
    ckdir = Path(checkpoint_dir) if checkpoint_dir else None
    t_start = time.perf_counter()
    st = _start(source, cfg, ckdir, resume, init_nets)
    nets, opt_states, curves, done = list(st.nets), list(st.opt_states), st.curves, list(st.done)
    held_out = cfg.stop_rule == "held_out"
    if held_out and not hasattr(source, "held_out"):
        raise ValueError(f"stop = 'held_out' needs a source with held-out flights; "
                         f"{type(source).__name__} has none: use stop = 'loss_change'")
    before = (np.asarray(source.held_out(nets), float)  # type: ignore[attr-defined]
              if held_out and st.episodes == 0 else None)
    meta_of = lambda i, net, converged, wall=None: model_meta(
        cfg, source.mhe, names[i], curves[i], converged, wall, source.meta(i))
    total = cfg.max_episodes * source.n_samples
    for episode in range(st.episodes, cfg.max_episodes):
        if all(d is not None for d in done):
            break
        t0 = time.perf_counter()
        prev_nets = list(nets)
        sums = np.zeros((len(names), 3))  # loss, grad norm, updates
        for s in range(source.n_samples):
            nets, opt_states, got = source.run(s, nets, opt_states,
                                               [d is None for d in done])
            sums += got
            if progress is not None:
                progress(f"{source.label}episode {episode + 1}",
                         episode * source.n_samples + s + 1, total)
        ho = (np.asarray(source.held_out(nets), float)  # type: ignore[attr-defined]
              if held_out else None)
        wall = time.perf_counter() - t0
        for i, name in enumerate(names):
            if done[i] is not None:
                continue
            n = int(sums[i, 2])
            mean = sums[i, 0] / max(n, 1)
            if n == 0 or not np.isfinite(mean):
                raise RuntimeError(f"training {name}: episode {episode + 1} produced no valid "
                                   f"update (mean loss {mean}); {source.no_update_hint}")
            curves[i].append({"episode": episode + 1, "mean_loss": float(mean),
                              "mean_grad_norm": float(sums[i, 1] / n), "updates": n,
                              "wall_s": wall})
            if ho is not None:
                if not curves[i][:-1] and before is not None:
                    curves[i][-1]["held_out_before"] = float(before[i])
                curves[i][-1]["held_out"] = float(ho[i])
                if not np.isfinite(ho[i]) or ho[i] > _held_out_before(curves[i], None):
                    done[i] = prev_nets[i]
                    curves[i][-1]["kept"] = episode  # the network after this many episodes
            elif len(curves[i]) >= max(2, cfg.min_episodes):
                prev = curves[i][-2]["mean_loss"]
                if abs(mean - prev) <= cfg.tol * abs(prev):
                    done[i] = nets[i]
        st = Progress(episode + 1, nets, opt_states, curves, done)
        if ckdir is not None:
            save_checkpoint(ckdir, names, cfg.as_dict(), st, meta_of, source.data)
    wall = time.perf_counter() - t_start
    out = []
    for i in range(len(names)):
        converged = done[i] is not None
        net = done[i] if converged else nets[i]
        out.append(TrainResult(net, curves[i], converged, wall, meta_of(i, net, converged, wall)))
    return out


def save_trained(path: str | Path, result: TrainResult) -> Path:
    """Write the trained model file (see learning/_artifact.py)."""
    return save_model(path, result.net, result.meta)

