"""Reference trajectories: hover, square, figure-8 and the straight training line.

Built and sampled in NumPy before compilation; `Trajectory.sample(t)` gives a `Reference` with
position, velocity, acceleration and jerk (all continuous) and a constant yaw.
"""

from cnmhe.trajectories._library import (
    DEFAULT_BOUNDS_HI,
    DEFAULT_BOUNDS_LO,
    MAX_SPEED,
    TRAINING_LINE_END,
    TRAINING_LINE_START,
    figure8,
    hover,
    line,
    make_trajectory,
    square,
)
from cnmhe.trajectories._profile import RampProfile
from cnmhe.trajectories._reference import Reference
from cnmhe.trajectories._route import cross
from cnmhe.trajectories._segments import Figure8, Hold, Move
from cnmhe.trajectories._trajectory import TRAJECTORIES, Trajectory

__all__ = [
    "DEFAULT_BOUNDS_HI", "DEFAULT_BOUNDS_LO", "MAX_SPEED", "TRAINING_LINE_END",
    "TRAINING_LINE_START", "TRAJECTORIES", "Figure8", "Hold", "Move", "RampProfile", "Reference",
    "Trajectory", "figure8", "hover", "line", "make_trajectory", "square",
    "cross",
]
