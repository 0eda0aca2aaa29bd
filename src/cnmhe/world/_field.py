"""A wind field: fans stacked along a leading axis F, their mean jets and their gusts.

Wind at a point p (world frame, m/s):

    w(p) = sum_f U_f(p) d_f  +  sum_f sigma_f(p) g_f,
    sigma_f(p) = I_f U_f(p) (1 + shear_gain_f eta_f(p)^2)          (see _fan.py)

with U_f the mean speed of fan f's jet along its direction d_f, I_f its turbulence intensity and
g_f (3,) its gust state: a unit-variance first-order Gauss-Markov process per axis (the
first-order, Dryden-like filter of the notes) with time constant T,

    g(t + dt) = a g(t) + sqrt(1 - a^2) n,   a = exp(-dt / T),   n ~ N(0, I),

which is the exact discretisation of dg = -g / T dt + sqrt(2 / T) dW, so the stationary variance
is 1 and the lag-dt autocorrelation is a at every step size. One gust state per fan is shared by
every point: the drone (10 cm across) is small next to the jets' integral scale.
Everything is vectorised over fans and points: no Python loop runs inside a compiled step.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from cnmhe._types import Array, Float
from cnmhe.world._fan import Fan, _is_concrete, jet_profile

DEFAULT_TURBULENCE_TIME_CONSTANT = 0.1  # s: about an integral length (0.3 m) over a speed (3 m/s)


class WindField(eqx.Module):
    """Fans stacked along a leading axis F plus the gusts' time constant.

    Build with `WindField.from_fans([...])` or `WindField.calm()`; every leaf of `fans` has the
    leading axis F (position_w (F, 3), diameter (F,), ...).

    Attributes:
        fans: a Fan whose leaves are stacked along F.
        turbulence_time_constant: () T of the gust process, s (> 0).
    """

    fans: Fan
    turbulence_time_constant: Float[Array, ""]

    def __check_init__(self):
        T = self.turbulence_time_constant
        if not _is_concrete(T):
            return
        T = np.asarray(T)
        if T.shape != () or not np.isfinite(T) or T <= 0:
            raise ValueError("WindField.turbulence_time_constant must be a positive finite "
                             f"number of seconds, got {T.tolist()}")
        pos = np.shape(self.fans.position_w)
        if len(pos) != 2 or pos[1] != 3 or pos[0] < 1:
            raise ValueError("WindField.fans must be fans stacked along a leading axis F "
                             f"(position_w of shape (F, 3), F >= 1), got shape {pos}; "
                             "build the field with WindField.from_fans([...])")

    @classmethod
    def from_fans(cls, fans: Sequence[Fan],
                  turbulence_time_constant: float = DEFAULT_TURBULENCE_TIME_CONSTANT
                  ) -> WindField:
        """Stack a non-empty list of single fans (each already validated) along axis F."""
        fans = list(fans)
        if not fans or not all(isinstance(f, Fan) for f in fans):
            raise ValueError("WindField.from_fans needs a non-empty list of Fan objects, got "
                             f"{[type(f).__name__ for f in fans]}; use WindField.calm() for "
                             "no wind")
        shapes = {np.shape(f.position_w) for f in fans}
        if shapes != {(3,)}:
            raise ValueError(f"WindField.from_fans: every fan must be a single fan, got "
                             f"position_w shapes {sorted(shapes)}")
        stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *fans)
        return cls(stacked, jnp.asarray(turbulence_time_constant, dtype=jnp.float64))

    @classmethod
    def calm(cls, turbulence_time_constant: float = DEFAULT_TURBULENCE_TIME_CONSTANT
             ) -> WindField:
        """No wind: one zero-speed fan, so shapes (F = 1) stay valid downstream."""
        still = Fan(position_w=(0.0, 0.0, 0.0), direction_w=(1.0, 0.0, 0.0), diameter=1.0,
                    outlet_speed=0.0, turbulence_intensity=0.0)
        return cls.from_fans([still], turbulence_time_constant)

    @property
    def n_fans(self) -> int:
        """F, the number of stacked fans (static: read from the shape)."""
        return self.fans.position_w.shape[0]


def _profiles(field: WindField, points_w: Float[Array, "... 3"]):
    """Per-fan mean speed and eta^2 at points, both [..., F]."""
    return jet_profile(field.fans, points_w[..., None, :])


@jax.jit
def mean_wind(field: WindField, points_w: Float[Array, "... 3"]) -> Float[Array, "... 3"]:
    """Mean wind velocity (the superposed jets, no gusts) at points_w [..., 3] m, in m/s."""
    speed, _ = _profiles(field, points_w)
    return jnp.einsum("...f,fi->...i", speed, field.fans.direction_w)


def _speed_and_scale(field: WindField, points_w):
    """Per-fan mean speed U_f and rms gust speed sigma_f at points, both [..., F], m/s."""
    speed, eta2 = _profiles(field, points_w)
    fans = field.fans
    return speed, fans.turbulence_intensity * speed * (1.0 + fans.shear_gain * eta2)


@jax.jit
def gust_scale(field: WindField, points_w: Float[Array, "... 3"]) -> Float[Array, "... F"]:
    """sigma_f(p): rms gust speed of each fan at points_w [..., 3], m/s, shape [..., F]."""
    return _speed_and_scale(field, points_w)[1]


@jax.jit
def wind_at(field: WindField, gust: Float[Array, "F 3"],
            points_w: Float[Array, "... 3"]) -> Float[Array, "... 3"]:
    """Wind velocity with gusts at points_w [..., 3] m, in m/s.

    Args:
        field: the wind field (F fans).
        gust: (F, 3) unit-variance gust state of each fan (from gust_init / gust_step).
        points_w: [..., 3] points, world frame, m (for example the four rotor hubs).

    Returns:
        [..., 3] mean wind plus sum_f sigma_f(p) g_f, world frame, m/s.
    """
    speed, sigma = _speed_and_scale(field, points_w)
    return (jnp.einsum("...f,fi->...i", speed, field.fans.direction_w)
            + jnp.einsum("...f,fi->...i", sigma, gust))


@jax.jit
def gust_init(field: WindField, key: Array) -> Float[Array, "F 3"]:
    """Draw the gust state from its stationary distribution N(0, I), shape (F, 3)."""
    # drawn in float64, then in the field's float type: a seed gives the same gusts in either
    return jax.random.normal(key, (field.n_fans, 3), dtype=jnp.float64).astype(
        field.turbulence_time_constant.dtype)


def gust_step(field: WindField, gust: Float[Array, "F 3"], noise: Float[Array, "F 3"],
              dt) -> Float[Array, "F 3"]:
    """Advance the gust state by dt seconds (> 0) with the exact discretisation.

    Args:
        field: gives the time constant T (s).
        gust: (F, 3) current state.
        noise: (F, 3) standard-normal draws (the caller owns the key).
        dt: step, s (a float or a scalar array; a concrete dt <= 0 is a ValueError).

    Returns:
        (F, 3) a gust + sqrt(1 - a^2) noise with a = exp(-dt / T).
    """
    if _is_concrete(dt) and not np.all(np.asarray(dt) > 0):
        raise ValueError(f"gust_step: dt must be a positive number of seconds, got {dt!r}")
    return _gust_step(field, gust, noise, dt)


@jax.jit
def _gust_step(field, gust, noise, dt):
    ratio = dt / field.turbulence_time_constant
    a = jnp.exp(-ratio)
    # 1 - a^2 through expm1: exact for the tiny dt/T of a 500 Hz step.
    return a * gust + jnp.sqrt(-jnp.expm1(-2.0 * ratio)) * noise
