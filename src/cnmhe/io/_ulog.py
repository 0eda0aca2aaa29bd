"""PX4 ULog files, read with pyulog, converted to our frames.

PX4 topics used (timestamps in microseconds since boot, converted to seconds):
- vehicle_local_position: x, y, z (m) and vx, vy, vz (m/s) in NED -> ENU: (y, x, -z).
- vehicle_attitude: q[0..3], Hamilton (w, x, y, z), FRD body to NED world ->
  q_enu_flu = q_ned_to_enu * q_ned_frd * q_frd_to_flu (see _frames.py).
- vehicle_angular_velocity: xyz[0..2], rad/s, FRD -> FLU: (x, -y, -z).
- sensor_combined: accelerometer_m_s2[0..2], specific force, FRD -> FLU (optional; the
  accelerometer's small timestamp offset is ignored).
- thrust, one of:
  * vehicle_thrust_setpoint: xyz[2] normalised body-z thrust (negative is up in FRD):
    f = m g (-xyz[2]) / hover, with hover from the `hover_thrust` argument, else the mean of
    the valid hover_thrust_estimate.hover_thrust, else the MPC_THR_HOVER parameter. This
    assumes thrust linear in the normalised command (PX4's THR_MDL_FAC = 0); approximate.
  * actuator_motors: control[0..3] normalised motor commands, kept as motor_1..motor_4 with a
    per-motor thrust map (required). PX4 orders motors per airframe, not as the Crazyflie.
Every topic is interpolated onto the base topic's timestamps (linear; quaternions
sign-aligned, then normalised) inside the span all topics cover; first instance (multi_id 0).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Literal, cast

import numpy as np
from pyulog import ULog

from cnmhe.dynamics import GRAVITY
from cnmhe.io import _schema as S
from cnmhe.io._frames import frd_to_flu, ned_to_enu, quat_ned_frd_to_enu_flu
from cnmhe.io._importers import align, finish, put
from cnmhe.io._limits import check_file_size, refuse
from cnmhe.io._meta import LogMeta, ThrustMap
from cnmhe.io._validate import LogIssue, ValidationConfig, raise_for_issues

ThrustSource = Literal["auto", "thrust_setpoint", "actuator_motors"]
THRUST_SOURCES = ("auto", "thrust_setpoint", "actuator_motors")
_FIELDS = {
    "vehicle_local_position": ("x", "y", "z", "vx", "vy", "vz"),
    "vehicle_attitude": ("q[0]", "q[1]", "q[2]", "q[3]"),
    "vehicle_angular_velocity": ("xyz[0]", "xyz[1]", "xyz[2]"),
    "sensor_combined": ("accelerometer_m_s2[0]", "accelerometer_m_s2[1]",
                        "accelerometer_m_s2[2]"),
    "vehicle_thrust_setpoint": ("xyz[2]",),
    "actuator_motors": ("control[0]", "control[1]", "control[2]", "control[3]"),
}


def _hover(ulog, hover_thrust, source, issues) -> float | None:
    if hover_thrust is not None:
        return float(hover_thrust)
    est = [d for d in ulog.data_list if d.name == "hover_thrust_estimate" and d.multi_id == 0]
    if est:
        h = np.asarray(est[0].data["hover_thrust"], float)
        ok = np.isfinite(h) & (h > 0)
        if "valid" in est[0].data:
            ok &= np.asarray(est[0].data["valid"]).astype(bool)
        if ok.any():
            return float(np.mean(h[ok]))
    param = ulog.initial_parameters.get("MPC_THR_HOVER")
    if param is not None and param > 0:
        return float(param)
    issues.append(LogIssue("missing_topic", "error", f"{source}: no hover thrust to scale "
                           "vehicle_thrust_setpoint to newtons (no valid hover_thrust_estimate, "
                           "no MPC_THR_HOVER). Fix: pass hover_thrust= (normalised thrust at "
                           "hover) or thrust='actuator_motors' with a thrust_map"))
    return None


def import_ulog(path: str | os.PathLike, meta: LogMeta, *, thrust: ThrustSource = "auto",
                hover_thrust: float | None = None, thrust_map: ThrustMap | None = None,
                base_topic: str = "vehicle_local_position", accelerometer: bool = True,
                config: ValidationConfig | None = None) -> S.FlightLog:
    """Import a PX4 ULog flight, converting NED/FRD to our ENU/FLU frames.

    Args:
        path: the .ulg file.
        meta: metadata (PX4 logs carry no mass or inertia); its thrust_map serves
            actuator_motors unless `thrust_map` is given.
        thrust: "thrust_setpoint", "actuator_motors", or "auto" (actuator_motors when logged
            and a thrust map is known, else thrust_setpoint).
        hover_thrust: normalised hover thrust in (0, 1] for thrust_setpoint (default: from
            the log).
        thrust_map: per-motor map of actuator_motors.control (normalised commands).
        base_topic: the topic whose timestamps become the log's timeline.
        accelerometer: import sensor_combined accelerations when present.
        config: validation thresholds.
    """
    if thrust not in THRUST_SOURCES:
        raise ValueError(f"import_ulog: thrust = {thrust!r}; allowed: {THRUST_SOURCES}")
    if hover_thrust is not None and not 0 < hover_thrust <= 1:
        raise ValueError(f"import_ulog: hover_thrust = {hover_thrust!r} must lie in (0, 1] "
                         "(normalised thrust at hover, PX4's MPC_THR_HOVER)")
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no ULog file at {str(path)!r}")
    source = path.name
    check_file_size(path, config)  # pyulog reads the whole file into memory
    try:
        ulog = ULog(str(path), list(_FIELDS) + ["hover_thrust_estimate"])
    except Exception as exc:  # pyulog's ULogException, struct errors of a cut-short file
        raise refuse(path, "unreadable", f"not a readable ULog file ({exc})", "give the .ulg "
                     "file as PX4 wrote it (not cut short)") from exc
    topics = {d.name: d for d in ulog.data_list if d.multi_id == 0}
    tmap = thrust_map or meta.thrust_map
    if thrust == "auto":
        thrust = "actuator_motors" if "actuator_motors" in topics and tmap else "thrust_setpoint"
    needed = ["vehicle_local_position", "vehicle_attitude", "vehicle_angular_velocity",
              "vehicle_thrust_setpoint" if thrust == "thrust_setpoint" else "actuator_motors"]
    if base_topic not in needed:
        raise ValueError(f"import_ulog: base_topic = {base_topic!r}; allowed: {needed}")
    if accelerometer and "sensor_combined" in topics:
        needed.append("sensor_combined")
    issues = [LogIssue("missing_topic", "error", f"{source}: topic '{name}' is not in the log "
                       f"(topics: {sorted(topics)}). Fix: log it, or choose another thrust "
                       "source", name) for name in needed if name not in topics]
    if thrust == "actuator_motors" and tmap is None:
        issues.append(LogIssue("missing_metadata", "error", f"{source}: actuator_motors needs a "
                               "thrust map. Fix: pass thrust_map=ThrustMap(a, b, c0, "
                               "command_max=1.0) or thrust='thrust_setpoint'"))
    hover = _hover(ulog, hover_thrust, source, issues) if thrust == "thrust_setpoint" else None
    raise_for_issues(issues)

    def stream(name):
        # One (N, k) array per topic; "q" marks the quaternion for sign-continuous alignment.
        d = topics[name]
        key = "q" if name == "vehicle_attitude" else name
        return (np.asarray(d.data["timestamp"], float) * 1e-6,
                {key: np.stack([np.asarray(d.data[f], float) for f in _FIELDS[name]], -1)})

    base_t, base = stream(base_topic)
    others = [n for n in needed if n != base_topic]
    t, parts, dropped = align(base_t, [stream(n) for n in others])
    if len(t) < 2:
        raise ValueError(f"import_ulog: {source}: the topics {needed} overlap in fewer than 2 "
                         f"{base_topic} samples")
    data = {k: v[(base_t >= t[0]) & (base_t <= t[-1])] for k, v in base.items()}
    for part in parts:
        data.update(part)

    def vec(name):
        return data["q" if name == "vehicle_attitude" else name]

    cols = {S.TIME: t}
    lp = vec("vehicle_local_position")
    put(cols, S.POSITION, ned_to_enu(lp[:, :3]))
    put(cols, S.VELOCITY, ned_to_enu(lp[:, 3:]))
    put(cols, S.QUATERNION, quat_ned_frd_to_enu_flu(vec("vehicle_attitude")))
    put(cols, S.RATE, frd_to_flu(vec("vehicle_angular_velocity")))
    if "sensor_combined" in needed:
        put(cols, S.ACCEL, frd_to_flu(vec("sensor_combined")))
    if thrust == "thrust_setpoint":
        hover = cast(float, hover)  # None only with an error issue, raised above
        cols[S.THRUST] = meta.mass * GRAVITY * (-vec("vehicle_thrust_setpoint")[:, 0]) / hover
    else:
        put(cols, S.MOTORS, vec("actuator_motors"))
    meta = dataclasses.replace(meta, thrust_map=tmap, source=meta.source or f"px4 ulog: {source}",
                               notes={**meta.notes, "importer": "import_ulog", "thrust": thrust,
                                      "hover_thrust": hover, "base_topic": base_topic,
                                      "topics": needed, "rows_dropped": dropped})
    return finish(cols, meta, source, config)
