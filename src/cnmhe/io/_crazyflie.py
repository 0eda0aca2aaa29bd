"""Crazyflie logs: the CSV written by cfclient's log-to-file or by a cflib LogConfig script.

Crazyflie frames match ours (world x, y, z up; body x forward, y left, z up), so only units
change. What the firmware logs (crazyflie-firmware, src/modules/src/stabilizer.c and the
estimators):
- `timestamp` (cflib) or `Timestamp` (cfclient): the Crazyflie's tick, ms.
- `stateEstimate.x/y/z` m, `stateEstimate.vx/vy/vz` m/s, world frame.
- `stateEstimate.qw/qx/qy/qz`: attitude quaternion, body to world, *not* pitch-inverted.
- `stabilizer.roll/pitch/yaw` (and `stateEstimate.roll/pitch/yaw`): Z-Y-X Euler angles in
  degrees in the "legacy CF2 body coordinate system, where pitch is inverted": the estimator
  stores pitch = -asin(-2 (qx qz - qw qy)), so the true (right-handed, about body y) pitch is
  minus the logged value. `pitch_inverted=True` undoes this.
- `gyro.x/y/z` deg/s, body; `acc.x/y/z` in g (specific force, +1 g on z at rest).
- `motor.m1..m4`: 16-bit PWM ratio 0..65535 per motor (M1 front right, then clockwise seen
  from above, the order of cnmhe.dynamics.RotorGeometry).
- `controller.cmd_thrust`: the controller's base thrust command in the same PWM units, before
  mixing; 4 F(cmd_thrust) approximates the collective thrust (it ignores that the mixer adds
  attitude terms per motor, a second-order effect through the quadratic map).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from cnmhe.dynamics import GRAVITY, crazyflie21
from cnmhe.io import _schema as S
from cnmhe.io._frames import euler_zyx_to_quat
from cnmhe.io._importers import align, finish, missing_issues, numeric, put, read_table
from cnmhe.io._meta import LogMeta, ThrustMap
from cnmhe.io._validate import ValidationConfig, check_angles, raise_for_issues

_TIME_SCALE = {"ms": 1e-3, "s": 1.0}
_ANGLE = {"deg": np.pi / 180, "rad": 1.0}
_RATE = {"deg/s": np.pi / 180, "rad/s": 1.0}
_ACC = {"g": GRAVITY, "m/s^2": 1.0}

POS = ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z")
VEL = ("stateEstimate.vx", "stateEstimate.vy", "stateEstimate.vz")
QUAT = ("stateEstimate.qw", "stateEstimate.qx", "stateEstimate.qy", "stateEstimate.qz")
GYRO = ("gyro.x", "gyro.y", "gyro.z")
ACC = ("acc.x", "acc.y", "acc.z")
MOTOR = ("motor.m1", "motor.m2", "motor.m3", "motor.m4")
CMD_THRUST = "controller.cmd_thrust"


def _choice(name, value, allowed):
    if value not in allowed:
        raise ValueError(f"import_crazyflie: {name} = {value!r}; allowed: {tuple(allowed)}")


def import_crazyflie(
    path: str | os.PathLike | Sequence[str | os.PathLike],
    meta: LogMeta | None = None,
    *,
    context: str = "unknown",
    time_unit: Literal["ms", "s"] = "ms",
    attitude: Literal["quaternion", "euler"] = "quaternion",
    euler_group: str = "stabilizer",
    angle_unit: Literal["deg", "rad"] = "deg",
    pitch_inverted: bool = True,
    gyro_unit: Literal["deg/s", "rad/s"] = "deg/s",
    acc_unit: Literal["g", "m/s^2"] = "g",
    thrust_source: Literal["motors", "cmd_thrust"] = "motors",
    thrust_map: ThrustMap | None = None,
    config: ValidationConfig | None = None,
) -> S.FlightLog:
    """Import a Crazyflie CSV log (or several, one per log block, merged on time).

    Args:
        path: a CSV, or a list of CSVs from separate log blocks (a block holds at most 26
            bytes, about 6 floats); the first file's timestamps are the timeline, the others
            are interpolated linearly onto it and rows outside their common span are dropped.
        meta: metadata; default: the Crazyflie 2.1 parameter set with `context`.
        context: context label used when meta is None.
        time_unit: unit of the timestamp column ("ms" as logged, or "s").
        attitude: "quaternion" (stateEstimate.q*) or "euler" (`euler_group`.roll/pitch/yaw).
        euler_group: "stabilizer" or "stateEstimate".
        angle_unit: unit of the Euler angles ("deg" as logged).
        pitch_inverted: the logged pitch is minus the true pitch (True for the firmware).
        gyro_unit: unit of gyro.x/y/z ("deg/s" as logged).
        acc_unit: unit of acc.x/y/z ("g" as logged); acc is optional.
        thrust_source: "motors" (motor.m1..m4, kept as motor_1..4 commands with the thrust
            map) or "cmd_thrust" (thrust = 4 F(controller.cmd_thrust), approximate).
        thrust_map: per-motor map of the PWM command; default meta's, else Förster's fit.
        config: validation thresholds.

    Returns:
        The validated FlightLog (t in s from the Crazyflie's boot).
    """
    for name, value, allowed in [("time_unit", time_unit, _TIME_SCALE),
                                 ("attitude", attitude, ("quaternion", "euler")),
                                 ("euler_group", euler_group, ("stabilizer", "stateEstimate")),
                                 ("angle_unit", angle_unit, _ANGLE),
                                 ("gyro_unit", gyro_unit, _RATE),
                                 ("acc_unit", acc_unit, _ACC),
                                 ("thrust_source", thrust_source, ("motors", "cmd_thrust"))]:
        _choice(name, value, allowed)
    paths = [Path(path)] if isinstance(path, str | os.PathLike) else [Path(p) for p in path]
    if not paths:
        raise ValueError("import_crazyflie: path is an empty list; give at least one CSV")
    source = paths[0].name if len(paths) == 1 else "+".join(p.name for p in paths)
    tmap = thrust_map or (meta.thrust_map if meta is not None else None) or \
        ThrustMap.crazyflie_forster()
    if meta is None:
        meta = LogMeta.from_vehicle(crazyflie21(), context, source=f"crazyflie csv: {source}")
    meta = dataclasses.replace(meta, thrust_map=tmap, notes={
        **meta.notes, "importer": "import_crazyflie", "time_unit": time_unit,
        "attitude": attitude, "angle_unit": angle_unit, "pitch_inverted": pitch_inverted,
        "gyro_unit": gyro_unit, "acc_unit": acc_unit, "thrust_source": thrust_source})

    euler = tuple(f"{euler_group}.{a}" for a in ("roll", "pitch", "yaw"))
    needed = [*POS, *VEL, *(QUAT if attitude == "quaternion" else euler), *GYRO,
              *(MOTOR if thrust_source == "motors" else (CMD_THRUST,))]
    streams, issues = [], []
    for p in paths:
        frame = read_table(p, config)
        tcol = next((c for c in ("timestamp", "Timestamp") if c in frame.columns), None)
        if tcol is None:
            issues += missing_issues(frame.columns, ["timestamp"], p.name, "the tick in ms")
            continue
        t = numeric(frame, tcol, _TIME_SCALE[time_unit])
        streams.append((p.name, t, {c: numeric(frame, c) for c in frame.columns if c != tcol}))
    present = sorted(set().union(*(s[2] for s in streams))) if streams else []
    issues += missing_issues(present, needed, source, "needed for the chosen attitude and "
                             "thrust_source")
    raise_for_issues(issues)  # every missing column at once, before any conversion

    if len(streams) == 1:
        t, data, dropped = streams[0][1], streams[0][2], 0
    else:
        t, parts, dropped = align(streams[0][1], [(s[1], s[2]) for s in streams[1:]])
        if len(t) < 2:
            raise ValueError(f"import_crazyflie: the files {source} share fewer than 2 "
                             "timestamps; were they logged in the same flight?")
        keep = (streams[0][1] >= t[0]) & (streams[0][1] <= t[-1])
        data = {c: v[keep] for c, v in streams[0][2].items()}
        for part in parts:
            data.update({c: v for c, v in part.items() if c not in data})
    cols = {S.TIME: t}
    put(cols, S.POSITION, np.stack([data[c] for c in POS], -1))
    put(cols, S.VELOCITY, np.stack([data[c] for c in VEL], -1))
    if attitude == "quaternion":
        put(cols, S.QUATERNION, np.stack([data[c] for c in QUAT], -1))
    else:
        if angle_unit == "rad":
            for c in euler:
                issues += check_angles(data[c], c, source, t, config)
        roll, pitch, yaw = (data[c] * _ANGLE[angle_unit] for c in euler)
        put(cols, S.QUATERNION, euler_zyx_to_quat(roll, -pitch if pitch_inverted else pitch, yaw))
    put(cols, S.RATE, np.stack([data[c] * _RATE[gyro_unit] for c in GYRO], -1))
    if all(c in data for c in ACC):
        put(cols, S.ACCEL, np.stack([data[c] * _ACC[acc_unit] for c in ACC], -1))
    if thrust_source == "motors":
        put(cols, S.MOTORS, np.stack([data[c] for c in MOTOR], -1))
    else:
        cols[S.THRUST] = 4.0 * tmap(data[CMD_THRUST])
    if dropped:
        meta = dataclasses.replace(meta, notes={**meta.notes, "rows_dropped": dropped})
    return finish(cols, meta, source, config, issues)
