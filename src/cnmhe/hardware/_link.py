"""The off-board side's view of a vehicle: state packets in, setpoints out, and the few
manoeuvres the vehicle flies on its own (take-off, landing, stop).

Two links implement it: `SimCrazyflie` (URI ``sim://``: this project's plant, sensors, on-board
EKF and Lee controller behind a radio with latency and loss, stepped frame by frame, faster than
real time) and `CflibLink` (``radio://...``: a real Crazyflie through cflib, an optional extra).
The off-board loop (`fly_over_link`) only ever talks to this protocol.
"""

from __future__ import annotations

from typing import Literal, NamedTuple, Protocol, runtime_checkable

import jax
import numpy as np

from cnmhe.hardware._attitude import AttitudeSetpoint
from cnmhe.sim import Uplink

# A field of a packet: NumPy on the host, or a JAX array as a simulated link hands it over.
Arr = np.ndarray | jax.Array

SIM_SCHEME = "sim"
CFLIB_SCHEMES = ("radio", "usb", "udp", "debug")

# What the off-board loop sends each frame: "full_state" (position, velocity, acceleration
# feed-forward a_ref - F_hat / m, yaw; the on-board controller closes the loops) or "attitude"
# (roll, pitch, yaw rate and thrust of this project's Lee controller, run off board).
SetpointKind = Literal["full_state", "attitude"]
SETPOINT_KINDS: tuple[str, ...] = ("full_state", "attitude")


class StatePacket(NamedTuple):
    """One state packet from the vehicle (NumPy, SI units, the project's frames).

    Attributes:
        t: the vehicle's clock, s.
        p_w, v_w: (3,) position (m) and velocity (m/s) of the vehicle's own estimator, world.
        q_wb: (4,) attitude (w, x, y, z), body to world.
        omega_b: (3,) body rate (gyro), rad/s.
        f: collective thrust commanded over the last frame, N.
        M_b: (3,) body moment commanded over the last frame, N m.
    """

    t: float | Arr
    p_w: Arr
    v_w: Arr
    q_wb: Arr
    omega_b: Arr
    f: float | Arr
    M_b: Arr


@runtime_checkable
class VehicleLink(Protocol):
    """A vehicle behind a radio, as the off-board loop sees it.

    The loop calls, once per 50 Hz frame: `latest_state()` (the newest packet that arrived since
    the last call, None when none did), then `send_setpoint(up)` or, on the attitude path,
    `send_attitude(att)` (or nothing while the vehicle flies a manoeuvre of its own), then
    `wait_frame()`, which returns at the next frame (a real link sleeps until the frame's
    deadline; the simulated one advances its world one frame).
    """

    uri: str
    frame_dt: float

    def connect(self) -> None:
        """Open the link and start the state stream; raises ConnectionError when it cannot."""
        ...

    def close(self) -> None:
        """Stop the streams and close the link (idempotent)."""
        ...

    def battery_v(self) -> float:
        """The battery voltage, V."""
        ...

    def link_quality(self) -> float:
        """Fraction in [0, 1] of the recent state packets that arrived."""
        ...

    def latest_state(self) -> StatePacket | None:
        """The newest state packet since the last call, or None when none arrived."""
        ...

    def send_setpoint(self, up: Uplink) -> None:
        """Send one full-state setpoint (the closed loop's uplink packet, see `sim.command`)."""
        ...

    def send_attitude(self, att: AttitudeSetpoint) -> None:
        """Send one attitude-and-thrust setpoint (the legacy roll, pitch, yaw rate, thrust)."""
        ...

    def take_off(self, height_m: float, duration_s: float) -> None:
        """Start the vehicle's own take-off to `height_m` (absolute z) over `duration_s`."""
        ...

    def land(self, floor_z: float, duration_s: float) -> None:
        """Start the vehicle's own landing to `floor_z` from where it is, over `duration_s`;
        the motors keep turning until `stop()`."""
        ...

    def stop(self) -> None:
        """Stop the motors now."""
        ...

    def wait_frame(self) -> None:
        """Return at the start of the next 50 Hz frame."""
        ...

    def check(self) -> list[tuple[str, bool, str]]:
        """(item, ok, detail) of what a flight needs: log variables, positioning deck,
        estimator, battery (`cnmhe hw check`)."""
        ...


def uri_scheme(uri: str) -> str:
    """The scheme of a link URI ("sim", "radio", ...); ValueError for anything else."""
    scheme = uri.split("://", 1)[0] if "://" in uri else ""
    if scheme != SIM_SCHEME and scheme not in CFLIB_SCHEMES:
        raise ValueError(f"--uri {uri!r}: use sim:// (the simulated Crazyflie) or a cflib URI "
                         "such as radio://0/80/2M/E7E7E7E7E7")
    return scheme


def tilt_deg(q_wb) -> float:
    """Tilt of the body z axis from the vertical, degrees, of a unit quaternion (w, x, y, z)."""
    w, x, y, z = (float(c) for c in np.asarray(q_wb, float))
    cos_tilt = 1.0 - 2.0 * (x * x + y * y)  # R[2, 2] of the rotation
    return float(np.degrees(np.arccos(np.clip(cos_tilt, -1.0, 1.0))))
