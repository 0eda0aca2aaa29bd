"""Training a context's NeuroMHE from flight logs (NeuroMHE's supervised set-up on logged data).

A log gives the packets the estimator sees and a reference force (a measured residual force, or
one derived from IMU acceleration, thrust and mass), but no torque truth and no closed loop:
`LogTraining` is the logs' source of the one trainer (`cnmhe.learning.train`): a sample is one
open-loop pass of the learning NeuroMHE (one Adam step per packet with the analytic MHE gradient)
over the context's training logs side by side (by default; `_batch.py`), or over one log (batch
1), with the force loss (d_f against the reference force; torque rows weighted 0). An episode
is one pass over the context's training logs; the episode loop, the stop, checkpoints and the
model file are the trainer's, as in simulated training.

On logs "supervised" means the force against the log's reference force, since logs carry no
torque truth: the CLI's default loss and "force" train alike. "paper" and "blend" compare with
a reference trajectory, which logs do not carry in this schema, and are refused.

Every log is padded to a multiple of TRAIN_CHUNK frames with lost packets (no update is taken
on them) and flown as scans of TRAIN_CHUNK frames carrying the learner's state (`fly_chunked`):
one compiled program serves logs of every length, and little time goes to padding.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

from cnmhe.dynamics import VehicleParams
from cnmhe.estimation import MHEConfig, WeightMap
from cnmhe.learning import (
    ForceLoss,
    LearningNeuroMHE,
    LossConfig,
    TrainConfig,
    TrainResult,
    build_net,
    learner,
    train,
)
from cnmhe.logs._batch import fly_batch, stack_flights, strong
from cnmhe.logs._replay import (
    ESTIMATOR_RATE_HZ,
    PreparedLog,
    _as_jax,
    _first_packet,
    pad_packets,
    padded_length,
)
from cnmhe.logs._start import hand_start, tuned_start

TRAIN_CHUNK = 100  # frames (2 s): a log is flown every episode, so padding costs every time
# All of a context's training logs side by side, staggered (`_batch.py`). On 20 held-out 60 s
# logs the model of 18 logs flown so (20 episodes, 1 min 53 s) had 2.67 / 6.17 mN on
# headwind_low / updraft_high, the model of one log after another (7 min 28 s) 3.62 / 10.5
# (docs/flight_logs.md); 1 flies them one after another.
DEFAULT_LOG_BATCH: int | None = None


def log_loss(loss: LossConfig) -> ForceLoss:
    """The window loss of training on logs: the force loss, for "force" and for "supervised"
    (its documented alias on logs: the force against the log's reference force, since logs carry
    no torque truth). A kinematic loss ("paper", "blend") needs the reference trajectory, which
    logs do not carry in this schema: it is refused with the fix."""
    if loss.kind == "closed_loop":
        raise ValueError("loss = 'closed_loop': a flight log cannot close a loop (its flights "
                         "are over); training from logs uses the force loss: use --loss force")
    if loss.kind in ("paper", "blend"):
        raise ValueError(f"loss = {loss.kind!r}: training from logs compares the force "
                         "estimate with the log's reference force; use --loss force (or "
                         "supervised, which means the same on logs)")
    return ForceLoss(loss.force_scale)


def log_train_config(cfg: TrainConfig) -> TrainConfig:
    """`cfg` once checked for training on logs (`log_loss`); returned as given, so the model
    file records the loss the user chose (and, beside it, the force loss that was trained)."""
    log_loss(cfg.loss)
    return cfg


def _fly_from(est: LearningNeuroMHE, st, meas, info):
    def body(st, packet):
        st, _, _ = est.update(st, *packet)
        return st, None

    st, _ = jax.lax.scan(body, st, (meas, info))
    return st


def _fly(est: LearningNeuroMHE, meas, info):
    """One open-loop learning pass over a whole log (one scan)."""
    return _fly_from(est, est.init(_first_packet(meas)), meas, info)


_fly_jit = eqx.filter_jit(_fly)
_fly_chunk_jit = eqx.filter_jit(_fly_from)
_init_jit = eqx.filter_jit(lambda est, meas: est.init(_first_packet(meas)))


def fly_chunked(est: LearningNeuroMHE, meas, info, chunk: int = TRAIN_CHUNK):
    """`_fly` as a sequence of scans of `chunk` frames carrying the learner's state: the same
    steps in the same order (the same result), but one compiled program for logs of every
    length (`training_flights` pads them to a multiple of `chunk`), so a folder of logs of
    many lengths compiles once instead of once per length."""
    T = len(meas.valid)
    if T % chunk:
        raise ValueError(f"fly_chunked: {T} frames is not a multiple of chunk = {chunk}")
    st = strong(_init_jit(est, meas))  # a weak start would make the second chunk compile again
    for a in range(0, T, chunk):
        cut = lambda x, a=a: x[a:a + chunk]
        st = _fly_chunk_jit(est, st, jax.tree.map(cut, meas), jax.tree.map(cut, info))
    return st


def log_digest(prep: PreparedLog) -> str:
    """SHA-256 over the resampled packets a model was trained on (recorded in the model file)."""
    h = hashlib.sha256()
    for a in (prep.info.t, prep.meas.v_w, prep.meas.omega_b, prep.meas.f, prep.info.F_true_w):
        h.update(np.ascontiguousarray(np.asarray(a, float)).tobytes())
    return h.hexdigest()


@dataclass(frozen=True)
class LogFlight:
    """One log ready for training: its name and packets padded to the common length."""

    name: str
    meas: object
    info: object
    n_frames: int
    digest: str


def training_flights(preps: Sequence[PreparedLog], names: Sequence[str],
                     chunk: int = TRAIN_CHUNK) -> list[LogFlight]:
    """Pad every log to a multiple of `chunk` (lost packets after the data) and check that it
    has a usable reference force."""
    out = []
    for prep, name in zip(preps, names, strict=True):
        F = np.asarray(prep.info.F_true_w)
        if not np.any(np.all(np.isfinite(F), -1)):
            raise ValueError(f"log {name}: no reference force (F_res_*, IMU accelerations or a "
                             "velocity to differentiate); training needs one. Fix: add F_res_x.."
                             "F_res_z or acc_x..acc_z to the log")
        L = padded_length([len(prep)], chunk)
        meas, info = pad_packets(prep.meas, prep.info, L)
        out.append(LogFlight(name, _as_jax(meas), _as_jax(info), len(prep), log_digest(prep)))
    return out


class LogTraining:
    """Flight logs as a `TrainingSource`: sample j is one open-loop pass over training log j.

    Args:
        flights: the context's training logs (`training_flights`).
        context: the context label (the one model's name).
        cfg: the TrainConfig (its loss through `log_loss`). vehicle: the logs' vehicle.
        start: where the networks start (`hand_start`, `tuned_start`), recorded in the model
            file under training.start.
        batch: logs flown side by side per sample (`_batch.py`: one Adam step per packet on
            the mean gradient of the batch's logs, the logs staggered); None (default,
            DEFAULT_LOG_BATCH): all of them, one sample per episode; 1: one log after another,
            one sample per log (docs/flight_logs.md has the measurements).
    """

    no_update_hint = ("check that the logs' reference force is finite where their packets are "
                      "valid")

    def __init__(self, flights: Sequence[LogFlight], context: str, cfg: TrainConfig,
                 vehicle: VehicleParams, start: dict | None = None,
                 batch: int | None = DEFAULT_LOG_BATCH):
        self.flights = list(flights)
        self.start = start
        if not self.flights:
            raise ValueError(f"context {context!r}: no training logs")
        if batch is not None and batch < 1:
            raise ValueError(f"batch = {batch!r}: give a number of logs >= 1, or None for all "
                             "of a context's training logs at once")
        self.cfg, self.vehicle = cfg, vehicle
        self.loss = log_loss(cfg.loss)
        self.names = (context,)
        self.label = f"{context}: "
        self.batch = len(self.flights) if batch is None else min(batch, len(self.flights))
        # batch 1: one log after another (fly_chunked); more: side by side (fly_batch)
        self.groups = ([] if self.batch == 1 else
                       [stack_flights(self.flights[a:a + self.batch], TRAIN_CHUNK)
                        for a in range(0, len(self.flights), self.batch)])
        self.n_samples = len(self.flights) if self.batch == 1 else len(self.groups)
        self.mhe = MHEConfig(horizon=cfg.horizon, dt=1.0 / ESTIMATOR_RATE_HZ, vehicle=vehicle)
        self.data = {"logs": [f.digest for f in self.flights]}

    def run(self, sample: int, nets: list, opt_states: list, active: list[bool]
            ) -> tuple[list, list, np.ndarray]:
        # One model, which the trainer only runs while it is active. delay 0: a log's
        # reference force at row k belongs to the packet of row k.
        est = learner(self.cfg, self.mhe, self.loss, nets[0], opt_states[0], delay=0)
        if self.batch == 1:
            fl = self.flights[sample]
            st = fly_chunked(est, fl.meas, fl.info)
        else:
            st = fly_batch(est, self.groups[sample])
        sums = np.array([[float(st.loss_sum), float(st.grad_norm_sum), int(st.n_updates)]])
        return [eqx.combine(st.params, est.static_net)], [st.opt_state], sums

    def meta(self, i: int) -> dict:
        start = {} if self.start is None else {"start": self.start}
        return {"context_index": -1,
                "vehicle": {"mass": float(self.vehicle.mass),
                            "inertia": np.asarray(self.vehicle.inertia).tolist()},
                "training": {"source": "logs", "loss": self.loss.kind, **start,
                             "batch": self.batch,
                             "logs": [{"name": f.name, "frames": f.n_frames, "sha256": f.digest}
                                      for f in self.flights]}}


def train_from_logs(flights: Sequence[LogFlight], context: str, cfg: TrainConfig | None = None,
                    *, vehicle: VehicleParams, checkpoint_dir: str | Path | None = None,
                    resume: bool = False,
                    progress: Callable[[str, int, int], None] | None = None,
                    init: str | Path | None = None, batch: int | None = DEFAULT_LOG_BATCH
                    ) -> TrainResult:
    """Train one model on the logs of one context.

    Args:
        flights: the context's training logs (`training_flights`), flown in this order every
            episode.
        context: the context label (recorded in the model file).
        cfg: TrainConfig (default `default_log_config()`); its loss must be "force" or
            "supervised" (the same on logs, `log_loss`); `samples` is unused (every training log
            is flown once per episode).
        vehicle: the logs' vehicle (mass and inertia of the MHE's model).
        checkpoint_dir, resume: per-episode checkpoints, as in `cnmhe.learning.train` (a
            checkpoint of other logs is refused).
        progress: called as progress(message, done, total) after each log.
        init: a fixed model file (`cnmhe tune`) whose theta the network (or the fixed theta)
            starts at, instead of the hand-tuned one (`tuned_start` checks it: kind, horizon,
            vehicle). Either start is recorded in the model file under training.start.
        batch: logs flown side by side (`LogTraining`; default None: all; 1: one after
            another).
    Returns:
        TrainResult (net, curve with mean_loss / mean_grad_norm / updates per episode,
        converged, wall_s, meta for the model file).
    """
    cfg = cfg or default_log_config()
    net, start = start_network(cfg, vehicle, init)
    source = LogTraining(flights, context, cfg, vehicle, start, batch)
    (result,) = train(source, cfg, checkpoint_dir=checkpoint_dir, resume=resume,
                      progress=progress, init_nets=[net])
    return result


def start_network(cfg: TrainConfig, vehicle: VehicleParams, init: str | Path | None = None
                  ) -> tuple[object, dict]:
    """(network, start record) a log training starts from: `cfg.net` built at the hand-tuned
    theta, or at the theta of the fixed model file `init` (`tuned_start`, which checks it).
    A weight network's last layer then has the start's raw theta as its bias and small random
    weights (`WeightNet`), a fixed net outputs the start exactly."""
    dt = 1.0 / ESTIMATOR_RATE_HZ
    theta, start = (hand_start(dt) if init is None
                    else tuned_start(init, vehicle, cfg.horizon, dt))
    net = build_net(cfg.net, jax.random.key(cfg.init_seed), WeightMap(horizon=cfg.horizon), dt,
                    theta0=theta, features=cfg.features)
    return net, start


def default_log_config(episodes: int = 20, net: str = "weightnet", lr: float = 1e-4
                       ) -> TrainConfig:
    """The training configuration `cnmhe train --logs` uses by default (the paper's Adam rate;
    on the example logs 1e-3 made the episode loss jump up and down, 1e-4 lowers it steadily)."""
    # The paper's six inputs: the log results were measured with them. The heading-free set of
    # the simulator's closed-loop training (`train --logs --features heading_free`) was not
    # better: 2.79 / 6.24 mN against 2.67 / 6.17 on 20 held-out logs (docs/flight_logs.md).
    return TrainConfig(max_episodes=episodes, net=net, lr=lr, loss=LossConfig(kind="force"),
                       features="paper")


def check_log_folder(folder: str | Path) -> list[Path]:
    """The log files of a folder (*.parquet, *.csv with a sidecar), sorted; clear errors."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"--logs {folder}: not a folder; give the folder that holds the logs")
    paths = sorted(p for p in folder.iterdir() if p.suffix in (".parquet", ".csv")
                   and not p.name.endswith(".estimates.parquet"))
    if not paths:
        raise ValueError(f"--logs {folder}: no .parquet or .csv flight logs in it")
    return paths
