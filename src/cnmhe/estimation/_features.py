"""What a weight network sees of a packet: its feature sets.

- "paper": the measured [v_w, omega_b] (the paper's 6 inputs). In the world frame they encode
  the heading: a network trained flying +x has never seen the -y leg of a square.
- "heading_free": six numbers that do not change when the flight is turned about the vertical:
    [|v_xy| / 0.3, v_z / 0.3, |omega| / 1, |F_xy| / (0.1 m g), F_z / (0.1 m g), |nu| / 0.05]
  with the measured velocity v (m/s) and rate omega (rad/s), the last accepted force estimate F
  (N), and the velocity innovation nu = v - (v_prev + dt a_pred) (m/s): the new measurement
  minus its one-step prediction from the last estimate with the packet's thrust and attitude,
  a_pred = f R e3 / m - g e3 + F / m; it grows when the wind changes faster than the estimate.
  The divisors make each input O(1) on a Crazyflie-sized flight (the force one follows the
  vehicle's weight). Norms are smoothed at zero (sqrt(|x|^2 + s^2) - s), so their gradient is
  finite on the ground at rest, where the closed-loop training differentiates through them.
"""

from __future__ import annotations

import jax.numpy as jnp

from cnmhe._types import Array, Float
from cnmhe.dynamics import GRAVITY, quat_to_rot
from cnmhe.estimation._mhe import MHEConfig, MHEState, _sanitise
from cnmhe.estimation._protocol import DownlinkMeas

FEATURE_SETS: tuple[str, ...] = ("paper", "heading_free")
_SMOOTH = 1e-3  # of each normalised norm


def _norm(x: Float[Array, " n"]) -> Float[Array, ""]:
    return jnp.sqrt(jnp.sum(x * x) + _SMOOTH**2) - _SMOOTH


def check_features(name: str) -> str:
    if name not in FEATURE_SETS:
        raise ValueError(f"features = {name!r}; allowed: {', '.join(FEATURE_SETS)}")
    return name


def heading_free_features(cfg: MHEConfig, state: MHEState, meas: DownlinkMeas
                          ) -> Float[Array, "6"]:
    """The "heading_free" inputs of this packet (module docstring), before it is pushed."""
    y, _, f, _, q, _ = _sanitise(state, meas)
    v, om = y[:3], y[3:]
    m = cfg.vehicle.mass
    F = state.last_good[3:6]
    a_pred = f * quat_to_rot(q)[:, 2] / m - jnp.array([0.0, 0.0, GRAVITY]) + F / m
    nu = v - (state.last_good[0:3] + cfg.dt * a_pred)
    f_scale = 0.1 * m * GRAVITY
    return jnp.stack([_norm(v[:2] / 0.3), v[2] / 0.3, _norm(om), _norm(F[:2] / f_scale),
                      F[2] / f_scale, _norm(nu / 0.05)])


def features_of(cfg: MHEConfig, kind: str, state: MHEState, meas: DownlinkMeas
                ) -> Float[Array, "6"]:
    """The inputs of feature set `kind` ("paper" or "heading_free") for this packet."""
    if kind == "heading_free":
        return heading_free_features(cfg, state, meas)
    return _sanitise(state, meas)[0]
