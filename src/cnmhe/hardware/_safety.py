"""The safety limits of a flight over a link, checked at the boundary when they are built."""

from __future__ import annotations

import math
from dataclasses import dataclass


class FlightRefused(ValueError):
    """The vehicle is not fit to take off (its battery, no state); the message says the fix."""


@dataclass(frozen=True)
class Safety:
    """What the off-board loop enforces (docs/hardware.md).

    Attributes:
        min_battery_v: below this battery voltage before take-off the flight is refused, V
            (a Crazyflie 2.1's 1-cell LiPo: 3.7 V is about 30 % charge at rest).
        fence_margin_m: the geofence is the flight space grown by this margin, m; a state
            outside it lands the vehicle.
        state_timeout_s: no state packet for this long holds the last setpoint, then lands, s.
        hold_s: how long that hold lasts before the landing, s.
        max_tilt_deg: a tilt beyond this stops the motors at once, degrees.
        land_speed_m_s: descent speed of a landing, m/s (its duration: height / speed, at
            least 1 s).
        settle_s: time on the floor after a landing before the motors stop, s.
    """

    min_battery_v: float = 3.7
    fence_margin_m: float = 0.3
    state_timeout_s: float = 0.2
    hold_s: float = 0.5
    max_tilt_deg: float = 60.0
    land_speed_m_s: float = 0.25
    settle_s: float = 0.5

    def __post_init__(self):
        checks = {"min_battery_v": (0.0, 5.0), "fence_margin_m": (0.0, 5.0),
                  "state_timeout_s": (0.02, 5.0), "hold_s": (0.0, 10.0),
                  "max_tilt_deg": (5.0, 179.0), "land_speed_m_s": (0.05, 2.0),
                  "settle_s": (0.0, 10.0)}
        for name, (lo, hi) in checks.items():
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"Safety.{name} = {v!r}; give a number in [{lo}, {hi}]")

    def land_duration_s(self, height_m: float) -> float:
        """How long a landing from `height_m` above the floor takes, s."""
        return max(1.0, max(height_m, 0.0) / self.land_speed_m_s)

    def check_battery(self, vbat: float) -> None:
        """Refuse a take-off on a low battery (FlightRefused names the limit and the fix)."""
        if not vbat >= self.min_battery_v:
            raise FlightRefused(f"battery {vbat:.2f} V is below the take-off limit "
                                f"{self.min_battery_v:.2f} V (--min-battery): charge or "
                                "swap the battery")
