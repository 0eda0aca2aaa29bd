"""The simulated Crazyflie (URI ``sim://``): the simulator's vehicle behind the link protocol.

It is not a second simulator: each frame is `cnmhe.sim.onboard_frame` (500 Hz sensing, on-board
EKF, Lee control, mixer, plant, wind) between the simulator's two radio links (`link_step`,
latency and loss), with the frame keys of `cnmhe.sim.frame_keys`. A flight streamed through it
with the closed loop's off-board code and the same seed is therefore the flight `cnmhe fly`
flies. One frame is one compiled call (compiled once, on the first frame), so it runs as fast
as the machine allows, not at the wall clock.

What a real Crazyflie does on its own is emulated here: its high-level commander's take-off and
landing (a setpoint ramp generated on board, ignoring the radio), a motor stop, a battery that
drains, and faults for tests (a state outage, a knock that spins the body).

It accepts the attitude path's legacy setpoint too (`send_attitude`): the packet travels in the
firmware's units (degrees, a 16-bit thrust through the thrust map) and is decoded on board as
the firmware does; the vehicle integrates its yaw setpoint from the rate and flies the attitude
with the on-board Lee controller's attitude loop (its position gains set to zero, the commanded
force as its acceleration). Every packet carries the time it was sent, so the age of what each
side holds is measured through the radio (`StatePacket.t`, `SimTruth.uplink_age_s`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from cnmhe.control import Setpoint
from cnmhe.dynamics import GRAVITY
from cnmhe.estimation import ZeroEstimator
from cnmhe.hardware._attitude import (
    AttitudeSetpoint,
    as_rpyt,
    from_rpyt,
    thrust_axis_w,
    thrust_map_for,
)
from cnmhe.hardware._link import Arr, StatePacket
from cnmhe.sim import (
    Downlink,
    LinkQueue,
    LoopConfig,
    OnboardState,
    Scenario,
    Uplink,
    frame_context,
    frame_keys,
    init_carry,
    link_init,
    link_step,
    onboard_frame,
    sim_key,
)
from cnmhe.world import wind_at

_QUALITY_WINDOW = 50  # frames (1 s) over which link_quality counts the packets that arrived


@dataclass(frozen=True)
class SimFaults:
    """Faults to inject, for testing the safety checks.

    Attributes:
        state_outage_s: (t0, t1): the state packets the vehicle sends in [t0, t1) s are lost
            (a radio blackout; with one frame of latency the last packet arrives at t0).
        knock_at_s: time of a knock, s (None: none); knock_rate_b: (3,) body rate it adds,
            rad/s (a hand or a wall hitting the vehicle).
    """

    state_outage_s: tuple[float, float] | None = None
    knock_at_s: float | None = None
    knock_rate_b: tuple[float, float, float] = (60.0, 0.0, 0.0)


class _UpPacket(NamedTuple):
    up: Uplink  # a full-state setpoint, or the decoded legacy one packed (see `_flown`)
    attitude: jax.Array  # bool: `up` packs an attitude-and-thrust setpoint
    t_sent: jax.Array  # s, the vehicle clock when it was sent


class _DownPacket(NamedTuple):
    down: Downlink
    t_sent: jax.Array


class _World(NamedTuple):
    on: OnboardState
    uplink: LinkQueue  # of _UpPacket
    downlink: LinkQueue  # of _DownPacket
    down_in: _DownPacket  # the packet the off-board side holds now
    down_ok: jax.Array  # it arrived this frame
    key: jax.Array
    yaw_sp: jax.Array  # the vehicle's yaw setpoint, rad (integrated from a legacy yaw rate)


class SimTruth(NamedTuple):
    """The truths of one frame (what a real vehicle would not tell): at the frame's start the
    true state and the on-board EKF's, over the frame the mean aerodynamic and residual wrench,
    the wind at the body, the frame's true context, the crash flag, and whether the uplink
    delivered a packet."""

    p_w: Arr
    v_w: Arr
    q_wb: Arr
    omega_b: Arr
    p_est: Arr
    v_est: Arr
    F_true_w: Arr
    tau_true_b: Arr
    F_res_w: Arr
    tau_res_b: Arr
    wind_w: Arr
    context: Arr
    crashed: Arr
    uplink_ok: Arr
    uplink_age_s: Arr


def _where(c, a, b):
    return jax.tree.map(lambda x, y: jnp.where(c, x, y), a, b)


def _flown(cfg: LoopConfig, pkt: _UpPacket, yaw_sp, onboard_up: Uplink, use_onboard):
    """What the vehicle flies this frame: (setpoint, configuration, next yaw setpoint).

    The on-board manoeuvre's setpoint, or the radio's packet. A legacy (attitude) packet holds
    roll, pitch and thrust in sp.a and the yaw rate in sp.yaw_rate: its force f R(roll, pitch,
    yaw_sp) e3 becomes the acceleration of a setpoint that the on-board Lee controller, its
    position gains zeroed, flies as an attitude controller (F_des = that force exactly)."""
    up, zero3 = pkt.up, jnp.zeros(3)
    roll, pitch, f = up.sp.a[0], up.sp.a[1], up.sp.a[2]
    F_cmd = f * thrust_axis_w(roll, pitch, yaw_sp)
    a = F_cmd / cfg.params.mass - jnp.array([0.0, 0.0, GRAVITY])
    att_up = Uplink(Setpoint(zero3, zero3, a, zero3, yaw_sp, up.sp.yaw_rate), zero3, zero3)
    att = pkt.attitude & ~use_onboard
    flown = _where(use_onboard, onboard_up, _where(att, att_up, up))
    g = cfg.gains
    gains = eqx.tree_at(lambda g: (g.k_x, g.k_v), g, (jnp.where(att, 0.0, g.k_x),
                                                      jnp.where(att, 0.0, g.k_v)))
    yaw_next = jnp.where(att, yaw_sp + up.sp.yaw_rate * cfg.frame_dt, flown.sp.yaw)
    return flown, eqx.tree_at(lambda c: c.gains, cfg, gains), yaw_next


def _frame(cfg: LoopConfig, sc: Scenario, w: _World, up: _UpPacket, sent, k, motors_on,
           onboard_up: Uplink, use_onboard, down_blocked):
    """One frame of the vehicle's world: uplink, on-board ticks, then the downlink of frame
    k + 1 (the closed loop's `_frame` with the off-board side cut out)."""
    k_s, k_g, _, k_u = frame_keys(w.key, k)
    u_up = jnp.where(sent, jax.random.uniform(k_u), -1.0)  # nothing sent: nothing arrives
    qu, pkt, ok_up = link_step(cfg.uplink, w.uplink, up, u_up)
    up_in, cfg_on, yaw_next = _flown(cfg, pkt, w.yaw_sp, onboard_up, use_onboard)
    s, ekf = w.on.plant, w.on.ekf
    context = frame_context(sc, s.p_w)
    wind = wind_at(sc.field, w.on.gust, s.p_w[None])[0]
    on_new, fo = onboard_frame(cfg_on, sc, w.on, up_in, k, k_s, k_g, motors_on)
    _, _, k_l, _ = frame_keys(w.key, k + 1)
    u_down = jnp.where(down_blocked, -1.0, jax.random.uniform(k_l))
    t_end = jnp.asarray((k + 1) * cfg.frame_dt, dtype=float)
    qd, down_in, ok_down = link_step(cfg.downlink, w.downlink, _DownPacket(fo.down, t_end),
                                     u_down)
    age = jnp.asarray(k * cfg.frame_dt, dtype=float) - pkt.t_sent
    truth = SimTruth(s.p_w, s.v_w, s.q_wb, s.omega_b, ekf.p_w, ekf.v_w, fo.F_true_w,
                     fo.tau_true_b, fo.F_res_w, fo.tau_res_b, wind, context, w.on.crashed,
                     ok_up, age)
    return _World(on_new, qu, qd, down_in, ok_down, w.key, yaw_next), truth


_frame_jit = eqx.filter_jit(_frame)


def _f(x) -> jax.Array:
    # strongly typed floats: a weakly typed leaf would compile the frame a second time
    return jnp.asarray(x, dtype=float)


def _packet(d: _DownPacket) -> StatePacket:
    """The state packet, stamped with the vehicle clock when it was sent (as a log block)."""
    nav = d.down.nav
    return StatePacket(float(d.t_sent), np.asarray(nav.p_w), np.asarray(nav.v_w),
                       np.asarray(nav.q_wb), np.asarray(nav.omega_b), float(d.down.f),
                       np.asarray(d.down.M_b))


class SimCrazyflie:
    """A simulated Crazyflie behind the link protocol (`VehicleLink`).

    Args:
        cfg: the closed loop's configuration (vehicle, sensing path, radio latency and loss).
        sc: the world it flies in: the scenario's wind field, flight space (its crash
            detection), contexts and start p0 (on the floor); its reference row 0 is the
            setpoint the vehicle holds before the first packet arrives (as in `cnmhe fly`).
        seed: the flight's seed (`cnmhe.sim.sim_key`): the same seed as `cnmhe fly`.
        vbat0: battery voltage at connection, V. drain_v_per_s: its fall while flying, V/s.
        faults: faults to inject (tests of the safety checks).
        uri: the URI it answers to.

    The radio's latency and loss are the configuration's (`cfg.uplink`, `cfg.downlink`).
    """

    frame_dt: float

    def __init__(self, cfg: LoopConfig, sc: Scenario, seed: int = 0, *, vbat0: float = 4.1,
                 drain_v_per_s: float = 0.002, faults: SimFaults | None = None,
                 uri: str = "sim://"):
        self.uri = uri
        self.cfg, self.sc = cfg, sc
        self._map = thrust_map_for(cfg.params)
        self.frame_dt = float(cfg.frame_dt)
        self.seed = int(seed)
        self.vbat0, self.drain = float(vbat0), float(drain_v_per_s)
        self.faults = faults or SimFaults()
        self.connected = False
        self.calls: list[tuple[str, float]] = []  # (what, vehicle time) of every manoeuvre
        self.sent = {"full_state": 0, "attitude": 0}  # setpoints sent over the radio

    # -- the protocol ----------------------------------------------------------------------
    def connect(self) -> None:
        carry = init_carry(self.cfg, ZeroEstimator(), self.sc, sim_key(self.seed))
        # The radio's queues as the closed loop's (init_carry), each packet with its send time
        up0 = carry.uplink.last
        qu = link_init(self.cfg.uplink, _UpPacket(up0, jnp.asarray(False), _f(0.0)))
        d0 = _DownPacket(carry.down_out, _f(0.0))
        # The downlink of frame 0 (the closed loop's first act): the vehicle's initial packet
        # enters the radio; with a latency of one frame or more nothing arrives yet.
        _, _, k_l, _ = frame_keys(carry.key, 0)
        blocked = self._outage(0.0)
        u = jnp.asarray(-1.0) if blocked else jax.random.uniform(k_l)
        qd, down_in, ok = link_step(self.cfg.downlink, link_init(self.cfg.downlink, d0), d0, u)
        self._w = _World(carry.onboard, qu, qd, down_in, ok, carry.key, _f(up0.sp.yaw))
        self._k = 0
        self._pending: _UpPacket | None = None
        self._motors_on = True
        self._manoeuvre: tuple[str, float, np.ndarray, float, float] | None = None
        # A vehicle on the floor streams its state before anything flies: the first call of
        # latest_state() gets that packet (what the off-board side holds at frame 0), the
        # next one frame 0's packet if it arrived.
        self._inbox = [_packet(d0)] + ([_packet(down_in)] if ok else [])
        self._arrived: list[bool] = []
        self._truth: list[SimTruth] = []
        zero3 = jnp.zeros(3)
        self._hold = _UpPacket(Uplink(Setpoint(zero3, zero3, zero3, zero3, _f(0.0), _f(0.0)),
                                      zero3, zero3), jnp.asarray(False), _f(0.0))
        self.connected = True

    def close(self) -> None:
        self.connected = False

    def battery_v(self) -> float:
        return self.vbat0 - self.drain * self.time_s

    def link_quality(self) -> float:
        recent = self._arrived[-_QUALITY_WINDOW:]
        return float(np.mean(recent)) if recent else 1.0

    def latest_state(self) -> StatePacket | None:
        return self._inbox.pop(0) if self._inbox else None

    def send_setpoint(self, up: Uplink) -> None:
        # as typed JAX arrays: a NumPy leaf in one frame and a JAX one in the next would
        # compile the frame twice
        self._send(jax.tree.map(_f, up), False)

    def send_attitude(self, att: AttitudeSetpoint) -> None:
        # the radio carries the firmware's units; the vehicle decodes them as the firmware does
        d = from_rpyt(*as_rpyt(att, self._map), self._map)
        z3 = jnp.zeros(3)
        sp = Setpoint(z3, z3, _f([d.roll, d.pitch, d.thrust]), z3, _f(0.0), _f(d.yaw_rate))
        self._send(Uplink(sp, z3, z3), True)

    def _send(self, up: Uplink, attitude: bool) -> None:
        self.sent["attitude" if attitude else "full_state"] += 1
        self._pending = _UpPacket(up, jnp.asarray(attitude), _f(self.time_s))

    def take_off(self, height_m: float, duration_s: float) -> None:
        self._start_manoeuvre("take_off", float(height_m), float(duration_s))

    def land(self, floor_z: float, duration_s: float) -> None:
        self._start_manoeuvre("land", float(floor_z), float(duration_s))

    def stop(self) -> None:
        self.calls.append(("stop", self.time_s))
        self._motors_on = False

    def wait_frame(self) -> None:
        self._require()
        t = self.time_s
        f = self.faults
        if f.knock_at_s is not None and t <= f.knock_at_s < t + self.frame_dt:
            plant = self._w.on.plant
            plant = plant._replace(omega_b=plant.omega_b + jnp.asarray(f.knock_rate_b, float))
            self._w = self._w._replace(on=self._w.on._replace(plant=plant))
        sent = self._pending is not None
        up = self._pending if self._pending is not None else self._hold
        onboard_up, use_onboard = self._manoeuvre_setpoint(t)
        t_next = t + self.frame_dt
        blocked = self._outage(t_next)
        self._w, truth = _frame_jit(
            self.cfg, self.sc, self._w, up, jnp.asarray(sent), jnp.asarray(self._k, jnp.int32),
            jnp.asarray(self._motors_on), onboard_up, jnp.asarray(use_onboard),
            jnp.asarray(blocked))
        if sent:  # the held packet travels again if nothing new is sent
            self._hold = up
        self._pending = None
        self._truth.append(jax.tree.map(np.asarray, truth))
        self._k += 1
        arrived = bool(self._w.down_ok)
        self._arrived.append(arrived)
        self._inbox = [_packet(self._w.down_in)] if arrived else []

    def check(self) -> list[tuple[str, bool, str]]:
        """(item, ok, detail) for `cnmhe hw check`, as a real Crazyflie answers it."""
        self._require()
        lat = int(self.cfg.downlink.latency_frames) * self.frame_dt
        return [("log variables", True, "simulated: every packet field"),
                ("positioning deck", True, f"simulated {self.cfg.path} sensing path"),
                ("estimator", True, "simulated on-board EKF"),
                ("battery", True, f"{self.battery_v():.2f} V"),
                ("radio", True, f"latency {lat * 1e3:.0f} ms each way, loss "
                                f"{float(self.cfg.downlink.loss_prob):.1%}")]

    # -- what only a simulation knows ------------------------------------------------------
    @property
    def time_s(self) -> float:
        """The vehicle's clock: frames flown x frame_dt, s."""
        return self._k * self.frame_dt

    def truth(self) -> SimTruth:
        """The truths of every frame flown so far, stacked (leading axis frames)."""
        return SimTruth(*(np.stack(x) for x in zip(*self._truth, strict=True)))

    def uplink_delivered(self) -> np.ndarray:
        """(frames,) whether the uplink delivered a packet in each frame."""
        return np.asarray([bool(t.uplink_ok) for t in self._truth], bool)

    # -- helpers ---------------------------------------------------------------------------
    def _outage(self, t: float) -> bool:
        o = self.faults.state_outage_s
        return o is not None and o[0] <= t < o[1]

    def _require(self):
        if not self.connected:
            raise ConnectionError(f"{self.uri}: not connected; call connect() first")

    def _start_manoeuvre(self, what: str, z_goal: float, duration_s: float) -> None:
        self._require()
        if not duration_s > 0:
            raise ValueError(f"{what}: duration_s must be > 0 s, got {duration_s}")
        self.calls.append((what, self.time_s))
        p = np.asarray(self._w.on.ekf.p_w, float)  # from where the vehicle thinks it is
        # the heading it holds: the legacy setpoint's integrated yaw, or the last setpoint's
        yaw = float(self._w.yaw_sp if bool(self._hold.attitude) else self._hold.up.sp.yaw)
        self._manoeuvre = (what, self.time_s, p, z_goal, duration_s)
        self._yaw = yaw

    def _manoeuvre_setpoint(self, t: float) -> tuple[Uplink, bool]:
        """The on-board commander's setpoint at t: a straight vertical ramp from where the
        manoeuvre started to z_goal, then a hold there (the firmware's planner is a smooth
        polynomial; a ramp is enough for the safety tests)."""
        zero3 = jnp.zeros(3)
        if self._manoeuvre is None:
            return self._hold.up, False
        _, t0, p0, z_goal, T = self._manoeuvre
        s = min(max((t - t0) / T, 0.0), 1.0)
        p = p0.copy()
        p[2] = p0[2] + s * (z_goal - p0[2])
        vz = (z_goal - p0[2]) / T if s < 1.0 else 0.0
        sp = Setpoint(_f(p), _f([0.0, 0.0, vz]), zero3, zero3, _f(self._yaw), _f(0.0))
        return Uplink(sp, zero3, zero3), True


def sim_programs() -> int:
    """How many programs the simulated Crazyflie's frame holds (1: nothing recompiled)."""
    return _frame_jit._cached._cache_size()
