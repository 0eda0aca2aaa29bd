"""The closed loop: plant, sensors, EKF, Lee control and the off-board estimator, as one pure
function of (config, estimator, scenario, key), `lax.scan` over frames and ticks.

One frame (50 Hz) = the off-board side receives the downlink packet, updates its disturbance
estimate and sends the setpoint; then `ticks_per_frame` on-board ticks (500 Hz) of sensing,
EKF, control, mixing and plant integration. Batches come from `jax.vmap` over scenarios and keys
(see `make_rollout`). The estimator is any module with the protocol of
`cnmhe.estimation._protocol`; it never sees the simulator, only packets.

`cfg.path` picks what the uplink carries and how the vehicle uses it (docs/sensing.md):
"direct" sends the full reference and the estimated wrench, and the vehicle runs the reference
forward by its derivatives; "camera" (the paper's set-up) sends a position setpoint (x, y, z,
yaw), the vehicle holds it as it is, and a disturbance-aware method adds its force estimate as
the acceleration of a full-state setpoint, a = -F_hat / m.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from cnmhe.control import Setpoint, lee_control, mix, thrust_to_omega
from cnmhe.dynamics import quat_to_rot
from cnmhe.estimation import (
    DownlinkMeas,
    EKFState,
    FrameInfo,
    NavState,
    ekf_init,
    ekf_nav,
    ekf_step,
)
from cnmhe.sim._link import LinkQueue, link_init, link_step
from cnmhe.sim._loop_types import FlightRecord, LoopConfig, Scenario, cast_floats
from cnmhe.sim._plant import PlantState, hover_state, hub_positions_w, plant_step
from cnmhe.sim._sensors import SensorBuffer, sensors_init, sensors_step
from cnmhe.world import gust_init, gust_step, mean_wind, wind_at, wind_label


class Uplink(NamedTuple):
    sp: Setpoint
    F_dist_w: jax.Array
    tau_dist_b: jax.Array


class Downlink(NamedTuple):
    nav: NavState
    f: jax.Array
    M_b: jax.Array


def _setpoint(sc: Scenario, k) -> Setpoint:
    T = sc.ref_p.shape[0]
    k = jnp.minimum(k, T - 1)
    return Setpoint(sc.ref_p[k], sc.ref_v[k], sc.ref_a[k], sc.ref_j[k], sc.ref_yaw[k],
                    sc.ref_yaw_rate[k])


def _extrapolate(sp: Setpoint, tau) -> Setpoint:
    """The on-board side runs the held setpoint forward by its own derivatives (Taylor)."""
    return Setpoint(
        sp.p + sp.v * tau + sp.a * tau**2 / 2 + sp.j * tau**3 / 6,
        sp.v + sp.a * tau + sp.j * tau**2 / 2, sp.a + sp.j * tau, sp.j,
        sp.yaw + sp.yaw_rate * tau, sp.yaw_rate)


def command(cfg: LoopConfig, sp: Setpoint, F_est_w, tau_est_b) -> Uplink:
    """The packet the off-board side sends for the reference sample `sp` and its estimates.

    "direct": the reference as it is, and the estimated force and torque.
    "camera": the Crazyflie's position setpoint (p, yaw; v = a = jerk = 0, no yaw rate: the
    firmware's positionDecoder in crtp_commander_generic.c sets position and yaw only). A
    disturbance-aware method sends a full-state setpoint instead (fullStateDecoder: position,
    velocity, acceleration, attitude, rates), whose acceleration a = -F_est_w / m the on-board
    Lee controller adds as m a: the same as subtracting F_est_w. The torque estimate has no
    place in a setpoint and is not sent.
    """
    if cfg.path == "direct":
        return Uplink(sp, F_est_w, tau_est_b)
    zero3 = jnp.zeros(3, cfg.dtype)
    a = -F_est_w / cfg.params.mass if cfg.disturbance_aware else zero3
    held = Setpoint(sp.p, zero3, a, zero3, sp.yaw, jnp.zeros_like(sp.yaw_rate))
    return Uplink(held, zero3, zero3)


def onboard_reference(cfg: LoopConfig, up: Uplink, tau) -> tuple[Setpoint, jax.Array,
                                                                 jax.Array]:
    """What the on-board controller acts on, tau s after the packet `up` took effect:
    (setpoint, F_dist_w, tau_dist_b). "direct" runs the setpoint forward by its derivatives and
    applies the wrench when disturbance-aware; "camera" holds the setpoint as it came (its
    feed-forward is in it) and applies no wrench."""
    zero3 = jnp.zeros(3, cfg.dtype)
    if cfg.path == "camera":
        return up.sp, zero3, zero3
    sp = _extrapolate(up.sp, tau)
    if cfg.disturbance_aware:
        return sp, up.F_dist_w, up.tau_dist_b
    return sp, zero3, zero3


def frame_context(sc: Scenario, p_w) -> jax.Array:
    """The frame's true context: the scenario's fixed one, or the nearest to the mean wind."""
    by_wind = wind_label(mean_wind(sc.field, p_w[None])[0], sc.label_winds)
    return jnp.where(sc.fixed_context >= 0, sc.fixed_context, by_wind).astype(jnp.int32)


def _crashed(cfg: LoopConfig, sc: Scenario, s: PlantState) -> jax.Array:
    finite = jnp.all(jnp.isfinite(s.p_w)) & jnp.all(jnp.isfinite(s.q_wb))
    m = cfg.crash_margin
    inside = jnp.all(s.p_w >= sc.bounds_lo - m) & jnp.all(s.p_w <= sc.bounds_hi + m)
    cos_tilt = quat_to_rot(s.q_wb)[2, 2]
    upright = cos_tilt > jnp.cos(jnp.deg2rad(cfg.crash_tilt_deg))
    return ~(finite & inside & upright)


class OnboardState(NamedTuple):
    """The vehicle's own state: plant, sensor buffers, on-board EKF, gusts, last thrust, and the
    sticky crash flag (a crashed flight is frozen where it crashed)."""

    plant: PlantState
    sens: SensorBuffer
    ekf: EKFState
    gust: jax.Array
    f_last: jax.Array
    crashed: jax.Array


def _tick(cfg: LoopConfig, sc: Scenario, up: Uplink, k, carry: OnboardState, xs, motors_on=True):
    i, noise_s, noise_g = xs
    p = cfg.params
    # The tick counter comes from the (unbatched) frame and tick indices, not from the carry:
    # the sensor schedule is then the same for every flight of a batch, and the EKF's
    # measurement updates stay real branches under vmap.
    tick = (k * cfg.ticks_per_frame + i).astype(jnp.int32)
    sens, r = sensors_step(cfg.sensors, carry.sens, carry.plant, tick, noise_s)
    ekf, nav = ekf_step(cfg.ekf, p, carry.ekf, r.gyro_b, carry.f_last, r.p_w, r.v_w, r.q_wb,
                        r.new_p, r.new_v, r.new_q, cfg.dt,
                        cov_now=tick % cfg.ekf_cov_period == 0,
                        cov_dt=cfg.dt * cfg.ekf_cov_period)
    sp, F_d, tau_d = onboard_reference(cfg, up, i * cfg.dt)
    f, M = lee_control(p, cfg.gains, nav, sp, F_d, tau_d)
    thrusts = mix(cfg.geom, p, f, M)
    f_applied = jnp.sum(thrusts)
    # motors_on False: the motors are stopped (a hardware stop); True leaves the bits unchanged
    omega_cmd = jnp.where(motors_on, thrust_to_omega(p, thrusts), 0.0)
    wind_hubs = wind_at(sc.field, carry.gust, hub_positions_w(cfg.geom, carry.plant))
    plant, out = plant_step(p, cfg.geom, carry.plant, omega_cmd, wind_hubs, cfg.dt)
    gust = gust_step(sc.field, carry.gust, noise_g, cfg.dt)
    # A crashed flight is frozen where it crashed, so no NaN or runaway leaves it.
    crashed = carry.crashed | _crashed(cfg, sc, plant)
    plant = jax.tree.map(lambda new, old: jnp.where(crashed, old, new), plant, carry.plant)
    new = OnboardState(plant, sens, ekf, gust, f_applied, crashed)
    M_applied = (cfg.geom.allocation @ thrusts)[1:]
    # The residual the estimator's model sees: everything but gravity and the commanded thrust
    # and moment, i.e. the aerodynamic wrench plus what the motors' lag and limits add.
    wrench = cfg.geom.allocation @ out.thrusts
    b3 = quat_to_rot(carry.plant.q_wb)[:, 2]
    F_res = out.F_aero_w + (wrench[0] - f_applied) * b3
    tau_res = out.tau_aero_b + wrench[1:] - M_applied
    return new, (out.F_aero_w, out.tau_aero_b, f_applied, M_applied, F_res, tau_res)


class LoopCarry(NamedTuple):
    """Everything the loop carries from one frame to the next (one flight)."""

    onboard: OnboardState
    est: object  # the estimator's own state (a pytree)
    uplink: LinkQueue
    downlink: LinkQueue
    down_out: Downlink
    F_true: jax.Array
    tau_true: jax.Array
    key: jax.Array


def init_carry(cfg: LoopConfig, estimator, sc: Scenario, key: jax.Array) -> LoopCarry:
    """The state of a flight before its first frame: on the ground at sc.p0, rotors idle."""
    p = cfg.params
    k_gust, k_run = jax.random.split(key)
    # Explicit dtypes, no weak types: a weakly typed leaf here comes back strongly typed from
    # the first chunk, and `simulate` compiled the chunk a second time for the second chunk.
    dtype = cfg.dtype
    zero = jnp.zeros((), dtype)
    plant0 = hover_state(p, sc.p0, dtype)._replace(rotor_speed=jnp.full(4, p.omega_min, dtype))
    nav0 = NavState(plant0.p_w, plant0.v_w, plant0.q_wb, plant0.omega_b)
    on0 = OnboardState(plant0, sensors_init(cfg.sensors, plant0), ekf_init(cfg.ekf, nav0),
                   gust_init(sc.field, k_gust), zero, jnp.asarray(False))
    zero3 = jnp.zeros(3, dtype)
    up0 = command(cfg, _setpoint(sc, 0), zero3, zero3)
    down0 = Downlink(nav0, zero, zero3)
    meas0 = DownlinkMeas(nav0.v_w, nav0.omega_b, nav0.q_wb, zero, zero3, jnp.asarray(False))
    return LoopCarry(on0, estimator.init(off_board(meas0)), link_init(cfg.uplink, up0),
                     link_init(cfg.downlink, down0), down0, zero3, zero3, k_run)


def _frame(cfg: LoopConfig, estimator, sc: Scenario, c: LoopCarry, k, i, remat: bool = False):
    """Frame k (global index) of the flight; i indexes the reference rows of `sc`. `remat`:
    see `onboard_frame`."""
    on = c.onboard
    k_s, k_g, k_l, k_u = frame_keys(c.key, k)
    # off-board: receive, estimate, command
    qd, down_in, ok_down = link_step(cfg.downlink, c.downlink, c.down_out,
                                     jax.random.uniform(k_l))
    meas = DownlinkMeas(down_in.nav.v_w, down_in.nav.omega_b, down_in.nav.q_wb, down_in.f,
                        down_in.M_b, ok_down)
    sp = _setpoint(sc, i)
    context = frame_context(sc, on.plant.p_w)
    info = FrameInfo(k * cfg.frame_dt, down_in.nav.p_w, sp.p, sp.v, c.F_true, c.tau_true,
                     context)
    # the estimator runs off board, in float64 whatever the vehicle's precision
    est, F_est, tau_est = estimator.update(c.est, off_board(meas), off_board(info))
    F_est, tau_est = F_est.astype(cfg.dtype), tau_est.astype(cfg.dtype)
    tag = estimator.tag(est) if hasattr(estimator, "tag") else jnp.asarray(-1)
    qu, up_in, ok_up = link_step(cfg.uplink, c.uplink, command(cfg, sp, F_est, tau_est),
                                 jax.random.uniform(k_u))
    on_new, fo = onboard_frame(cfg, sc, on, up_in, k, k_s, k_g, remat=remat)
    s = on.plant
    rec = FlightRecord(
        t=k * cfg.frame_dt, p_w=s.p_w, v_w=s.v_w, q_wb=s.q_wb, omega_b=s.omega_b,
        p_ref=sp.p, p_est=on.ekf.p_w, v_est=on.ekf.v_w, F_true_w=fo.F_true_w,
        tau_true_b=fo.tau_true_b, F_est_w=F_est, tau_est_b=tau_est, f_cmd=fo.down.f,
        M_cmd=fo.down.M_b, wind_w=wind_at(sc.field, on.gust, s.p_w[None])[0],
        context=context, crashed=on.crashed, uplink_ok=ok_up, downlink_ok=ok_down,
        est_tag=jnp.asarray(tag, jnp.int32), F_res_w=fo.F_res_w, tau_res_b=fo.tau_res_b)
    return LoopCarry(on_new, est, qu, qd, fo.down, fo.F_true_w, fo.tau_true_b, c.key), rec


def off_board(tree):
    """A packet as the off-board side computes with it: its floats in float64 (a no-op when
    the vehicle's side is float64 too)."""
    return cast_floats(tree, jnp.result_type(float))


def frame_keys(key: jax.Array, k) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """The four keys of frame k of a flight's key: (sensors, gusts, downlink loss, uplink
    loss). The closed loop and the simulated Crazyflie (cnmhe.hardware) draw the same ones, so
    the same seed flies the same flight through either."""
    k_s, k_g, k_l, k_u = jax.random.split(jax.random.fold_in(key, k), 4)
    return k_s, k_g, k_l, k_u


class FrameOutput(NamedTuple):
    """What one on-board frame produces: the downlink packet it sends at its end and the
    truths of the frame (means over its ticks; N, N m)."""

    down: Downlink
    F_true_w: jax.Array
    tau_true_b: jax.Array
    F_res_w: jax.Array
    tau_res_b: jax.Array


def onboard_frame(cfg: LoopConfig, sc: Scenario, on: OnboardState, up_in: Uplink, k,
                  k_s: jax.Array, k_g: jax.Array, motors_on=True, remat: bool = False
                  ) -> tuple[OnboardState, FrameOutput]:
    """The vehicle's side of frame k: `ticks_per_frame` ticks (500 Hz) of sensing, EKF, Lee
    control, mixing and plant integration on the packet `up_in`, with the frame's sensor and
    gust keys. `motors_on` False stops the motors (the vehicle falls, as a stopped Crazyflie).
    `remat` True (for reverse mode) keeps only each tick's carry for the backward pass and
    recomputes the tick there, instead of storing every intermediate of every tick: the same
    numbers, and on this machine a quarter less time for the closed-loop gradient.
    Returns the new on-board state and the frame's output (its downlink packet, truths)."""
    n_ticks = cfg.ticks_per_frame
    # drawn in float64 and then cast, so a seed's noise is the same in either precision
    ticks = (jnp.arange(n_ticks), jax.random.normal(k_s, (n_ticks, 12)).astype(cfg.dtype),
             jax.random.normal(k_g, (n_ticks,) + on.gust.shape).astype(cfg.dtype))

    def tick(cc, x):
        return _tick(cfg, sc, up_in, k, cc, x, motors_on)

    if remat:  # inside a scan, so no common-subexpression hazard: prevent_cse off
        tick = jax.checkpoint(tick, prevent_cse=False)
    on_new, (F_a, tau_a, f_t, M_t, F_r, tau_r) = jax.lax.scan(tick, on, ticks)
    down = Downlink(ekf_nav(on_new.ekf), f_t.mean(), M_t.mean(0))
    return on_new, FrameOutput(down, F_a.mean(0), tau_a.mean(0), F_r.mean(0), tau_r.mean(0))


def run_frames(cfg: LoopConfig, estimator, sc: Scenario, carry: LoopCarry, k0,
               remat: bool = False) -> tuple[LoopCarry, FlightRecord]:
    """Fly the frames k0 .. k0 + len(sc.ref_p) - 1; `sc` holds only those reference rows.
    `remat` True: recompute the ticks in reverse mode (`onboard_frame`); for gradients."""
    n = sc.ref_p.shape[0]

    def body(c, i):
        return _frame(cfg, estimator, sc, c, k0 + i, i, remat)

    return jax.lax.scan(body, carry, jnp.arange(n))


def rollout(cfg: LoopConfig, estimator, sc: Scenario, key: jax.Array) -> FlightRecord:
    """Fly one whole scenario in closed loop; returns the 50 Hz FlightRecord.

    Args:
        cfg: loop configuration (static structure, shared by a batch).
        estimator: off-board disturbance estimator (protocol of estimation/_protocol.py).
        sc: the flight's scenario (wind, reference, flight space, quadrant contexts, start).
        key: PRNG key; every random draw of the flight derives from it.
    Returns:
        FlightRecord with one row per frame.
    """
    carry = init_carry(cfg, estimator, sc, key)
    return run_frames(cfg, estimator, sc, carry, 0)[1]


def make_rollout(batched: bool = True):
    """The compiled rollout: `f(cfg, estimator, scenarios, keys) -> FlightRecord`.

    Compiled once per (config structure, estimator structure, scenario shapes) by
    `eqx.filter_jit`; new values of any array reuse the compiled code. With `batched`, every
    scenario leaf and the keys carry a leading flight axis.
    """
    fn = rollout
    if batched:
        fn = jax.vmap(rollout, in_axes=(None, None, 0, 0))
    return eqx.filter_jit(fn)
