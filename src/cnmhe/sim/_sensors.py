"""On-board sensor suite: noise, sample rate and latency, on the 500 Hz plant clock.

Four channels, each with a noise std, a period and a latency counted in plant ticks:
position (motion capture or overhead camera), velocity (flow-deck-like), attitude and gyro.
A sample of the true state taken at tick k arrives at tick k + latency; samples are taken on the
ticks k with k % period == 0, so a fresh value arrives on the ticks t >= latency with
(t - latency) % period == 0. Between arrivals a reading holds the last value that arrived. Before
the first arrival it holds the (noise-free) initial state, as when the estimator is initialised on
the landing pad; its flag stays False until then.

The true states of the last L = max latency + 1 ticks live in a fixed-shape ring buffer, so the
step is jit friendly and a latency is an index, not a queue of Python objects.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.core
import jax.numpy as jnp
import numpy as np

from cnmhe._types import Array, Bool, Float, Int, as_float
from cnmhe.dynamics import quat_exp, quat_mul
from cnmhe.sim._plant import PlantState

_CHANNELS = ("pos", "vel", "att", "gyro")


def _concrete(x) -> np.ndarray | None:
    """The value of x, or None while it is traced (inside jit/vmap Python cannot check it)."""
    if isinstance(x, jax.core.Tracer):
        return None
    return np.asarray(x)


class SensorConfig(eqx.Module):
    """Noise, rate and latency of each sensor channel (plant ticks of 1/500 s by default).

    Default noise levels are choices for a Crazyflie 2.1 under an overhead camera, not measured
    values: position 2 mm (motion-capture grade), velocity 0.02 m/s (optical-flow deck),
    attitude 0.005 rad (about 0.3 degrees, on-board attitude estimate), gyro 0.01 rad/s (a
    conservative figure for a MEMS gyro such as the Crazyflie's BMI088 sampled at 500 Hz).
    Default rates and latencies: position 100 Hz with 10 ms delay, velocity 100 Hz with 4 ms,
    attitude 250 Hz with 2 ms, gyro every tick without delay.

    The stds are array leaves (so a batch of flights can vmap over sensor noise); periods and
    latencies are static ints (they set buffer shapes and index arithmetic).

    Attributes:
        pos_std: position noise std, m.        vel_std: velocity noise std, m/s.
        att_std: attitude noise std, rad (per axis of a rotation-vector perturbation).
        gyro_std: gyro noise std, rad/s.
        *_period: ticks between samples (>= 1).   *_latency: ticks of delay (>= 0).
    """

    pos_std: Float[Array, ""] = eqx.field(converter=as_float, default=0.002)
    vel_std: Float[Array, ""] = eqx.field(converter=as_float, default=0.02)
    att_std: Float[Array, ""] = eqx.field(converter=as_float, default=0.005)
    gyro_std: Float[Array, ""] = eqx.field(converter=as_float, default=0.01)
    pos_period: int = eqx.field(static=True, default=5)
    vel_period: int = eqx.field(static=True, default=5)
    att_period: int = eqx.field(static=True, default=2)
    gyro_period: int = eqx.field(static=True, default=1)
    pos_latency: int = eqx.field(static=True, default=5)
    vel_latency: int = eqx.field(static=True, default=2)
    att_latency: int = eqx.field(static=True, default=1)
    gyro_latency: int = eqx.field(static=True, default=0)

    def __check_init__(self):
        for ch in _CHANNELS:
            std = _concrete(getattr(self, f"{ch}_std"))
            if std is not None and (std.shape != () or not np.isfinite(std) or std < 0):
                raise ValueError(f"SensorConfig.{ch}_std must be a finite scalar >= 0, "
                                 f"got {std.tolist()!r}")
            for kind, low in (("period", 1), ("latency", 0)):
                v = getattr(self, f"{ch}_{kind}")
                if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < low:
                    raise ValueError(f"SensorConfig.{ch}_{kind} must be an int >= {low} "
                                     f"(plant ticks), got {v!r}")

    @classmethod
    def ideal(cls) -> SensorConfig:
        """No noise, no latency, a sample every tick: the readings are the true state."""
        return cls(pos_std=0.0, vel_std=0.0, att_std=0.0, gyro_std=0.0,
                   pos_period=1, vel_period=1, att_period=1, gyro_period=1,
                   pos_latency=0, vel_latency=0, att_latency=0, gyro_latency=0)

    @property
    def buffer_length(self) -> int:
        """L = max latency + 1: how many past true states the ring buffer keeps."""
        return 1 + max(getattr(self, f"{ch}_latency") for ch in _CHANNELS)


class SensorReadings(NamedTuple):
    """What the on-board estimator sees at one tick (values hold between samples).

    Attributes:
        p_w: (3,) position, world frame, m.     v_w: (3,) velocity, world frame, m/s.
        q_wb: (4,) attitude (w, x, y, z), body to world (unit).
        gyro_b: (3,) body rate, rad/s.
        new_p, new_v, new_q, new_gyro: () True on the ticks when a fresh sample arrives
            (new_gyro is True every tick with the default gyro period of 1).
    """

    p_w: Float[Array, "3"]
    v_w: Float[Array, "3"]
    q_wb: Float[Array, "4"]
    gyro_b: Float[Array, "3"]
    new_p: Bool[Array, ""]
    new_v: Bool[Array, ""]
    new_q: Bool[Array, ""]
    new_gyro: Bool[Array, ""]


class SensorBuffer(NamedTuple):
    """Ring buffer of the last L true states (slot tick % L) and the readings held so far.

    Attributes:
        p_w: (L, 3), v_w: (L, 3), q_wb: (L, 4), omega_b: (L, 3): true states by slot.
        held: the readings of the previous tick (the hold values between samples).
    """

    p_w: Float[Array, "L 3"]
    v_w: Float[Array, "L 3"]
    q_wb: Float[Array, "L 4"]
    omega_b: Float[Array, "L 3"]
    held: SensorReadings


def sensors_init(cfg: SensorConfig, state: PlantState) -> SensorBuffer:
    """Buffer filled with the initial true state; held readings = that state, flags False."""
    L = cfg.buffer_length
    fill = lambda x: jnp.broadcast_to(x, (L,) + x.shape)
    no = jnp.asarray(False)
    held = SensorReadings(state.p_w, state.v_w, state.q_wb, state.omega_b, no, no, no, no)
    return SensorBuffer(fill(state.p_w), fill(state.v_w), fill(state.q_wb),
                        fill(state.omega_b), held)


def _arrival(tick, latency: int, period: int) -> Bool[Array, ""]:
    return (tick >= latency) & (jnp.remainder(tick - latency, period) == 0)


def sensors_step(
    cfg: SensorConfig,
    buf: SensorBuffer,
    state: PlantState,
    tick: Int[Array, ""],
    noise: Float[Array, "12"],
) -> tuple[SensorBuffer, SensorReadings]:
    """Record the true state of this tick and return what the sensors report now.

    Args:
        cfg: the sensor configuration.
        buf: the buffer from `sensors_init` or the previous call.
        state: the true plant state at tick `tick`.
        tick: () int counter of plant ticks, 0 at the state given to `sensors_init`, +1 per call.
        noise: (12,) standard normal draws from the caller: [0:3] position, [3:6] velocity,
            [6:9] attitude (rotation vector, q_meas = q * exp(std * n)), [9:12] gyro.

    Returns:
        (new buffer, readings at this tick).
    """
    tick = jnp.asarray(tick)
    L = cfg.buffer_length
    slot = jnp.remainder(tick, L)
    p_hist = buf.p_w.at[slot].set(state.p_w)
    v_hist = buf.v_w.at[slot].set(state.v_w)
    q_hist = buf.q_wb.at[slot].set(state.q_wb)
    w_hist = buf.omega_b.at[slot].set(state.omega_b)
    past = lambda hist, latency: hist[jnp.remainder(tick - latency, L)]

    p_new = _arrival(tick, cfg.pos_latency, cfg.pos_period)
    v_new = _arrival(tick, cfg.vel_latency, cfg.vel_period)
    q_new = _arrival(tick, cfg.att_latency, cfg.att_period)
    g_new = _arrival(tick, cfg.gyro_latency, cfg.gyro_period)

    p = past(p_hist, cfg.pos_latency) + cfg.pos_std * noise[0:3]
    v = past(v_hist, cfg.vel_latency) + cfg.vel_std * noise[3:6]
    q = quat_mul(past(q_hist, cfg.att_latency), quat_exp(cfg.att_std * noise[6:9]))
    g = past(w_hist, cfg.gyro_latency) + cfg.gyro_std * noise[9:12]

    h = buf.held
    readings = SensorReadings(
        p_w=jnp.where(p_new, p, h.p_w),
        v_w=jnp.where(v_new, v, h.v_w),
        q_wb=jnp.where(q_new, q, h.q_wb),
        gyro_b=jnp.where(g_new, g, h.gyro_b),
        new_p=p_new, new_v=v_new, new_q=q_new, new_gyro=g_new,
    )
    return SensorBuffer(p_hist, v_hist, q_hist, w_hist, readings), readings
