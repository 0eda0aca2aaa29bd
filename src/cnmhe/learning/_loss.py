"""The NeuroMHE training losses (Eq. 8) and their gradient by the chain rule of Eq. 9.

    L = 1/(N+1) sum_{k=0}^{N} (xhat_k - r_k)^T W (xhat_k - r_k)                       (Eq. 8)
    dL/dvarpi = sum_k dL/dxhat_k  X_k  dtheta/dvarpi,   X_k = dxhat_k/dtheta          (Eq. 9)

State order of the MHE: x = [v_w (0:3), d_f (3:6), omega_b (6:9), d_t (9:12)]. Each kind of loss is
a small frozen object that holds its target rule, its diagonal W and the normalisation:
- `PaperLoss` ("paper"): Eq. 8, the kinematic states (v, omega) of the window against the
  reference (reference velocity; reference body rate taken as zero: the flights fly at constant
  yaw);
- `BlendLoss` ("blend"): the public NeuroMHE code's target, 0.6 reference + 0.4 measurement;
- `SupervisedLoss` ("supervised"): the disturbance states (d_f, d_t) against the true
  disturbance, where a simulator gives it (NeuroMHE's supervised set-up);
- `ForceLoss` ("force"): d_f alone against a reference force: what a flight log gives (a measured
  residual force, or one from IMU acceleration, thrust and mass), with no torque truth.
W = diag(1 / scale^2) with typical scales, so that the terms weigh alike; the paper's sum over the
window is divided by its N + 1 points, so that the loss does not grow with the horizon.

`LossConfig` is the choice a training run records (kind and scales); `LossConfig.as_loss()`
builds the loss object. `chain_rule` is Eq. 9: the one gradient that training runs. X comes from
the MHE's analytic sensitivity (`mhe_step_and_sensitivity`); autodiff is used only for dL/dxhat
and through the weight map and the network (a VJP).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cnmhe._types import Array, Float

LossKind = Literal["closed_loop", "paper", "blend", "supervised", "force"]
LOSS_KINDS: tuple[str, ...] = ("closed_loop", "paper", "blend", "supervised", "force")
# Losses of the estimator's own window (Eq. 8 and its variants), learned online per frame; the
# closed-loop loss is the tracking error of re-flown windows of the loop (cnmhe.sim._windows).
WINDOW_LOSS_KINDS: tuple[str, ...] = ("paper", "blend", "supervised", "force")
KINEMATIC = (0, 1, 2, 6, 7, 8)  # v_w, omega_b
DISTURBANCE = (3, 4, 5, 9, 10, 11)  # d_f, d_t
SHARED_FACTORS = (12, 18)  # gamma_r, gamma_q: shared by the force and torque blocks


def _check_scales(owner: object, *names: str) -> None:
    for name in names:
        v = getattr(owner, name)
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{type(owner).__name__}.{name} = {v!r} must be a positive number")


def blend_target(reference: Float[Array, "n1 6"], measured: Float[Array, "n1 6"],
                 ref_weight: float = 0.6) -> Float[Array, "n1 6"]:
    """NeuroMHE's target: ref_weight * reference + (1 - ref_weight) * measurement ([v, omega])."""
    if not 0.0 <= ref_weight <= 1.0:
        raise ValueError(f"blend_target: ref_weight = {ref_weight!r} must lie in [0, 1]")
    return ref_weight * reference + (1.0 - ref_weight) * measured


@dataclass(frozen=True)
class WindowLoss:
    """Eq. 8 over one window, divided by its N + 1 points (the base of the loss kinds).

    A subclass names the compared states (`states`, 6 indices of x), its diagonal `W` (6,) and
    its target row r_k (6,) from a frame's `FrameInfo`. Loss objects are frozen and compare by
    value, so that they can be static fields of a compiled estimator.
    """

    kind: ClassVar[str]
    states: ClassVar[tuple[int, ...]]

    @property
    def W(self) -> np.ndarray:
        """(6,) diagonal of W over the compared states."""
        raise NotImplementedError

    def target_row(self, info) -> Float[Array, "6"]:
        """(6,) r_k of one frame (what the estimator keeps for the window's target)."""
        raise NotImplementedError

    def target(self, rows: Float[Array, "n1 6"], y: Float[Array, "n1 6"]) -> Float[Array, "n1 6"]:
        """(N+1, 6) r of the window from its target rows and the measurements y = [v, omega]."""
        return rows

    def __call__(self, xhat: Float[Array, "n1 12"], rows: Float[Array, "n1 6"],
                 y: Float[Array, "n1 6"]) -> Float[Array, ""]:
        """L of Eq. 8 for the estimates xhat (N+1, 12), target rows (N+1, 6), measurements y."""
        e = xhat[:, jnp.array(self.states)] - self.target(rows, y)
        return jnp.sum(e * e * jnp.asarray(self.W)) / xhat.shape[0]


@dataclass(frozen=True)
class PaperLoss(WindowLoss):
    """Eq. 8 on (v_w, omega_b) against the reference; scales in m/s and rad/s."""

    kind: ClassVar[str] = "paper"
    states: ClassVar[tuple[int, ...]] = KINEMATIC
    v_scale: float = 0.05
    omega_scale: float = 0.5

    def __post_init__(self):
        _check_scales(self, "v_scale", "omega_scale")

    @property
    def W(self) -> np.ndarray:
        return np.r_[np.full(3, self.v_scale**-2), np.full(3, self.omega_scale**-2)]

    def target_row(self, info) -> Float[Array, "6"]:
        return jnp.concatenate([info.ref_v, jnp.zeros(3)])


