"""The flight-log schema: column names and `FlightLog`, one flight as NumPy arrays.

One flight per file (CSV or Parquet), one row per sample, SI units, world ENU (z up), body FLU,
quaternions (w, x, y, z) body to world. The full table is in docs/flight_logs.md.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import DTypeLike

from cnmhe.dynamics import GRAVITY
from cnmhe.io._frames import quat_to_rot, rot_to_quat
from cnmhe.io._meta import LogMeta

TIME = "t"
POSITION = ("p_x", "p_y", "p_z")
VELOCITY = ("v_x", "v_y", "v_z")
QUATERNION = ("q_w", "q_x", "q_y", "q_z")
ROTATION = tuple(f"r_{i}{j}" for i in range(3) for j in range(3))  # r_ij = R_wb[i, j]
RATE = ("omega_x", "omega_y", "omega_z")
THRUST = "thrust"
MOTORS = ("motor_1", "motor_2", "motor_3", "motor_4")  # Crazyflie numbering, see RotorGeometry
MOMENT = ("M_x", "M_y", "M_z")
RESIDUAL = ("F_res_x", "F_res_y", "F_res_z")
ACCEL = ("acc_x", "acc_y", "acc_z")
CONTEXT = "context"
CONTEXT_VALUE = "context_value"
VALID = "valid"

REQUIRED = (TIME, *POSITION, *VELOCITY, *RATE)  # plus an attitude and a thrust group
NUMERIC = (TIME, *POSITION, *VELOCITY, *QUATERNION, *ROTATION, *RATE, THRUST, *MOTORS,
           *MOMENT, *RESIDUAL, *ACCEL, CONTEXT_VALUE)
KNOWN = (*NUMERIC, CONTEXT, VALID)

ForceMethod = Literal["auto", "measured", "imu", "velocity"]
FORCE_METHODS = ("auto", "measured", "imu", "velocity")
_E3 = np.array([0.0, 0.0, 1.0])

# FlightLog field -> its column names (None: a single column).
_VECTORS = {"p_w": POSITION, "v_w": VELOCITY, "q_wb": QUATERNION, "omega_b": RATE,
            "motors": MOTORS, "M_b": MOMENT, "F_res_w": RESIDUAL, "acc_b": ACCEL}


def _array(name: str, x, shape: tuple[int, ...], dtype: DTypeLike = float) -> np.ndarray:
    a = np.array(x, dtype=dtype)
    if a.shape != shape:
        raise ValueError(f"FlightLog.{name} must have shape {shape}, got {a.shape}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class FlightLog:
    """One flight, T samples. Arrays are float64 and read-only; use `dataclasses.replace`.

    Attributes:
        t: (T,) time, s, increasing.
        p_w: (T, 3) position, m, world ENU.
        v_w: (T, 3) velocity, m/s, world.
        q_wb: (T, 4) attitude (w, x, y, z), body to world.
        omega_b: (T, 3) body rate, rad/s, body FLU.
        meta: LogMeta (mass, inertia, context, thrust map, ...).
        thrust: (T,) commanded collective thrust, N, or None when motors are given.
        motors: (T, 4) motor commands (units of meta.thrust_map), or None.
        M_b: (T, 3) commanded body moment, N m, or None.
        F_res_w: (T, 3) measured residual (disturbance) force, N, world, or None.
        acc_b: (T, 3) IMU specific force, m/s^2, body (about +9.81 e3 at rest), or None.
        context: (T,) per-row context labels (str), or None.
        context_value: (T,) per-row numeric context value, or None.
        valid: (T,) bool; False marks samples that hold no data (NaN), for example inside a gap
            after resampling. Defaults to all True.
    """

    t: np.ndarray
    p_w: np.ndarray
    v_w: np.ndarray
    q_wb: np.ndarray
    omega_b: np.ndarray
    meta: LogMeta
    thrust: np.ndarray | None = None
    motors: np.ndarray | None = None
    M_b: np.ndarray | None = None
    F_res_w: np.ndarray | None = None
    acc_b: np.ndarray | None = None
    context: np.ndarray | None = None
    context_value: np.ndarray | None = None
    valid: np.ndarray | None = None

    def __post_init__(self):
        t = np.array(self.t, dtype=float)
        if t.ndim != 1 or len(t) < 2:
            raise ValueError(f"FlightLog.t must be a 1-D array of at least 2 times, "
                             f"got shape {t.shape}")
        T = len(t)
        t.setflags(write=False)
        object.__setattr__(self, "t", t)
        shapes = {"p_w": (T, 3), "v_w": (T, 3), "q_wb": (T, 4), "omega_b": (T, 3),
                  "thrust": (T,), "motors": (T, 4), "M_b": (T, 3), "F_res_w": (T, 3),
                  "acc_b": (T, 3), "context_value": (T,)}
        for name, shape in shapes.items():
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _array(name, value, shape))
        if self.context is not None:
            object.__setattr__(self, "context", _array("context", self.context, (T,), object))
        valid = np.ones(T, bool) if self.valid is None else self.valid
        object.__setattr__(self, "valid", _array("valid", valid, (T,), bool))
        if not isinstance(self.meta, LogMeta):
            raise ValueError(f"FlightLog.meta must be a LogMeta, got {type(self.meta).__name__}")
        if self.thrust is None and self.motors is None:
            raise ValueError("FlightLog needs thrust (T,) in N or motors (T, 4) with "
                             "meta.thrust_map; got neither")
        if self.thrust is None and self.meta.thrust_map is None:
            raise ValueError("FlightLog has motors but no thrust column, so meta.thrust_map is "
                             "required; give LogMeta(thrust_map=ThrustMap(a, b, c0))")

    def __len__(self) -> int:
        return len(self.t)

    def replace(self, **changes) -> FlightLog:
        return dataclasses.replace(self, **changes)

    def R_wb(self) -> np.ndarray:
        """(T, 3, 3) body-to-world rotation matrices."""
        return quat_to_rot(self.q_wb / np.linalg.norm(self.q_wb, axis=-1, keepdims=True))

    def motor_thrusts(self) -> np.ndarray | None:
        """(T, 4) per-motor thrust, N, through meta.thrust_map, or None without motors."""
        if self.motors is None or self.meta.thrust_map is None:
            return None
        return self.meta.thrust_map(self.motors)

    def collective_thrust(self) -> np.ndarray:
        """(T,) collective thrust f, N: the thrust column, else the sum of the motor thrusts."""
        if self.thrust is not None:
            return self.thrust
        per_motor = self.motor_thrusts()
        if per_motor is None:  # unreachable: __post_init__ asks for thrust or a thrust_map
            raise ValueError("FlightLog has neither a thrust column nor motors with a thrust_map")
        return np.sum(per_motor, axis=-1)

    @property
    def reference_force_source(self) -> Literal["measured", "imu", "velocity"]:
        """What `reference_force("auto")` uses: "measured", "imu", "velocity" (always possible)."""
        if self.F_res_w is not None:
            return "measured"
        if self.acc_b is not None:
            return "imu"
        return "velocity"

    def reference_force(self, method: ForceMethod = "auto", smooth_s: float = 0.1
                        ) -> np.ndarray | None:
        """(T, 3) residual (disturbance) force in the world frame, N, or None if unavailable.

        The residual is what the model m a_w = f R e3 - m g e3 + F_res leaves unexplained
        (d_f of the NeuroMHE model v' = -g e3 + (f R e3 + d_f) / m, the MHE's target):
        - "measured": the F_res columns.
        - "imu": F_res = m R a_spec_b - f R e3, since m R a_spec_b is the total
          non-gravitational force for a body specific-force accelerometer.
        - "velocity": F_res = m (dv_w/dt + g e3) - f R e3, with dv/dt from `np.gradient`
          (second order, uneven steps allowed) smoothed by a centred moving average of about
          `smooth_s` seconds (0 for none). Differentiating amplifies noise: noisier than "imu".
        - "auto": the first of these the log supports.
        """
        if method not in FORCE_METHODS:
            raise ValueError(f"reference_force method = {method!r}; allowed: {FORCE_METHODS}")
        if method == "auto":
            method = self.reference_force_source
        if method == "measured":
            return None if self.F_res_w is None else np.array(self.F_res_w)
        R = self.R_wb()
        thrust_w = self.collective_thrust()[:, None] * (R @ _E3)
        m = self.meta.mass
        if method == "imu":
            if self.acc_b is None:
                return None
            return m * np.einsum("tij,tj->ti", R, self.acc_b) - thrust_w
        a_w = _smooth(np.gradient(self.v_w, self.t, axis=0), self.t, smooth_s)
        return m * (a_w + GRAVITY * _E3) - thrust_w

    def columns(self, attitude: Literal["quaternion", "matrix"] = "quaternion"
                ) -> dict[str, np.ndarray]:
        """The log as schema columns (name -> (T,) array), as written to a file."""
        if attitude not in ("quaternion", "matrix"):
            raise ValueError(f"attitude = {attitude!r}; allowed: ('quaternion', 'matrix')")
        cols: dict[str, np.ndarray] = {TIME: self.t}
        for name, names in _VECTORS.items():
            value = getattr(self, name)
            if value is None:
                continue
            if name == "q_wb" and attitude == "matrix":
                R = self.R_wb().reshape(-1, 9)
                cols.update({c: R[:, k] for k, c in enumerate(ROTATION)})
                continue
            cols.update({c: value[:, k] for k, c in enumerate(names)})
        for name in (THRUST, CONTEXT, CONTEXT_VALUE, VALID):
            value = getattr(self, name)
            if value is not None:
                cols[name] = value
        return cols

    @classmethod
    def from_columns(cls, cols: Mapping[str, np.ndarray], meta: LogMeta) -> FlightLog:
        """Build from schema columns (q_* or r_** for attitude; thrust or motor_*)."""
        def group(names):
            if not all(c in cols for c in names):
                return None
            return np.stack([np.asarray(cols[c], float) for c in names], -1)

        q = group(QUATERNION)
        R = group(ROTATION) if q is None else None
        if R is not None:
            q = rot_to_quat(R.reshape(-1, 3, 3))
        if q is None:
            raise ValueError("columns need q_w, q_x, q_y, q_z or r_00 .. r_22 for the attitude")
        p_w, v_w, omega_b = group(POSITION), group(VELOCITY), group(RATE)
        if p_w is None or v_w is None or omega_b is None:
            raise ValueError(f"columns need {list(REQUIRED)} (and an attitude and a thrust "
                             f"group); got {sorted(cols)}")
        optional = {name: group(names) for name, names in _VECTORS.items()
                    if name not in ("p_w", "v_w", "q_wb", "omega_b")}
        for name in (THRUST, CONTEXT, CONTEXT_VALUE, VALID):
            optional[name] = cols.get(name)
        return cls(t=cols[TIME], p_w=p_w, v_w=v_w, q_wb=q, omega_b=omega_b, meta=meta,
                   **optional)


def _smooth(x: np.ndarray, t: np.ndarray, window_s: float) -> np.ndarray:
    """Centred moving average over about window_s seconds (edges use the samples there are)."""
    n = int(round(window_s / float(np.median(np.diff(t))))) if window_s > 0 else 1
    half = max(n // 2, 0)
    if half == 0:
        return x
    c = np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(x, axis=0)])
    idx = np.arange(len(x))
    lo, hi = np.clip(idx - half, 0, len(x)), np.clip(idx + half + 1, 0, len(x))
    return (c[hi] - c[lo]) / (hi - lo).reshape((-1,) + (1,) * (x.ndim - 1))
