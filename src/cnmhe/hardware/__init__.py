"""Flying a vehicle over a radio link: the link protocol, the simulated Crazyflie (``sim://``),
the cflib adapter (a real Crazyflie; cflib is the optional ``[hardware]`` extra, imported only
by `cnmhe.hardware._cflib` and only when a cflib URI is opened) with its optional
motion-capture source (the extra's `motioncapture`, imported only by `cnmhe.hardware._mocap`),
the attitude-and-thrust path, and the off-board loop with its safety checks (a key of the
terminal lands, as Ctrl-C does). docs/hardware.md says what to buy, set and check."""

from cnmhe.hardware._attitude import AttitudeSetpoint, as_rpyt, attitude_command, from_rpyt
from cnmhe.hardware._cflib import LOG_BLOCKS, CflibLink, LogBlock
from cnmhe.hardware._keys import KEYS_HELP, LAND_KEYS, KeySource, ScriptedKeys, TerminalKeys
from cnmhe.hardware._link import (
    CFLIB_SCHEMES,
    SETPOINT_KINDS,
    SIM_SCHEME,
    SetpointKind,
    StatePacket,
    VehicleLink,
    tilt_deg,
    uri_scheme,
)
from cnmhe.hardware._loop import (
    FrameStatus,
    LinkFlight,
    SafetyEvent,
    fly_over_link,
    reference_setpoint,
    wait_first_state,
)
from cnmhe.hardware._mocap import MOCAP_SYSTEMS, MocapSource, MocapSpec
from cnmhe.hardware._offboard import OffboardStep, as_meas, frame_info
from cnmhe.hardware._safety import FlightRefused, Safety
from cnmhe.hardware._simcf import SimCrazyflie, SimFaults, SimTruth, sim_programs

__all__ = [
    "AttitudeSetpoint", "CflibLink", "LOG_BLOCKS", "LogBlock", "CFLIB_SCHEMES", "FlightRefused",
    "FrameStatus", "KEYS_HELP", "KeySource", "LAND_KEYS", "LinkFlight", "MOCAP_SYSTEMS",
    "MocapSource", "MocapSpec", "OffboardStep", "SETPOINT_KINDS", "SIM_SCHEME", "SetpointKind",
    "as_rpyt", "attitude_command", "from_rpyt", "Safety", "SafetyEvent", "ScriptedKeys",
    "SimCrazyflie", "SimFaults", "SimTruth", "StatePacket", "TerminalKeys", "VehicleLink",
    "as_meas", "fly_over_link", "frame_info", "reference_setpoint", "sim_programs", "tilt_deg",
    "uri_scheme", "wait_first_state",
]
