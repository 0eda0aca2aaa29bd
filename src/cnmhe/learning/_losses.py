"""The training losses of a window (the paper's Eq. 8 and two variants).

State order of the MHE: x = [v_w (0:3), d_f (3:6), omega_b (6:9), d_t (9:12)].
- "paper": Eq. 8, the kinematic states (v, omega) of the whole window against the reference
  (reference velocity; reference body rate taken as zero, the flights here fly at constant yaw);
- "blend": the public NeuroMHE code's target, 0.6 reference + 0.4 measurement, same states;
- "supervised": the disturbance states (d_f, d_t) against the true disturbance, where a
  simulator or a log gives it (NeuroMHE's supervised set-up).
Each squared error is divided by a typical scale so that the terms weigh alike:
L = mean over the window of sum_i ((xhat_i - r_i) / scale_i)^2, i.e. W = diag(1 / scale^2).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import jax.numpy as jnp
import numpy as np

LossKind = Literal["paper", "blend", "supervised"]
LOSS_KINDS = ("paper", "blend", "supervised")

_KIN = np.r_[0:3, 6:9]
_DIST = np.r_[3:6, 9:12]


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
    def W(self) -> np.ndarray:
        """(12,) diagonal of W, zero on the states the loss does not use."""
        w = np.zeros(12)
        if self.kind == "supervised":
            w[3:6] = 1 / self.force_scale**2
            w[9:12] = 1 / self.torque_scale**2
        else:
            w[0:3] = 1 / self.v_scale**2
            w[6:9] = 1 / self.omega_scale**2
        return w

    def target_row(self, info) -> jnp.ndarray:
        """(12,) target of one frame from the FrameInfo: [ref_v, F_true, 0, tau_true]."""
        z = jnp.zeros(3)
        return jnp.concatenate([info.ref_v, info.F_true_w, z, info.tau_true_b])


def window_loss(xhat, target, y, cfg: LossConfig):
    """Eq. 8 over a window: xhat (N+1, 12), target rows (N+1, 12), measurements y (N+1, 6)."""
    r = target
    if cfg.kind == "blend":
        meas = jnp.zeros_like(xhat).at[:, _KIN].set(y)
        r = r.at[:, _KIN].set(cfg.blend * r[:, _KIN] + (1 - cfg.blend) * meas[:, _KIN])
    W = jnp.asarray(cfg.W)
    used = W > 0
    e = jnp.where(used, xhat - jnp.where(used, r, 0.0), 0.0)
    return jnp.mean(jnp.sum(W * e * e, axis=-1))
