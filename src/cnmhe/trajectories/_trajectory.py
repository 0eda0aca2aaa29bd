"""A reference trajectory: segments laid end to end, sampled in NumPy, checked against limits."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from cnmhe.dynamics import GRAVITY, VehicleParams
from cnmhe.trajectories._reference import Reference
from cnmhe.trajectories._segments import Figure8, Hold, Move
from cnmhe.trajectories._validate import as_bounds, check_range

TRAJECTORIES: tuple[str, ...] = ("hover", "square", "figure8", "line")
Kind = Literal["hover", "square", "figure8", "line", "custom"]
Segment = Hold | Move | Figure8

_JOIN_TOL = 1e-9  # m (and m/s, ...): segments must meet exactly, up to rounding


def _fmt(x) -> str:
    return "(" + ", ".join(f"{float(c):.3f}" for c in np.ravel(x)) + ")"


@dataclass(frozen=True)
class Trajectory:
    """A reference trajectory: segments flown one after the other, with a constant yaw.

    Attributes:
        name: label, e.g. "hover_c2".
        kind: one of TRAJECTORIES, or "custom".
        segments: the pieces in order; each must start where the last one ended, with the same
            velocity, acceleration and jerk (the built-in pieces all join at rest).
        yaw: constant yaw angle, rad.
    Built in NumPy, once, before anything is compiled: the simulator samples it on its grid.
    """

    name: str
    kind: Kind
    segments: tuple[Segment, ...]
    yaw: float = 0.0

    def __post_init__(self):
        if self.kind not in (*TRAJECTORIES, "custom"):
            raise ValueError(f"Trajectory.kind = {self.kind!r}; allowed: "
                             f"{(*TRAJECTORIES, 'custom')}")
        if len(self.segments) == 0:
            raise ValueError(f"Trajectory {self.name!r}: segments is empty; give at least one")
        check_range("Trajectory.yaw", self.yaw, -np.pi, np.pi, low_open=False)
        for k in range(1, len(self.segments)):
            prev, nxt = self.segments[k - 1], self.segments[k]
            end = prev.evaluate(np.array([prev.duration]))
            start = nxt.evaluate(np.array([0.0]))
            for what, e, s in zip(("position", "velocity", "acceleration", "jerk"), end, start,
                                  strict=True):
                if np.max(np.abs(e - s)) > _JOIN_TOL:
                    raise ValueError(f"Trajectory {self.name!r}: segment {k} ({nxt.label}) "
                                     f"starts with {what} {_fmt(s)} but segment {k - 1} "
                                     f"({prev.label}) ends with {_fmt(e)}; make them meet")

    @property
    def starts(self) -> np.ndarray:
        """[S] start time of each segment, s."""
        return np.concatenate([[0.0], np.cumsum([s.duration for s in self.segments])[:-1]])

    @property
    def duration(self) -> float:
        """Total time, s."""
        return float(sum(s.duration for s in self.segments))

    @property
    def phases(self) -> tuple[tuple[str, float, float], ...]:
        """(label, t_start, t_end) of every segment, s."""
        return tuple((seg.label, float(t0), float(t0 + seg.duration))
                     for seg, t0 in zip(self.segments, self.starts, strict=True))

    @property
    def start(self) -> np.ndarray:
        """(3,) position at t = 0, m."""
        return self.segments[0].evaluate(np.array([0.0]))[0][0]

    def times(self, dt: float) -> np.ndarray:
        """[T] grid 0, dt, 2 dt, ... covering [0, duration] (the last point at or past the end)."""
        check_range("dt", dt, 0.0, np.inf, high_open=True)
        return np.arange(int(np.ceil(self.duration / dt - 1e-9)) + 1) * dt

    def sample(self, t) -> Reference:
        """Reference at times t [...] s (NumPy float64).

        t is clipped to [0, duration]: before 0 the reference is the start point at rest, after
        the end it holds the last point with zero velocity, acceleration and jerk.

        Returns:
            Reference with p, v, a, j [..., 3] and yaw, yaw_rate [...].
        """
        t = np.asarray(t, dtype=float)
        if not np.all(np.isfinite(t)):
            raise ValueError(f"Trajectory.sample: t must be finite, got {t[~np.isfinite(t)][:3]}")
        flat = t.reshape(-1)
        tc = np.clip(flat, 0.0, self.duration)
        starts = self.starts
        which = np.clip(np.searchsorted(starts, tc, side="right") - 1, 0, len(starts) - 1)
        out = [np.zeros((flat.size, 3)) for _ in range(4)]
        for k, seg in enumerate(self.segments):
            mask = which == k
            if np.any(mask):
                for arr, value in zip(out, seg.evaluate(tc[mask] - starts[k]), strict=True):
                    arr[mask] = value
        past = flat > self.duration
        for arr in out[1:]:
            arr[past] = 0.0
        p, v, a, j = (arr.reshape(*t.shape, 3) for arr in out)
        return Reference(p, v, a, j, np.full(t.shape, self.yaw), np.zeros(t.shape))

    def check(self, bounds_lo, bounds_hi, params: VehicleParams, margin: float = 0.0, *,
              dt: float = 0.005, thrust_fraction: float = 0.7,
              max_tilt_deg: float = 35.0) -> None:
        """Raise ValueError if the trajectory leaves the space or asks too much of the vehicle.

        Samples every dt s and at every segment join. The walls and the ceiling must be at least
        `margin` m away; the floor only has to be respected (take-off and landing touch it). The
        thrust |m (a + g e3)| must stay within thrust_fraction of 4 thrust_max, and the tilt of
        a + g e3 from the vertical (the thrust direction) within max_tilt_deg degrees.
        """
        lo, hi = as_bounds(bounds_lo, bounds_hi)
        margin = check_range("margin", margin, 0.0, np.inf, low_open=False, high_open=True)
        check_range("thrust_fraction", thrust_fraction, 0.0, 1.0)
        check_range("max_tilt_deg", max_tilt_deg, 0.0, 90.0, high_open=True)
        t = np.union1d(self.times(dt), np.append(self.starts, self.duration))
        t = t[t <= self.duration]
        ref = self.sample(t)

        lo_m = lo + np.array([margin, margin, 0.0])
        hi_m = hi - margin
        outside = np.any((ref.p < lo_m - 1e-9) | (ref.p > hi_m + 1e-9), axis=-1)
        if np.any(outside):
            i = int(np.argmax(outside))
            raise ValueError(f"trajectory {self.name!r} leaves the flight space at t = "
                             f"{t[i]:.3f} s: p = {_fmt(ref.p[i])} m is outside bounds_lo = "
                             f"{_fmt(lo)}, bounds_hi = {_fmt(hi)} with margin = {margin} m "
                             "(the floor excluded); fix: move or shrink the trajectory")

        f_w = params.mass * (ref.a + np.array([0.0, 0.0, GRAVITY]))  # thrust vector needed, N
        thrust = np.linalg.norm(f_w, axis=-1)
        limit = thrust_fraction * 4.0 * params.thrust_max
        if np.any(thrust > limit):
            i = int(np.argmax(thrust))
            raise ValueError(f"trajectory {self.name!r} needs thrust {thrust[i]:.3f} N at t = "
                             f"{t[i]:.3f} s, above the limit thrust_fraction * 4 thrust_max = "
                             f"{thrust_fraction} * 4 * {params.thrust_max} = {limit:.3f} N; "
                             "fix: lower the speed or lengthen the ramps (ramp_s)")
        tilt = np.degrees(np.arccos(np.clip(f_w[:, 2] / np.maximum(thrust, 1e-12), -1.0, 1.0)))
        if np.any(tilt > max_tilt_deg):
            i = int(np.argmax(tilt))
            raise ValueError(f"trajectory {self.name!r} needs a tilt of {tilt[i]:.1f} deg at "
                             f"t = {t[i]:.3f} s, above max_tilt_deg = {max_tilt_deg} deg; "
                             "fix: lower the speed or lengthen the ramps (ramp_s)")
