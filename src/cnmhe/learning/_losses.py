"""Which training loss a run uses, and its targets (the maths is in `_loss.py`).

State order of the MHE: x = [v_w (0:3), d_f (3:6), omega_b (6:9), d_t (9:12)].
- "paper": Eq. 8, the kinematic states (v, omega) of the whole window against the reference
  (reference velocity; reference body rate taken as zero: the flights here fly at constant yaw);
- "blend": the public NeuroMHE code's target, 0.6 reference + 0.4 measurement, same states;
- "supervised": the disturbance states (d_f, d_t) against the true disturbance, where a
  simulator gives it (NeuroMHE's supervised set-up);
- "force": the force states d_f alone against a reference force: what a flight log gives (a
  measured residual force, or one from IMU acceleration, thrust and mass), with no torque truth.
W = diag(1 / scale^2) with typical scales, so that the terms weigh alike; the window's loss is
divided by its N + 1 points so that it does not grow with the horizon.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import jax.numpy as jnp
import numpy as np

from cnmhe.learning._loss import blend_target
from cnmhe.learning._loss import window_loss as _eq8

LossKind = Literal["paper", "blend", "supervised", "force"]
LOSS_KINDS = ("paper", "blend", "supervised", "force")


@dataclass(frozen=True)
class LossConfig:
    """Which loss, and the scales of W (m/s, rad/s, N, N m)."""

    kind: LossKind = "paper"
    v_scale: float = 0.05
    omega_scale: float = 0.5
    force_scale: float = 0.01
    torque_scale: float = 1e-5
    blend: float = 0.6

    def __post_init__(self):
        if self.kind not in LOSS_KINDS:
            raise ValueError(f"LossConfig.kind = {self.kind!r}; allowed: {LOSS_KINDS}")
        for f in ("v_scale", "omega_scale", "force_scale", "torque_scale"):
            v = getattr(self, f)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"LossConfig.{f} = {v!r} must be a positive number")
        if not 0.0 <= self.blend <= 1.0:
            raise ValueError(f"LossConfig.blend = {self.blend!r} must lie in [0, 1]")

    @property
    def states(self) -> str:
        return "disturbance" if self.kind in ("supervised", "force") else "kinematic"

    @property
    def W(self) -> np.ndarray:
        """(6,) diagonal of W over the compared states."""
        if self.kind == "supervised":
            return np.r_[np.full(3, self.force_scale**-2), np.full(3, self.torque_scale**-2)]
        if self.kind == "force":  # the torque rows get weight 0 (their target is a placeholder)
            return np.r_[np.full(3, self.force_scale**-2), np.zeros(3)]
        return np.r_[np.full(3, self.v_scale**-2), np.full(3, self.omega_scale**-2)]

    def target_row(self, info) -> jnp.ndarray:
        """(6,) target of one frame from a FrameInfo."""
        if self.kind == "supervised":
            return jnp.concatenate([info.F_true_w, info.tau_true_b])
        if self.kind == "force":
            return jnp.concatenate([info.F_true_w, jnp.zeros(3)])
        return jnp.concatenate([info.ref_v, jnp.zeros(3)])


def window_loss(xhat, target, y, cfg: LossConfig):
    """Eq. 8 over a window: xhat (N+1, 12), target rows (N+1, 6), measurements y (N+1, 6)."""
    if cfg.kind == "blend":
        target = blend_target(target, y, cfg.blend)
    return _eq8(xhat, target, jnp.asarray(cfg.W), cfg.states) / xhat.shape[0]
