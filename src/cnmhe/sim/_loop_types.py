"""Configuration, per-flight scenario and log record of the closed loop."""

from __future__ import annotations

import dataclasses
from typing import Literal, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from cnmhe._types import Array, Bool, Float, Int
from cnmhe.control import LeeGains
from cnmhe.dynamics import RotorGeometry, VehicleParams, crazyflie21
from cnmhe.estimation import EKFConfig
from cnmhe.sim._link import LinkConfig
from cnmhe.sim._sensors import CameraSettings, SensorConfig
from cnmhe.world import WindField

# How sensing and commands travel (docs/sensing.md):
# "direct": on-board motion-capture-grade sensors, and an uplink that carries the full
#   reference (p, v, a, jerk, yaw, yaw rate), which the vehicle runs forward by its own
#   derivatives over the frame, plus the estimated F_dist_w and tau_dist_b for its controller;
# "camera": the paper's set-up: an overhead camera (x, y) and the Flow deck (z, velocity) fused
#   on board, position setpoints (x, y, z, yaw) at 50 Hz, held as they are (the firmware's
#   position setpoint has no derivatives), and the force estimate as the acceleration
#   feed-forward of a full-state setpoint, a = -F_hat / m (no torque: a setpoint cannot carry it).
LoopPath = Literal["direct", "camera"]
LOOP_PATHS: tuple[str, ...] = ("direct", "camera")

# The float type of the vehicle's side of the loop (plant, sensors, EKF, Lee control, wind):
# "float64", or "float32" as the Crazyflie's own single-precision FPU computes, which is faster
# in large batches (docs/precision.md has the figures). The off-board estimator, the radio's
# loss draws, the noise draws and the frame clock stay float64 either way.
Precision = Literal["float64", "float32"]
PRECISIONS: tuple[str, ...] = ("float64", "float32")


def cast_floats(tree, dtype):
    """`tree` with every floating array leaf cast to `dtype` (other leaves as they are).

    A tree map rebuilds modules without running their converters, which would cast back."""
    def cast(x):
        if isinstance(x, jax.Array | np.ndarray) and jnp.issubdtype(x.dtype, jnp.floating):
            return jnp.asarray(x, dtype=dtype)
        return x

    return jax.tree.map(cast, tree)


