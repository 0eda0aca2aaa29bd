"""A fan as a round turbulent free jet: the mean speed field and where its turbulence lives.

Model (axial distance x along the jet axis from the outlet centre, radial distance r from the
axis, outlet diameter D, outlet speed U0):

    core length      L_c = core_diameters * D                       (potential core, 5-6 D)
    virtual origin   x0  = L_c - B D        (so that B U0 D / (x - x0) = U0 at x = L_c)
    centreline       U_c(x) = U0                      for x <= L_c
                     U_c(x) = B U0 D / (x - x0)       for x >  L_c  (the 1/x decay of a round jet)
    half-width       r_half(x) = max(D / 2, S (x - x0))   (near field: about the fan's radius)
    radial profile   U(x, r) = U_c(x) exp(-ln2 (r / r_half)^2)
    onset            U is multiplied by a C1 smoothstep in x from 0 at the outlet plane (x <= 0,
                     behind the fan: no wind) to 1 at x = D / 4, instead of a jump.

The decay constant B (5.8-6.1) and the spreading rate S (about 0.094) of the self-similar far
field are those of Hussein, Capp and George (1994, J. Fluid Mech. 258) and Pope, "Turbulent
Flows" (2000), section 5.1 (round jet). The potential-core length of about 5-6 D is the classic
near-field result quoted there. The mean velocity points along the jet axis; the small radial
(entrainment) velocity is left out.

Turbulence: the shear layer at the jet edge is where the velocity fluctuations are strongest
relative to the local mean. In the self-similar jet the axial rms velocity stays near a quarter
of the centreline speed out to about the half-width while the mean speed halves there (Hussein
et al. 1994), so the local intensity roughly doubles at r = r_half. We model the rms gust speed
as turbulence_intensity * U(x, r) * (1 + shear_gain * (r / r_half)^2), which keeps that ratio
with shear_gain = 1 and still vanishes far from the jet.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.core
import jax.numpy as jnp
import numpy as np

from cnmhe._types import Array, ArrayLike, Float, as_float

_LN2 = float(np.log(2.0))
_ONSET_DIAMETERS = 0.25  # length of the smooth onset in front of the outlet, in diameters


def _is_concrete(x) -> bool:
    """False for tracers: a Fan rebuilt inside jit/vmap is not re-validated."""
    return not isinstance(x, jax.core.Tracer)


class Fan(eqx.Module):
    """One fan: a round turbulent free jet (see the module docstring for the formulas).

    Build with Fan(position_w, direction_w, diameter, outlet_speed, turbulence_intensity=0.1,
    core_diameters=5.5, decay_B=5.9, spread_S=0.094, shear_gain=1.0) (SI units); direction_w
    may have any non-zero length. Python-side construction is validated (ValueError naming the
    field); a Fan built from traced values inside jit is not. Every attribute is an array leaf,
    so fans stack along a leading axis F (see WindField).

    Attributes:
        position_w: (3,) outlet centre, world frame, m.
        direction_w: (3,) unit vector the air moves along (normalised on construction).
        diameter: () outlet diameter D, m (> 0).
        outlet_speed: () U0, m/s (>= 0; zero gives a calm fan).
        turbulence_intensity: () rms gust speed as a fraction of the local mean speed (>= 0).
        core_diameters: () potential-core length in diameters (default 5.5).
        decay_B: () centreline decay constant B (default 5.9).
        spread_S: () half-width spreading rate S (default 0.094).
        shear_gain: () extra turbulence weight in the shear layer (default 1.0, see above).
    """

    position_w: Float[Array, "3"]
    direction_w: Float[Array, "3"]
    diameter: Float[Array, ""]
    outlet_speed: Float[Array, ""]
    turbulence_intensity: Float[Array, ""]
    core_diameters: Float[Array, ""]
    decay_B: Float[Array, ""]
    spread_S: Float[Array, ""]
    shear_gain: Float[Array, ""]

    def __init__(self, position_w, direction_w, diameter: ArrayLike, outlet_speed: ArrayLike,
                 turbulence_intensity: ArrayLike = 0.1, core_diameters: ArrayLike = 5.5,
                 decay_B: ArrayLike = 5.9, spread_S: ArrayLike = 0.094,
                 shear_gain: ArrayLike = 1.0):
        position = as_float(position_w)
        direction = as_float(direction_w)
        if _is_concrete(direction):
            d = np.asarray(direction)
            norm = float(np.linalg.norm(d)) if d.shape == (3,) else float("nan")
            if d.shape != (3,) or not np.isfinite(norm) or norm < 1e-9:
                raise ValueError("Fan.direction_w must be a finite non-zero 3-vector (it is "
                                 f"normalised to a unit vector), got {d.tolist()}")
        direction = direction / jnp.linalg.norm(direction)
        self.position_w = position
        self.direction_w = direction
        self.diameter = as_float(diameter)
        self.outlet_speed = as_float(outlet_speed)
        self.turbulence_intensity = as_float(turbulence_intensity)
        self.core_diameters = as_float(core_diameters)
        self.decay_B = as_float(decay_B)
        self.spread_S = as_float(spread_S)
        self.shear_gain = as_float(shear_gain)

    def __check_init__(self):
        if not _is_concrete(self.position_w):
            return
        p = np.asarray(self.position_w)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"Fan.position_w must be a finite 3-vector (m), got {p.tolist()}")
        positive = {"diameter": self.diameter, "core_diameters": self.core_diameters,
                    "decay_B": self.decay_B, "spread_S": self.spread_S}
        non_negative = {"outlet_speed": self.outlet_speed,
                        "turbulence_intensity": self.turbulence_intensity,
                        "shear_gain": self.shear_gain}
        for name, value in positive.items():
            v = np.asarray(value)
            if v.shape != () or not np.isfinite(v) or v <= 0:
                raise ValueError(f"Fan.{name} must be a positive finite number, got {v.tolist()}")
        for name, value in non_negative.items():
            v = np.asarray(value)
            if v.shape != () or not np.isfinite(v) or v < 0:
                raise ValueError(f"Fan.{name} must be a non-negative finite number, "
                                 f"got {v.tolist()}")

    def placed(self, position_w, direction_w) -> Fan:
        """The same fan model moved to a new outlet centre and pointed along a new direction."""
        return Fan(position_w, direction_w, self.diameter, self.outlet_speed,
                   self.turbulence_intensity, self.core_diameters, self.decay_B, self.spread_S,
                   self.shear_gain)

    @property
    def core_length(self) -> Float[Array, "*F"]:
        """Potential-core length L_c = core_diameters * D, m."""
        return self.core_diameters * self.diameter

    @property
    def virtual_origin(self) -> Float[Array, "*F"]:
        """x0 = L_c - B D, m: where the far-field 1/x decay would diverge."""
        return self.core_length - self.decay_B * self.diameter


@jax.jit
def centreline_speed(fan: Fan, x: Float[Array, "..."]) -> Float[Array, "..."]:
    """U_c(x), m/s, at axial distance x (m) from the outlet, without the onset factor.

    Constant U0 in the potential core, B U0 D / (x - x0) beyond it; the two pieces meet at
    x = L_c by the choice of x0. Clamping x at L_c keeps the denominator positive (>= B D) on
    both branches, so values and gradients stay finite everywhere.
    """
    x_far = jnp.maximum(x, fan.core_length)
    return fan.decay_B * fan.outlet_speed * fan.diameter / (x_far - fan.virtual_origin)


@jax.jit
def half_width(fan: Fan, x: Float[Array, "..."]) -> Float[Array, "..."]:
    """r_half(x) = max(D/2, S (x - x0)), m: radius where the speed is half the centreline's."""
    return jnp.maximum(0.5 * fan.diameter, fan.spread_S * (x - fan.virtual_origin))


