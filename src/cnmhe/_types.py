"""Shared array aliases (jaxtyping) so signatures can name their axes once, and `as_float`."""

import jax.numpy as jnp
from jax.typing import ArrayLike
from jaxtyping import Array, Bool, Float, Int

Scalar = Float[Array, ""]
Vec3 = Float[Array, "3"]
Vec4 = Float[Array, "4"]
Quat = Float[Array, "4"]  # (w, x, y, z), body to world
Mat3 = Float[Array, "3 3"]


def as_float(x: ArrayLike) -> Array:
    """`x` as a JAX array of the default float type (float64 after `cnmhe.configure()`)."""
    return jnp.asarray(x, dtype=float)

__all__ = ["Array", "ArrayLike", "Bool", "Float", "Int", "Scalar", "Vec3", "Vec4", "Quat", "Mat3",
           "as_float"]