class LoopConfig(eqx.Module):
    """Everything about the closed loop that is the same for every flight of a batch.

    Rates: the plant, sensors, EKF and attitude control run every tick (dt = 2 ms, 500 Hz); the
    off-board side (setpoints, disturbance estimator, context switching) runs once a frame of
    `ticks_per_frame` ticks (50 Hz). The radio link joins the two with latency and loss.

    Attributes:
        params, geom: the vehicle and its rotor geometry (shared by plant and mixer).
        gains: Lee controller gains.
        sensors, ekf: on-board sensor suite and EKF noise levels.
        uplink: off-board -> vehicle (setpoint and disturbance estimate).
        downlink: vehicle -> off-board (EKF state and mean commands of the last frame).
        dt: plant tick, s. ticks_per_frame: ticks per off-board frame.
        disturbance_aware: feed the estimator's F_dist, tau_dist to the controller (on the
            "camera" path only the force, as an acceleration feed-forward).
        path: "direct" or "camera" (see LoopPath above and docs/sensing.md): static structure.
        crash_margin: m outside the flight space at which a flight counts as crashed.
        crash_tilt_deg: tilt beyond which a flight counts as flipped.
        ekf_cov_period: ticks between EKF covariance propagations (5: 100 Hz, as the Crazyflie
            firmware's estimator; the EKF's state itself is propagated every tick).
        precision: "float64" or "float32", the float type of the vehicle's side (see
            PRECISIONS above); `simulate` casts the scenario and the on-board configs to it.
    """

    params: VehicleParams
    geom: RotorGeometry
    gains: LeeGains
    sensors: SensorConfig
    ekf: EKFConfig
    uplink: LinkConfig
    downlink: LinkConfig
    dt: float = eqx.field(static=True, default=0.002)
    ticks_per_frame: int = eqx.field(static=True, default=10)
    disturbance_aware: bool = eqx.field(static=True, default=False)
    crash_margin: float = eqx.field(static=True, default=0.5)
    crash_tilt_deg: float = eqx.field(static=True, default=90.0)
    ekf_cov_period: int = eqx.field(static=True, default=5)
    path: LoopPath = eqx.field(static=True, default="direct")
    precision: Precision = eqx.field(static=True, default="float64")

    def __check_init__(self):
        if self.path not in LOOP_PATHS:
            raise ValueError(f"LoopConfig.path = {self.path!r}; use one of {list(LOOP_PATHS)}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"LoopConfig.precision = {self.precision!r}; use one of "
                             f"{list(PRECISIONS)}")
        if not (np.isfinite(self.dt) and 0 < self.dt <= 0.01):
            raise ValueError(f"LoopConfig.dt = {self.dt} s; use a plant step in (0, 0.01] s")
        if int(self.ticks_per_frame) < 1:
            raise ValueError(f"LoopConfig.ticks_per_frame = {self.ticks_per_frame}; must be >= 1")
        if not 0 < self.crash_tilt_deg <= 180:
            raise ValueError(f"LoopConfig.crash_tilt_deg = {self.crash_tilt_deg}; use (0, 180]")

    @property
    def frame_dt(self) -> float:
        return self.dt * self.ticks_per_frame

    @property
    def dtype(self) -> np.dtype:
        """The float type of the vehicle's side of the loop."""
        return np.dtype(self.precision)

    def with_precision(self, precision: Precision) -> LoopConfig:
        """This configuration with the vehicle's side in `precision`: its vehicle, rotor
        geometry, gains, sensors and EKF cast to that float type. The radio links keep their
        float64 loss probabilities, so a seed loses the same packets in either precision."""
        if precision not in PRECISIONS:
            raise ValueError(f"precision = {precision!r}; use one of {list(PRECISIONS)}")
        cfg = dataclasses.replace(self, precision=precision)
        parts = cast_floats((cfg.params, cfg.geom, cfg.gains, cfg.sensors, cfg.ekf),
                            cfg.dtype)
        return eqx.tree_at(lambda c: (c.params, c.geom, c.gains, c.sensors, c.ekf), cfg, parts)

    @classmethod
    def default(cls, params: VehicleParams | None = None, *, disturbance_aware: bool = False,
                uplink_latency_s: float = 0.02, downlink_latency_s: float = 0.02,
                loss_prob: float = 0.0, sensors: SensorConfig | None = None,
                path: LoopPath = "direct", camera: CameraSettings | None = None,
                ekf: EKFConfig | None = None, precision: Precision = "float64") -> LoopConfig:
        """The Crazyflie set-up: 500 Hz on board, 50 Hz off board, one-frame radio latency.

        Args:
            params: the vehicle (default `crazyflie21()`); the Lee gains are the firmware's
                defaults for its mass (LeeGains.from_params).
            disturbance_aware: the controller uses the estimator's output.
            uplink_latency_s, downlink_latency_s, loss_prob: the radio, each way.
            path: "direct" (default) or "camera", the paper's sensing and setpoints.
            camera: the camera path's sensing figures (default `CameraSettings()`); only with
                path "camera", where it sets the sensors and the EKF's measurement noises.
            sensors, ekf: explicit sensor suite and EKF (override what `camera` would set).
            precision: the vehicle's side in "float64" (default) or "float32".
        """
        if path not in LOOP_PATHS:
            raise ValueError(f"LoopConfig.default: path = {path!r}; use one of "
                             f"{list(LOOP_PATHS)}")
        if camera is not None and path != "camera":
            raise ValueError("LoopConfig.default: camera settings given with path = "
                             f"{path!r}; pass path='camera' to use them")
        params = params or crazyflie21()
        dt = cls.dt
        if path == "camera":
            camera = camera or CameraSettings()
            sensors = sensors or camera.sensor_config(dt)
            ekf = ekf or camera.ekf_config()
        cfg = cls(
            params=params, geom=RotorGeometry.from_params(params),
            gains=LeeGains.from_params(params), sensors=sensors or SensorConfig(),
            ekf=ekf or EKFConfig(), uplink=LinkConfig.from_seconds(uplink_latency_s, loss_prob),
            downlink=LinkConfig.from_seconds(downlink_latency_s, loss_prob),
            disturbance_aware=disturbance_aware, path=path,
        )
        return cfg if precision == "float64" else cfg.with_precision(precision)


# The latency, each way, up to which the loop flies as designed. The learned estimators are
# trained with one frame (20 ms) each way, the Crazyflie radio's usual figure. At 0.1 s each way
# (five frames) the round trip, 0.2 s, is the MHE's whole 10-frame horizon, so the estimate the
# vehicle applies describes wind older than anything in the estimator's window; it is also a
# 30 degree phase lag at the position loop's natural frequency sqrt(7) rad/s; and the vehicle
# follows setpoints 0.1 s old while its APE is measured against the current one. Beyond it a
# flight is flagged, not refused: it still flies, but it measures the link, not the estimator.
DESIGN_LATENCY_S = 0.1


