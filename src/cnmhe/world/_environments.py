"""The paper's three test environments (figure "3D illustration of our three test environments").

Each is a 1.5 m x 1.5 m x 1 m flight space, bounds (0, 0, 0)..(1.5, 1.5, 1.0) m, with the strong
and the weak fan (STRONG_FAN, WEAK_FAN of _contexts.py) outside it or at its edge. Directions
below are for a drone flying along +x (left = +y); quadrants are numbered
0 (x<0.75, y<0.75), 1 (x>=0.75, y<0.75), 2 (x>=0.75, y>=0.75), 3 (x<0.75, y>=0.75).

    One    both fans on 0.5 m boxes (outlet centre 0.5 m + radius), blowing horizontally:
           strong fan 0.1 m outside the x = 0 side at y = 0.375, blowing +x along quadrants
           0 and 1 (tailwind); weak fan 0.1 m outside the y = 1.5 side at x = 0.375, blowing
           -y down quadrant 3 into quadrant 0 (left crosswind). Quadrant 2 is calm.
    Two    as one, turned: strong fan 0.1 m outside the y = 0 side at x = 1.125, blowing +y up
           quadrants 1 and 2 (right crosswind); weak fan 0.1 m outside the x = 1.5 side at
           y = 1.125, blowing -x along quadrant 2 into quadrant 3 (headwind). Quadrant 0 calm.
    Three  weak fan on the ground at the (1.5, 0) corner (outlet centre 0.15 m up) and strong
           fan on a 0.8 m box at the (0, 1.5) corner (outlet centre 0.95 m up), each aimed
           along the space's diagonal and tilted 45 degrees: the ground fan up, the box fan down.
           Their jets cross the 0.5 m plane in quadrant 1 (updraft) and quadrant 3 (downdraft);
           aiming along the diagonal keeps the vertical component (0.71 of the speed) above
           either horizontal one (0.5). Quadrants 0 and 2 are calm.

Quadrant labels: the context a drone flying along +x meets in each quadrant, derived once from
the field (`derive_quadrant_contexts` at z = 0.5 m, low/high split halfway between the two
fans' peak speeds there) and frozen below; a test re-derives them.

Note on levels: on the 0.5 m boxes the drone at 0.5 m flies on the jets' lower lip line
(r = r_half), where the model gives half the centreline speed: about 1 m/s (weak) and 2 m/s
(strong) in environments one and two, against 2 and 4 m/s in the tilted jets of environment
three and on the training line. "low"/"high" therefore name the fan, as in the paper's figure.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from cnmhe._types import Array, Float, Int
from cnmhe.world._contexts import STRONG_FAN, WEAK_FAN
from cnmhe.world._field import WindField

BOUNDS_LO: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m
BOUNDS_HI: tuple[float, float, float] = (1.5, 1.5, 1.0)  # m
_BOX = 0.5  # m, box height in environments one and two
_TALL_BOX = 0.8  # m, box height of the strong fan in environment three
_GROUND_OUTLET_Z = 0.15  # m, outlet centre of the tilted fan standing on the floor
_OUTSIDE = 0.1  # m, how far the box fans stand outside the space
_S45 = float(np.sqrt(0.5))


@dataclass(frozen=True, eq=False)
class Environment:
    """One test environment.

    Attributes:
        index: 1, 2 or 3.
        name: "env1", "env2", "env3".
        bounds_lo, bounds_hi: (3,) corners of the flight space, m (tuples; np.asarray them).
        field: its WindField (strong fan first, then weak fan), built on first use, so that
            importing cnmhe creates no JAX array (`cnmhe.configure()` picks the precision).
        quadrant_contexts: four CONTEXTS indices in quadrant order (x<mid,y<mid),
            (x>=mid,y<mid), (x>=mid,y>=mid), (x<mid,y>=mid).
        fans_description: where the fans stand, in words.
    """

    index: int
    name: str
    bounds_lo: tuple[float, float, float]
    bounds_hi: tuple[float, float, float]
    quadrant_contexts: tuple[int, int, int, int]
    fans_description: str

    @property
    def field(self) -> WindField:
        return _field(self.index)


def _box_z(fan) -> float:
    return _BOX + 0.5 * float(fan.diameter)


def _env1() -> WindField:
    strong = STRONG_FAN.placed((-_OUTSIDE, 0.375, _box_z(STRONG_FAN)), (1.0, 0.0, 0.0))
    weak = WEAK_FAN.placed((0.375, 1.5 + _OUTSIDE, _box_z(WEAK_FAN)), (0.0, -1.0, 0.0))
    return WindField.from_fans([strong, weak])


def _env2() -> WindField:
    strong = STRONG_FAN.placed((1.125, -_OUTSIDE, _box_z(STRONG_FAN)), (0.0, 1.0, 0.0))
    weak = WEAK_FAN.placed((1.5 + _OUTSIDE, 1.125, _box_z(WEAK_FAN)), (-1.0, 0.0, 0.0))
    return WindField.from_fans([strong, weak])


def _env3() -> WindField:
    strong = STRONG_FAN.placed((0.0, 1.5, _TALL_BOX + 0.5 * float(STRONG_FAN.diameter)),
                               (0.5, -0.5, -_S45))
    weak = WEAK_FAN.placed((1.5, 0.0, _GROUND_OUTLET_Z), (-0.5, 0.5, _S45))
    return WindField.from_fans([strong, weak])


# Frozen from derive_quadrant_contexts (see the module docstring; tests re-derive them).
QUADRANT_CONTEXTS: dict[int, tuple[int, int, int, int]] = {
    1: (8, 8, 0, 1),  # tailwind_high, tailwind_high, no_wind, left_crosswind_low
    2: (0, 4, 4, 5),  # no_wind, right_crosswind_high, right_crosswind_high, headwind_low
    3: (0, 9, 0, 12),  # no_wind, updraft_low, no_wind, downdraft_high
}
_LAYOUTS = {1: _env1, 2: _env2, 3: _env3}
_DESCRIPTIONS = {
    1: "strong fan on a 0.5 m box outside the x=0 side at y=0.375 m blowing +x; weak fan on a "
       "0.5 m box outside the y=1.5 side at x=0.375 m blowing -y",
    2: "strong fan on a 0.5 m box outside the y=0 side at x=1.125 m blowing +y; weak fan on a "
       "0.5 m box outside the x=1.5 side at y=1.125 m blowing -x",
    3: "strong fan on a 0.8 m box at the (0, 1.5) corner aimed along the diagonal, 45 deg "
       "down; weak fan on the ground at the (1.5, 0) corner aimed along the diagonal, 45 deg up",
}


@functools.cache
def _field(n: int) -> WindField:
    return _LAYOUTS[n]()


def _build(n: int) -> Environment:
    return Environment(n, f"env{n}", BOUNDS_LO, BOUNDS_HI, QUADRANT_CONTEXTS[n],
                       _DESCRIPTIONS[n])


ENVIRONMENTS: tuple[Environment, ...] = tuple(_build(n) for n in sorted(_LAYOUTS))


def environment(n: int) -> Environment:
    """Test environment number n (1, 2 or 3); ValueError otherwise."""
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n not in _LAYOUTS:
        raise ValueError(f"unknown environment {n!r}; allowed: {sorted(_LAYOUTS)}")
    return ENVIRONMENTS[n - 1]


def quadrant_at(env: Environment, p_w: Float[Array, "... 3"]) -> Int[Array, "..."]:
    """Quadrant (0..3, order as `quadrant_contexts`) of points p_w [..., 3] m; jit friendly.

    Points outside the space get the quadrant of their (x, y) relative to the space's middle.
    """
    mid = 0.5 * (np.asarray(env.bounds_lo) + np.asarray(env.bounds_hi))
    east = p_w[..., 0] >= mid[0]
    north = p_w[..., 1] >= mid[1]
    return jnp.where(north, jnp.where(east, 2, 3), jnp.where(east, 1, 0))


def context_at(env: Environment, p_w: Float[Array, "... 3"]) -> Int[Array, "..."]:
    """CONTEXTS index a drone at p_w [..., 3] m meets (its quadrant's label); jit friendly."""
    return jnp.asarray(env.quadrant_contexts)[quadrant_at(env, p_w)]