@dataclass(frozen=True)
class BlendLoss(PaperLoss):
    """Eq. 8 on (v_w, omega_b) against blend * reference + (1 - blend) * measurement."""

    kind: ClassVar[str] = "blend"
    blend: float = 0.6

    def __post_init__(self):
        super().__post_init__()
        if not 0.0 <= self.blend <= 1.0:
            raise ValueError(f"BlendLoss.blend = {self.blend!r} must lie in [0, 1]")

    def target(self, rows, y):
        return blend_target(rows, y, self.blend)


@dataclass(frozen=True)
class SupervisedLoss(WindowLoss):
    """Eq. 8 on (d_f, d_t) against the true force (N) and torque (N m)."""

    kind: ClassVar[str] = "supervised"
    states: ClassVar[tuple[int, ...]] = DISTURBANCE
    force_scale: float = 0.01
    torque_scale: float = 1e-5

    def __post_init__(self):
        _check_scales(self, "force_scale", "torque_scale")

    @property
    def W(self) -> np.ndarray:
        return np.r_[np.full(3, self.force_scale**-2), np.full(3, self.torque_scale**-2)]

    def target_row(self, info) -> Float[Array, "6"]:
        return jnp.concatenate([info.F_true_w, info.tau_true_b])


@dataclass(frozen=True)
class ForceLoss(WindowLoss):
    """Eq. 8 on d_f against a reference force (N); the torque rows get weight 0 and a zero
    target (a placeholder: logs carry no torque truth)."""

    kind: ClassVar[str] = "force"
    states: ClassVar[tuple[int, ...]] = DISTURBANCE
    force_scale: float = 0.01

    def __post_init__(self):
        _check_scales(self, "force_scale")

    @property
    def W(self) -> np.ndarray:
        return np.r_[np.full(3, self.force_scale**-2), np.zeros(3)]

    def target_row(self, info) -> Float[Array, "6"]:
        return jnp.concatenate([info.F_true_w, jnp.zeros(3)])


@dataclass(frozen=True)
class LossConfig:
    """Which loss a training run uses, and its scales (m/s, rad/s, N, N m; s).

    "closed_loop" (the default) is the tracking error of windows of the closed loop,
    1/T sum |p - r|^2 + tau_v^2 |v - v_ref|^2 (m^2), differentiated through the whole loop
    (cnmhe.sim._windows); the other kinds are the estimator's window losses above.
    """

    kind: LossKind = "closed_loop"
    v_scale: float = 0.05
    omega_scale: float = 0.5
    force_scale: float = 0.01
    torque_scale: float = 1e-5
    blend: float = 0.6
    tau_v: float = 0.1

    def __post_init__(self):
        if self.kind not in LOSS_KINDS:
            raise ValueError(f"LossConfig.kind = {self.kind!r}; allowed: {LOSS_KINDS}")
        _check_scales(self, "v_scale", "omega_scale", "force_scale", "torque_scale", "tau_v")
        if not 0.0 <= self.blend <= 1.0:
            raise ValueError(f"LossConfig.blend = {self.blend!r} must lie in [0, 1]")

    @property
    def closed_loop(self) -> bool:
        return self.kind == "closed_loop"

    def as_loss(self) -> WindowLoss:
        """The window loss object of this kind with these scales (not for "closed_loop": that
        loss is the loop's, computed by the closed-loop training source)."""
        if self.kind == "closed_loop":
            raise ValueError("the closed-loop loss is not a window loss of the estimator: train "
                             "it through the closed-loop source (cnmhe.experiments)")
        if self.kind == "paper":
            return PaperLoss(self.v_scale, self.omega_scale)
        if self.kind == "blend":
            return BlendLoss(self.v_scale, self.omega_scale, self.blend)
        if self.kind == "supervised":
            return SupervisedLoss(self.force_scale, self.torque_scale)
        return ForceLoss(self.force_scale)


class Eq9(NamedTuple):
    """What the chain rule gives for one window: L, dL/dtheta (25,) and dL/dvarpi (a pytree
    like the parameters the VJP was taken of)."""

    L: Float[Array, ""]
    dL_dtheta: Float[Array, "25"]
    grads: object


def chain_rule(loss: WindowLoss, xhat: Float[Array, "n1 12"], rows: Float[Array, "n1 6"],
               y: Float[Array, "n1 6"], X: Float[Array, "n1 12 25"],
               theta_vjp: Callable, decouple: bool = True) -> Eq9:
    """Eq. 9: dL/dvarpi = (dL/dxhat . X) . dtheta/dvarpi for one MHE step.

    The forgetting factors gamma_r, gamma_q (theta[12], theta[18]) are shared by the force and
    torque blocks. With `decouple` (the default) the rotational rows of the loss (omega, d_t)
    do not reach them: only the force chains steer the shared factors, so that a torque term
    (23 times the force term of the supervised loss at the hand-tuned weights) cannot tune the
    force estimate's memory for the torque. The rotational block still learns its own P, R and
    Q. decouple=False is the plain Eq. 9 (the tests compare it with autodiff).

    Args:
        loss: the window loss (Eq. 8).
        xhat: (N+1, 12) the MHE's estimates; rows: (N+1, 6) the window's target rows; y: (N+1, 6)
            its measurements [v_w, omega_b] (the blend target uses them).
        X: (N+1, 12, 25) dxhat/dtheta, the analytic sensitivity of the same step.
        theta_vjp: the VJP of varpi -> theta = weightmap(net(features)) (from `jax.vjp` or
            `eqx.filter_vjp`), taken where the step's theta was computed.
    """
    L, dL_dx = jax.value_and_grad(loss)(xhat, rows, y)
    if decouple:
        X = X.at[:, 6:, jnp.array(SHARED_FACTORS)].set(0.0)
    dL_dtheta = jnp.einsum("ki,kij->j", dL_dx, X)
    (grads,) = theta_vjp(dL_dtheta)
    return Eq9(L, dL_dtheta, grads)