@jax.jit
def jet_profile(fan: Fan, points_w: Float[Array, "... 3"]
                ) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
    """Mean jet speed and the squared normalised radius at points.

    Args:
        fan: one fan, or fans stacked along F; then points_w must broadcast as [..., F, 3].
        points_w: [..., 3] points, world frame, m.

    Returns:
        speed: [...] mean speed U(x, r) along the fan's direction, m/s (zero behind the fan).
        eta2: [...] (r / r_half)^2, used to weight the turbulence of the shear layer.
    """
    rel = points_w - fan.position_w
    x = jnp.sum(rel * fan.direction_w, axis=-1)
    # r^2 from Pythagoras, not from a norm: no sqrt, so the gradient is finite on the axis.
    r2 = jnp.maximum(jnp.sum(rel * rel, axis=-1) - x * x, 0.0)
    eta2 = r2 / half_width(fan, x) ** 2
    t = jnp.clip(x / (_ONSET_DIAMETERS * fan.diameter), 0.0, 1.0)
    onset = t * t * (3.0 - 2.0 * t)
    return onset * centreline_speed(fan, x) * jnp.exp(-_LN2 * eta2), eta2


@jax.jit
def jet_speed(fan: Fan, points_w: Float[Array, "... 3"]) -> Float[Array, "..."]:
    """Mean speed of one fan's jet at points_w [..., 3] (m), m/s; see `jet_profile`."""
    return jet_profile(fan, points_w)[0]
