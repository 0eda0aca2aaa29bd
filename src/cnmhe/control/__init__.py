"""Low-level control: the disturbance-aware Lee geometric controller and the mixer.

Nothing here imports the simulator: the same code runs in simulation, on logs and on hardware.
"""

from cnmhe.control._gains import LeeGains
from cnmhe.control._lee import (
    FREE_FALL_FRACTION,
    attitude_error,
    commanded_rotation,
    commanded_rotation_and_rate,
    lee_control,
)
from cnmhe.control._mixer import mix, thrust_to_omega
from cnmhe.control._setpoint import Setpoint

__all__ = [
    "FREE_FALL_FRACTION", "LeeGains", "Setpoint", "attitude_error", "commanded_rotation",
    "commanded_rotation_and_rate", "lee_control", "mix", "thrust_to_omega",
]
