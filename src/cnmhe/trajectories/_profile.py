"""Smooth ramp-cruise-ramp time scaling s(t), rest to rest, with continuous jerk.

The rate ds/dt rises from 0 to a peak rate along the quintic smooth step
sigma(u) = 10u^3 - 15u^4 + 6u^5, holds, and falls back the same way. Because sigma' and sigma''
vanish at both ends of the ramp, s, ds/dt, d2s/dt2 and d3s/dt3 are all continuous and all three
derivatives are zero at the start and the end: segments built on this profile join each other at
rest without a jump in velocity, acceleration or jerk (the controller feeds all three forward).
With no cruise phase the rate is a smooth bump, a higher-order cousin of the minimum-jerk quintic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _smooth_step(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Integral, value, first and second derivative of sigma(u) on u in [0, 1]."""
    integral = u**4 * (2.5 - 3.0 * u + u**2)
    value = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    d1 = 30.0 * u**2 * (1.0 - u) ** 2
    d2 = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    return integral, value, d1, d2


# Peak of sigma'(u) (at u = 1/2): the peak acceleration of a ramp is PEAK_SLOPE * rate / ramp_s.
PEAK_SLOPE = 1.875


@dataclass(frozen=True)
class RampProfile:
    """A scalar path coordinate s(t) going from 0 to `distance` and stopping there.

    Attributes:
        distance: total travel of s (m for straight moves, rad for a curve's phase), > 0.
        rate: peak ds/dt during the cruise (units of s per second), > 0.
        ramp_s: duration of each of the two ramps, s, > 0.
    Build it with `RampProfile.from_rate`, which lowers the rate when the distance is too short to
    reach it, so the two ramps always fit.
    """

    distance: float
    rate: float
    ramp_s: float

    def __post_init__(self):
        for field in ("distance", "rate", "ramp_s"):
            value = getattr(self, field)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"RampProfile.{field} must be a positive finite number, "
                                 f"got {value!r}")
        if self.distance < self.rate * self.ramp_s * (1.0 - 1e-12):
            raise ValueError(f"RampProfile: distance = {self.distance} is shorter than the two "
                             f"ramps need (rate * ramp_s = {self.rate * self.ramp_s}); "
                             "build it with RampProfile.from_rate")

    @classmethod
    def from_rate(cls, distance: float, rate: float, ramp_s: float) -> RampProfile:
        """Profile reaching `rate`, or the largest rate the two ramps allow on a short distance."""
        # Each ramp covers rate * ramp_s / 2, so a distance below rate * ramp_s cannot cruise:
        # lower the rate (which also lowers the acceleration) rather than steepen the ramps.
        return cls(float(distance), float(min(rate, distance / ramp_s)), float(ramp_s))

    @property
    def cruise_s(self) -> float:
        """Time at the constant peak rate, s."""
        return max(self.distance / self.rate - self.ramp_s, 0.0)

    @property
    def duration(self) -> float:
        """Total time, s: two ramps plus the cruise (equals ramp_s + distance / rate)."""
        return 2.0 * self.ramp_s + self.cruise_s

    def evaluate(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """s and its first three time derivatives at local times tau [N] (clipped to the profile).

        Returns:
            (s, ds, d2s, d3s), each [N].
        """
        tau = np.clip(np.asarray(tau, dtype=float), 0.0, self.duration)
        V, tr, T = self.rate, self.ramp_s, self.duration
        s, ds, d2s, d3s = (np.zeros_like(tau) for _ in range(4))

        up = tau < tr
        integral, value, d1, d2 = _smooth_step(tau[up] / tr)
        s[up], ds[up], d2s[up], d3s[up] = V * tr * integral, V * value, V * d1 / tr, V * d2 / tr**2

        cruise = (tau >= tr) & (tau <= T - tr)
        s[cruise] = 0.5 * V * tr + V * (tau[cruise] - tr)
        ds[cruise] = V

        # The down ramp mirrors the up ramp in time: s(t) = distance - s_up(T - t).
        down = tau > np.maximum(T - tr, tr)
        integral, value, d1, d2 = _smooth_step((T - tau[down]) / tr)
        s[down] = self.distance - V * tr * integral
        ds[down], d2s[down], d3s[down] = V * value, -V * d1 / tr, V * d2 / tr**2
        return s, ds, d2s, d3s
