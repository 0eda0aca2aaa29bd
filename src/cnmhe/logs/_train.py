"""Training a context's NeuroMHE from flight logs (NeuroMHE's supervised set-up on logged data).

A log gives the packets the estimator sees and a reference force (a measured residual force, or
one derived from IMU acceleration, thrust and mass), but no torque truth and no closed loop:
the learning NeuroMHE (`LearningNeuroMHE`, one Adam step per packet with the analytic MHE
gradient) is run open loop over each training log in turn with the "force" loss (d_f against
the reference force; torque rows weighted 0). The network and the Adam state carry from log to
log and from episode to episode, as in simulated training; an episode is one pass over the
context's training logs, and training stops when the episode's mean loss changes by less than
`tol` or after `max_episodes`.

Every log is padded to a multiple of TRAIN_CHUNK frames with lost packets (no update is taken
on them), so logs of similar length share one compiled scan while little time goes to padding.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import equinox as eqx
import jax
import numpy as np
import optax

from cnmhe.dynamics import VehicleParams
from cnmhe.estimation._mhe import MHEConfig
from cnmhe.estimation._weights import WeightMap
from cnmhe.learning._losses import LossConfig
from cnmhe.learning._nets import build_net, net_spec
from cnmhe.learning._online import LearningNeuroMHE
from cnmhe.learning._train import TrainConfig, TrainResult, optimiser
from cnmhe.logs._replay import (
    ESTIMATOR_RATE_HZ,
    PreparedLog,
    _as_jax,
    _first_packet,
    pad_packets,
    padded_length,
)

TRAIN_CHUNK = 100  # frames (2 s): a log is flown every episode, so padding costs every time


def log_train_config(cfg: TrainConfig) -> TrainConfig:
    """`cfg` with the force loss (logs carry no torque truth); the loss scales are kept.

    A kinematic loss ("paper", "blend") needs the reference trajectory, which logs do not carry
    in this schema: it is refused with the fix.
    """
    if cfg.loss.kind in ("paper", "blend"):
        raise ValueError(f"loss = {cfg.loss.kind!r}: training from logs compares the force "
                         "estimate with the log's reference force; use --loss force (or "
                         "supervised, which means the same on logs)")
    return replace(cfg, loss=replace(cfg.loss, kind="force"))


def _fly(learner: LearningNeuroMHE, meas, info):
    def body(st, packet):
        st, _, _ = learner.update(st, *packet)
        return st, None

    st, _ = jax.lax.scan(body, learner.init(_first_packet(meas)), (meas, info))
    return st


_fly_jit = eqx.filter_jit(_fly)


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


def train_from_logs(flights: Sequence[LogFlight], context: str, cfg: TrainConfig | None = None,
                    *, vehicle: VehicleParams,
                    progress: Callable[[str, int, int], None] | None = None) -> TrainResult:
    """Train one model on the logs of one context.

    Args:
        flights: the context's training logs (`training_flights`), flown in this order every
            episode.
        context: the context label (recorded in the model file).
        cfg: TrainConfig; its loss becomes "force" (`log_train_config`); `samples` is unused
            (every training log is flown once per episode).
        vehicle: the logs' vehicle (mass and inertia of the MHE's model).
        progress: called as progress(message, done, total) after each log.
    Returns:
        TrainResult (net, curve with mean_loss / mean_grad_norm / updates per episode,
        converged, wall_s, meta for the model file).
    """
    cfg = log_train_config(cfg or TrainConfig())
    flights = list(flights)
    if not flights:
        raise ValueError(f"context {context!r}: no training logs")
    mhe_cfg = MHEConfig(horizon=cfg.horizon, dt=1.0 / ESTIMATOR_RATE_HZ, vehicle=vehicle)
    wm = WeightMap(horizon=cfg.horizon)
    opt = optimiser(cfg)
    net = build_net(cfg.net, jax.random.key(cfg.init_seed), wm, mhe_cfg.dt)
    params, static = eqx.partition(net, eqx.is_array)
    opt_state = opt.init(params)
    curve, done = [], None
    t_start = time.perf_counter()
    total = cfg.max_episodes * len(flights)
    for episode in range(cfg.max_episodes):
        t0 = time.perf_counter()
        sums = np.zeros(3)
        for j, fl in enumerate(flights):
            # delay 0: a log's reference force at row k belongs to the packet of row k.
            learner = LearningNeuroMHE(mhe_cfg, wm, params, static, opt_state, opt, cfg.loss,
                                       delay=0)
            st = _fly_jit(learner, fl.meas, fl.info)
            params, opt_state = st.params, st.opt_state
            sums += [float(st.loss_sum), float(st.grad_norm_sum), int(st.n_updates)]
            if progress is not None:
                progress(f"{context}: episode {episode + 1}", episode * len(flights) + j + 1,
                         total)
        n = int(sums[2])
        mean = sums[0] / max(n, 1)
        if n == 0 or not np.isfinite(mean):
            raise RuntimeError(f"training {context} from logs: episode {episode + 1} took no "
                               f"valid step (mean loss {mean}); check that the logs' reference "
                               "force is finite where their packets are valid")
        curve.append({"episode": episode + 1, "mean_loss": float(mean),
                      "mean_grad_norm": float(sums[1] / n), "updates": n,
                      "wall_s": time.perf_counter() - t0})
        if len(curve) >= max(2, cfg.min_episodes):
            prev = curve[-2]["mean_loss"]
            if abs(mean - prev) <= cfg.tol * abs(prev):
                done = eqx.combine(params, static)
                break
    net = done if done is not None else eqx.combine(params, static)
    wall = time.perf_counter() - t_start
    meta = log_model_meta(cfg, context, curve, done is not None, wall, flights, vehicle)
    return TrainResult(net, curve, done is not None, wall, meta)


def log_model_meta(cfg: TrainConfig, context: str, curve, converged: bool, wall: float,
                   flights: Sequence[LogFlight], vehicle: VehicleParams) -> dict:
    """The model file's metadata (the same keys as a simulator-trained model, plus the logs)."""
    return {"kind": "neuromhe" if cfg.net == "weightnet" else "fixed",
            "context": context, "context_index": -1,
            "net": net_spec(cfg.net), "weightmap": {"horizon": cfg.horizon},
            "mhe": {"horizon": cfg.horizon, "dt": 1.0 / ESTIMATOR_RATE_HZ},
            "vehicle": {"mass": float(vehicle.mass),
                        "inertia": np.asarray(vehicle.inertia).tolist()},
            "training": {"source": "logs", "config": cfg.as_dict(), "curve": curve,
                         "converged": converged, "wall_s": wall,
                         "logs": [{"name": f.name, "frames": f.n_frames, "sha256": f.digest}
                                  for f in flights]},
            "versions": {"jax": jax.__version__, "equinox": eqx.__version__,
                         "optax": optax.__version__}}


def default_log_config(episodes: int = 20, net: str = "weightnet", lr: float = 1e-4
                       ) -> TrainConfig:
    """The training configuration `cnmhe train --logs` uses by default (the paper's Adam rate;
    on the example logs 1e-3 made the episode loss jump up and down, 1e-4 lowers it steadily)."""
    return TrainConfig(max_episodes=episodes, net=net, lr=lr, loss=LossConfig(kind="force"))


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