def latency_warning(cfg: LoopConfig) -> str | None:
    """A warning when either link's latency is beyond DESIGN_LATENCY_S (None otherwise).

    Args:
        cfg: the loop configuration (concrete latencies, outside compiled code).
    """
    lat = {name: int(getattr(cfg, name).latency_frames) * cfg.frame_dt
           for name in ("uplink", "downlink")}
    over = {k: v for k, v in lat.items() if v > DESIGN_LATENCY_S + 1e-12}
    if not over:
        return None
    said = ", ".join(f"{k} {v:.2f} s" for k, v in over.items())
    return (f"radio latency {said} is beyond the {DESIGN_LATENCY_S:.1f} s each way the "
            "estimators and the controller were designed for (trained with "
            f"{cfg.frame_dt:.2f} s): the tracking error of this flight measures the link, not "
            "the estimator")


class Scenario(NamedTuple):
    """What differs between the flights of a batch (every leaf gets a leading batch axis).

    Attributes:
        field: the wind field (fans padded to a common count across the batch).
        ref_p, ref_v, ref_a, ref_j: (T, 3) reference sampled at the frame times k * frame_dt.
        ref_yaw, ref_yaw_rate: (T,).
        bounds_lo, bounds_hi: (3,) the flight space, m.
        label_winds: (C, 3) the contexts' nominal winds (world.context_winds), m/s: the frame's
            true context is the one nearest to the mean wind at the vehicle (world.wind_label).
        fixed_context: () int32; >= 0 labels every frame with that context (a training flight,
            or a test flight through one context's fan), -1 labels each frame by its wind.
        p0: (3,) start position (on the ground).
    """

    field: WindField
    ref_p: Float[Array, "T 3"]
    ref_v: Float[Array, "T 3"]
    ref_a: Float[Array, "T 3"]
    ref_j: Float[Array, "T 3"]
    ref_yaw: Float[Array, " T"]
    ref_yaw_rate: Float[Array, " T"]
    bounds_lo: Float[Array, "3"]
    bounds_hi: Float[Array, "3"]
    label_winds: Float[Array, "C 3"]
    fixed_context: Int[Array, ""]
    p0: Float[Array, "3"]


class FlightRecord(NamedTuple):
    """The 50 Hz log of one flight (leading axis: frames).

    Attributes:
        t: (T,) s. p_w, v_w: true position and velocity. q_wb: true attitude. omega_b: true rate.
        p_ref: reference position. p_est, v_est: on-board EKF estimate.
        F_true_w, tau_true_b: aerodynamic disturbance the plant applied, mean over the frame.
        F_est_w, tau_est_b: the off-board estimate (zeros for the base controller).
        f_cmd, M_cmd: mean commanded thrust (N) and moment (N m) over the frame.
        wind_w: wind at the body centre, m/s.
        context: the frame's true context: the nearest to the mean wind at the body (or the
            scenario's fixed context).
        crashed: sticky crash flag; uplink_ok, downlink_ok: packet delivered this frame.
        F_res_w, tau_res_b: the residual wrench in the estimator's model (F_true_w plus the
            thrust the motors' lag and limits add beyond the commanded thrust; the same for the
            moment), mean over the frame: what an IMU-based reference force measures on a log.
        est_tag: what the estimator reports about itself (the recognised context of a model
            bank), -1 when it reports nothing.
    """

    t: Float[Array, " T"]
    p_w: Float[Array, "T 3"]
    v_w: Float[Array, "T 3"]
    q_wb: Float[Array, "T 4"]
    omega_b: Float[Array, "T 3"]
    p_ref: Float[Array, "T 3"]
    p_est: Float[Array, "T 3"]
    v_est: Float[Array, "T 3"]
    F_true_w: Float[Array, "T 3"]
    tau_true_b: Float[Array, "T 3"]
    F_est_w: Float[Array, "T 3"]
    tau_est_b: Float[Array, "T 3"]
    f_cmd: Float[Array, " T"]
    M_cmd: Float[Array, "T 3"]
    wind_w: Float[Array, "T 3"]
    context: Int[Array, " T"]
    crashed: Bool[Array, " T"]
    uplink_ok: Bool[Array, " T"]
    downlink_ok: Bool[Array, " T"]
    est_tag: Int[Array, " T"]
    F_res_w: Float[Array, "T 3"]
    tau_res_b: Float[Array, "T 3"]
