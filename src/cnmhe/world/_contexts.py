"""The paper's 13 training contexts (section "Training Data") and the fans that make them.

A context is the wind a drone meets on a straight training flight along +x world, from
TRAINING_LINE_START (0, 0.75, 0.5) m to TRAINING_LINE_END (1.5, 0.75, 0.5) m. One fan per context
sends its jet across the middle of the line (M = (0.75, 0.75, 0.5) m), so the flight goes calm ->
wind -> calm, "the drone traveling in a straight line through the wind flow". Directions are
named for the drone flying along +x (left = +y):

    left_crosswind   air moves -y   fan 0.8 m to the left (+y) of M, blowing -y
    right_crosswind  air moves +y   fan 0.8 m to the right of M, blowing +y
    headwind         air moves -x   fan ahead, 0.8 m from M along its axis, blowing back at the
                                    drone at 24 degrees to -x (from the left)
    tailwind         air moves +x   fan behind, mirrored: 24 degrees to +x (from the right)
    updraft          air moves +z   fan on the ground below M (outlet centre 0.1 m up)
    downdraft        air moves -z   fan above M, outlet centre at z = 1.3 m

A jet along the line itself would blow over the whole flight, so headwind and tailwind jets
cross the line at 24 degrees: cos 24 = 0.91 of their air motion is along -x / +x, and the line's
ends stay out of the jet (both under 6 % of the nominal speed). Every fan keeps at least 0.18 m
between its rim and the path.

Fan models (household fans; the notes give outlets of 2-5 m/s). Turbulence intensities are
assumptions, within the 10-30 % usually quoted for bladed fans:
    WEAK_FAN    D = 0.20 m, U0 = 2.0 m/s, intensity 0.10   ("low" contexts)
    STRONG_FAN  D = 0.30 m, U0 = 4.0 m/s, intensity 0.15   ("high" contexts)
Every fan sits within its potential core (1.1 m weak, 1.65 m strong) of the line, so the nominal
speeds are the outlet speeds: 2.0 m/s (low) and 4.0 m/s (high). They are stored per context in
`_NOMINAL_SPEED`, as computed from `training_field` at M; a test recomputes them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cnmhe.world._fan import Fan
from cnmhe.world._field import WindField

TRAINING_LINE_START: tuple[float, float, float] = (0.0, 0.75, 0.5)  # m
TRAINING_LINE_END: tuple[float, float, float] = (1.5, 0.75, 0.5)  # m
TRAINING_LINE_MIDDLE: tuple[float, float, float] = (0.75, 0.75, 0.5)  # m, where the jets cross
# (lo, hi) m: the line with 0.5 m of room on every side in x and y (the fans sit within it)
# and the floor to 1.5 m (the downdraft fan hangs at 1.3 m).
TRAINING_BOUNDS: tuple[tuple[float, float, float], tuple[float, float, float]] = (
    (-0.5, -0.5, 0.0), (2.0, 2.0, 1.5))

@dataclass(frozen=True)
class FanModel:
    """A fan model without a place: its outlet and jet (SI units, as `Fan`'s arguments).

    Plain floats, so that importing cnmhe creates no JAX array (the precision is chosen by
    `cnmhe.configure()`, after import); `placed` builds the `Fan`.
    """

    diameter: float
    outlet_speed: float
    turbulence_intensity: float

    def placed(self, position_w, direction_w) -> Fan:
        """This fan with its outlet centre at `position_w`, blowing along `direction_w`."""
        return Fan(position_w, direction_w, self.diameter, self.outlet_speed,
                   self.turbulence_intensity)


WEAK_FAN = FanModel(diameter=0.20, outlet_speed=2.0, turbulence_intensity=0.10)
STRONG_FAN = FanModel(diameter=0.30, outlet_speed=4.0, turbulence_intensity=0.15)

WIND_DIRECTIONS: tuple[str, ...] = (
    "left_crosswind", "right_crosswind", "headwind", "tailwind", "updraft", "downdraft")
WIND_LEVELS: tuple[str, ...] = ("low", "high")

# Nominal direction of the air's motion for each wind direction (flight along +x, left = +y).
WIND_DIR_W: dict[str, tuple[float, float, float]] = {
    "left_crosswind": (0.0, -1.0, 0.0), "right_crosswind": (0.0, 1.0, 0.0),
    "headwind": (-1.0, 0.0, 0.0), "tailwind": (1.0, 0.0, 0.0),
    "updraft": (0.0, 0.0, 1.0), "downdraft": (0.0, 0.0, -1.0),
}

_FAN_DISTANCE = 0.8  # m from M along the jet axis (horizontal jets and the downdraft)
_OBLIQUE_DEG = 24.0  # head/tailwind jets: angle to the line
_GROUND_OUTLET_Z = 0.1  # m, outlet centre of a fan lying on the floor facing up
_CEILING_OUTLET_Z = 1.3  # m, outlet centre of the fan above the line


def _jet_axis(direction: str) -> np.ndarray:
    """Unit vector the training fan blows along, for each wind direction."""
    a = np.deg2rad(_OBLIQUE_DEG)
    axes = {"headwind": (-np.cos(a), -np.sin(a), 0.0), "tailwind": (np.cos(a), np.sin(a), 0.0)}
    return np.asarray(axes.get(direction, WIND_DIR_W[direction]), dtype=float)


def _fan_position(direction: str) -> np.ndarray:
    mid = np.asarray(TRAINING_LINE_MIDDLE)
    if direction == "updraft":
        return np.array([mid[0], mid[1], _GROUND_OUTLET_Z])
    if direction == "downdraft":
        return np.array([mid[0], mid[1], _CEILING_OUTLET_Z])
    return mid - _FAN_DISTANCE * _jet_axis(direction)


# m/s at M, computed with training_field (all fans sit in their potential core: U0 exactly).
_NOMINAL_SPEED: dict[str, float] = {"low": 2.0, "high": 4.0}


@dataclass(frozen=True)
class Context:
    """One wind context of the paper (no wind, or a direction at a level).

    Attributes:
        index: position in CONTEXTS (0 = no_wind).
        name: "no_wind" or "<direction>_<level>", e.g. "left_crosswind_low".
        direction: one of WIND_DIRECTIONS, or "none" for no wind.
        level: "low", "high", or "none" for no wind.
        speed: nominal wind speed where the training line crosses the jet axis, m/s (0 calm).
        wind_dir_w: (3,) unit vector of the air's nominal motion, world frame, as a tuple
            (np.asarray it); zeros for no wind.
    """

    index: int
    name: str
    direction: str
    level: str
    speed: float
    wind_dir_w: tuple[float, float, float]


def _build_contexts() -> tuple[Context, ...]:
    out = [Context(0, "no_wind", "none", "none", 0.0, (0.0, 0.0, 0.0))]
    for direction in WIND_DIRECTIONS:
        for level in WIND_LEVELS:
            out.append(Context(len(out), f"{direction}_{level}", direction, level,
                               _NOMINAL_SPEED[level], WIND_DIR_W[direction]))
    return tuple(out)


CONTEXTS: tuple[Context, ...] = _build_contexts()
CONTEXT_NAMES: tuple[str, ...] = tuple(c.name for c in CONTEXTS)


def context_by_name(name: str) -> Context:
    """The context called `name`; ValueError listing the allowed names otherwise."""
    for ctx in CONTEXTS:
        if ctx.name == name:
            return ctx
    raise ValueError(f"unknown context {name!r}; allowed: {list(CONTEXT_NAMES)}")


def training_field(ctx: Context | str,
                   turbulence_time_constant: float | None = None) -> WindField:
    """The wind field of a training flight in context `ctx` (a Context or its name).

    One fan (WEAK_FAN for "low", STRONG_FAN for "high") placed as in the module docstring;
    WindField.calm() for no wind. `turbulence_time_constant` (s) defaults to the field's.
    """
    if isinstance(ctx, str):
        ctx = context_by_name(ctx)
    if not isinstance(ctx, Context):
        raise ValueError(f"training_field: ctx must be a Context or a name, got {ctx!r}")
    kw = {} if turbulence_time_constant is None else {
        "turbulence_time_constant": turbulence_time_constant}
    if ctx.direction == "none":
        return WindField.calm(**kw)
    if ctx.direction not in WIND_DIRECTIONS or ctx.level not in WIND_LEVELS:
        raise ValueError(f"training_field: context {ctx.name!r} has direction "
                         f"{ctx.direction!r} / level {ctx.level!r}; allowed: "
                         f"{WIND_DIRECTIONS} / {WIND_LEVELS}")
    model = WEAK_FAN if ctx.level == "low" else STRONG_FAN
    fan = model.placed(_fan_position(ctx.direction), _jet_axis(ctx.direction))
    return WindField.from_fans([fan], **kw)
