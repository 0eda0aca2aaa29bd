"""Trajectory pieces: a straight move, a hold and a figure-8, each starting and ending at rest.

Every segment has a `label` (the phase name: "rise", "hold", "side_1", "figure8", "land", ...),
a `duration` in seconds and `evaluate(tau[N]) -> (p, v, a, j)`, each [N, 3] in the world frame
(m, m/s, m/s^2, m/s^3), at local times tau in [0, duration]. Positions are stored as tuples so the
segments are immutable and hashable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cnmhe.trajectories._profile import RampProfile
from cnmhe.trajectories._validate import Point, as_point

Derivs = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


@dataclass(frozen=True)
class Hold:
    """Stay at `point` for `duration` s."""

    point: Point
    duration: float
    label: str = "hold"

    def __post_init__(self):
        if not np.isfinite(self.duration) or self.duration < 0:
            raise ValueError(f"Hold.duration must be a finite number >= 0 s, "
                             f"got {self.duration!r}")

    def evaluate(self, tau: np.ndarray) -> Derivs:
        n = np.asarray(tau).shape[0]
        return (np.tile(np.asarray(self.point), (n, 1)), np.zeros((n, 3)), np.zeros((n, 3)),
                np.zeros((n, 3)))


@dataclass(frozen=True)
class Move:
    """Straight line from `p0` to `p1` along a ramp-cruise-ramp profile (rest to rest).

    Attributes:
        p0, p1: start and end points, m (distinct).
        profile: arc-length profile; its distance must equal |p1 - p0|.
    """

    p0: Point
    p1: Point
    profile: RampProfile
    label: str = "move"

    def __post_init__(self):
        length = float(np.linalg.norm(np.subtract(self.p1, self.p0)))
        if abs(length - self.profile.distance) > 1e-9 * max(length, 1.0):
            raise ValueError(f"Move {self.label!r}: profile.distance = {self.profile.distance} "
                             f"must equal |p1 - p0| = {length}; build it with Move.at_speed")

    @classmethod
    def at_speed(cls, p0, p1, speed: float, ramp_s: float, label: str = "move") -> Move:
        """A move that cruises at `speed` m/s with ramps of `ramp_s` s (slower if too short)."""
        p0, p1 = as_point(p0, f"{label} start"), as_point(p1, f"{label} end")
        length = float(np.linalg.norm(np.subtract(p1, p0)))
        if length <= 1e-9:
            raise ValueError(f"{label}: start and end coincide at {p0}; a move needs two "
                             "distinct points")
        return cls(p0, p1, RampProfile.from_rate(length, speed, ramp_s), label)

    @property
    def duration(self) -> float:
        return self.profile.duration

    def evaluate(self, tau: np.ndarray) -> Derivs:
        p0, p1 = np.asarray(self.p0), np.asarray(self.p1)
        u = (p1 - p0) / np.linalg.norm(p1 - p0)  # unit direction of travel
        s, ds, d2s, d3s = self.profile.evaluate(tau)
        return p0 + s[:, None] * u, ds[:, None] * u, d2s[:, None] * u, d3s[:, None] * u


@dataclass(frozen=True)
class Figure8:
    """Lemniscate of Gerono in the horizontal plane, flown from and back to its centre.

    c(phi) = centre + (ax sin(phi), ay sin(2 phi), 0), phi from 0 to 2 pi * loops along a
    ramp-cruise-ramp profile, so the vehicle leaves and re-enters the centre at rest, crosses it at
    speed every half loop, and reaches |x - cx| = ax, |y - cy| = ay at the lobes' extremes.

    Attributes:
        centre: (3,) m. ax, ay: half extents along x and y, m (> 0).
        profile: phase profile in rad; its distance must be 2 pi * loops.
    """

    centre: Point
    ax: float
    ay: float
    profile: RampProfile
    label: str = "figure8"

    def __post_init__(self):
        if not (self.ax > 0 and self.ay > 0):
            raise ValueError(f"Figure8 half extents ax = {self.ax}, ay = {self.ay} must be > 0 m")

    @property
    def duration(self) -> float:
        return self.profile.duration

    def curve(self, phi: np.ndarray) -> Derivs:
        """c(phi) - centre and its first three phase derivatives, each [N, 3]."""
        z = np.zeros_like(phi)
        s1, c1, s2, c2 = np.sin(phi), np.cos(phi), np.sin(2 * phi), np.cos(2 * phi)
        ax, ay = self.ax, self.ay
        c0 = np.stack([ax * s1, ay * s2, z], axis=-1)
        d1 = np.stack([ax * c1, 2 * ay * c2, z], axis=-1)
        d2 = np.stack([-ax * s1, -4 * ay * s2, z], axis=-1)
        d3 = np.stack([-ax * c1, -8 * ay * c2, z], axis=-1)
        return c0, d1, d2, d3

    def loop_length(self, n: int = 20001) -> float:
        """Arc length of one loop, m (Simpson's rule on n points; n odd)."""
        phi = np.linspace(0.0, 2 * np.pi, n)
        speed = np.linalg.norm(self.curve(phi)[1], axis=-1)
        h = phi[1] - phi[0]
        return float(h / 3 * (speed[0] + speed[-1] + 4 * speed[1:-1:2].sum()
                              + 2 * speed[2:-1:2].sum()))

    def evaluate(self, tau: np.ndarray) -> Derivs:
        phi, w, dw, ddw = (x[:, None] for x in self.profile.evaluate(tau))
        c0, c1, c2, c3 = self.curve(phi[:, 0])
        # Chain rule for p(t) = c(phi(t)) up to the third derivative (Faa di Bruno).
        v = c1 * w
        a = c2 * w**2 + c1 * dw
        j = c3 * w**3 + 3 * c2 * w * dw + c1 * ddw
        return np.asarray(self.centre) + c0, v, a, j
