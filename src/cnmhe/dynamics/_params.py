"""Vehicle parameter sets. Every default number carries its source.

Sources (see the project's notes on the Crazyflie 2.1):
- [FW]  Bitcraze crazyflie-firmware platform and controller defaults.
- [FO]  J. Förster, "System identification of the Crazyflie 2.0 nano quadrocopter", ETH 2015.
- [RP]  RotorPy's crazyflie_params.py.
"""

from __future__ import annotations

from typing import Literal

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from cnmhe._types import Array, Float

GRAVITY = 9.81  # m/s^2, world frame z up: gravity is -GRAVITY e3

Layout = Literal["x", "plus"]
LAYOUTS: tuple[str, ...] = ("x", "plus")


class VehicleParams(eqx.Module):
    """Physical parameters of a quadrotor (SI units).

    Attributes:
        mass: kg.
        inertia: (3,) principal moments Ixx, Iyy, Izz in kg m^2 (body axes are principal).
        arm_length: m, centre to each rotor hub.
        k_thrust: N/(rad/s)^2, rotor thrust T = k_thrust omega^2.
        c_tau: m, yaw reaction torque per newton of thrust.
        thrust_max: N, largest thrust of one rotor (sets omega_max).
        thrust_min: N, smallest thrust of one rotor at idle (sets omega_min).
        tau_motor: s, first-order time constant of the rotor speed.
        drag: (3,) kg/rad, rotor drag K: F = K * omega_i * v_air at hub i (body frame, negative).
        layout: "x" (Crazyflie) or "plus" (the paper's printed allocation matrix).
        name: label of the parameter set.
    """

    mass: float = eqx.field(static=True)
    inertia: Float[Array, "3"]
    arm_length: float = eqx.field(static=True)
    k_thrust: float = eqx.field(static=True)
    c_tau: float = eqx.field(static=True)
    thrust_max: float = eqx.field(static=True)
    thrust_min: float = eqx.field(static=True)
    tau_motor: float = eqx.field(static=True)
    drag: Float[Array, "3"]
    layout: str = eqx.field(static=True, default="x")
    name: str = eqx.field(static=True, default="custom")

    def __check_init__(self):
        positive = {
            "mass": self.mass, "arm_length": self.arm_length, "k_thrust": self.k_thrust,
            "c_tau": self.c_tau, "thrust_max": self.thrust_max, "tau_motor": self.tau_motor,
        }
        for field, value in positive.items():
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"VehicleParams.{field} must be a positive finite number, "
                                 f"got {value!r}")
        if self.mass > 100:
            raise ValueError(f"VehicleParams.mass = {self.mass} kg is absurd for a quadrotor; "
                             "give the mass in kilograms")
        inertia = np.asarray(self.inertia)
        if inertia.shape != (3,) or not np.all(np.isfinite(inertia)) or np.any(inertia <= 0):
            raise ValueError(f"VehicleParams.inertia must be three positive moments (kg m^2), "
                             f"got {inertia.tolist()}")
        drag = np.asarray(self.drag)
        if drag.shape != (3,) or not np.all(np.isfinite(drag)) or np.any(drag > 0):
            raise ValueError("VehicleParams.drag must be three non-positive coefficients "
                             f"(drag opposes the airspeed), got {drag.tolist()}")
        if not 0 <= self.thrust_min < self.thrust_max:
            raise ValueError(f"VehicleParams.thrust_min = {self.thrust_min} must lie in "
                             f"[0, thrust_max = {self.thrust_max})")
        if 4 * self.thrust_max <= self.mass * GRAVITY:
            raise ValueError(f"VehicleParams: four rotors of thrust_max = {self.thrust_max} N "
                             f"cannot lift mass = {self.mass} kg")
        if self.layout not in LAYOUTS:
            raise ValueError(f"VehicleParams.layout = {self.layout!r}; allowed: {LAYOUTS}")

    @property
    def J(self) -> Float[Array, "3 3"]:
        """Inertia matrix (diagonal), kg m^2."""
        return jnp.diag(self.inertia)

    @property
    def omega_max(self) -> float:
        return float(np.sqrt(self.thrust_max / self.k_thrust))

    @property
    def omega_min(self) -> float:
        return float(np.sqrt(self.thrust_min / self.k_thrust))

    @property
    def hover_thrust(self) -> float:
        """Collective thrust that balances gravity, N."""
        return self.mass * GRAVITY


def crazyflie21(layout: Layout = "x") -> VehicleParams:
    """Crazyflie 2.1 (the default vehicle)."""
    return VehicleParams(
        mass=0.029,  # [FW] CF_MASS (RotorPy 0.030, crazyflow's identified 0.0328)
        inertia=jnp.array([16.57e-6, 16.66e-6, 29.26e-6]),  # [FW] Lee controller, citing [FO]
        arm_length=0.046,  # [FW] platform default (RotorPy 0.043)
        k_thrust=1.9e-8,  # derived from the [FO] thrust and speed fits near hover
        c_tau=0.00596,  # [FO] (firmware THRUST2TORQUE 0.00699 for the 2.1+ propellers)
        thrust_max=0.16,  # [FO] thrust fit at full command (firmware THRUST_MAX 0.12)
        thrust_min=5.5e-4,  # [FO] thrust fit at zero command
        tau_motor=0.05,  # not published by [FO]; 0.05-0.15 s reported, RotorPy 0.072
        drag=jnp.array([-9.1785e-7, -9.1785e-7, -10.311e-7]),  # [FO] simplified rotor drag
        layout=layout,
        name="crazyflie21",
    )


def crazyflie21_rotorpy(layout: Layout = "x") -> VehicleParams:
    """RotorPy's Crazyflie numbers, for cross-checks against RotorPy."""
    return VehicleParams(
        mass=0.030, inertia=jnp.array([1.43e-5, 1.43e-5, 2.89e-5]), arm_length=0.043,
        k_thrust=2.3e-8, c_tau=7.8e-10 / 2.3e-8, thrust_max=2.3e-8 * 2500.0**2,
        thrust_min=0.0, tau_motor=0.072,  # [RP] tau_m, rotor_speed_max 2500 rad/s
        drag=jnp.array([-10.2506e-7, -10.2506e-7, -7.553e-7]), layout=layout,  # [RP] k_d, k_z
        name="crazyflie21_rotorpy",
    )


VEHICLES = {"crazyflie21": crazyflie21, "crazyflie21_rotorpy": crazyflie21_rotorpy}


def vehicle(name: str = "crazyflie21", layout: Layout = "x") -> VehicleParams:
    """Look up a parameter set by name."""
    if name not in VEHICLES:
        raise ValueError(f"unknown vehicle {name!r}; allowed: {sorted(VEHICLES)}")
    return VEHICLES[name](layout)
