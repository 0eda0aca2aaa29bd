"""The off-board estimator protocol: what the 50 Hz side receives and returns.

The same estimators run on simulated flights, on logs and on hardware, so they see only this
packet, never the simulator.
"""

from typing import NamedTuple, Protocol, TypeVar

import numpy as np

from cnmhe._types import Array, Bool, Float

# A packet field: a JAX array in the loop, a NumPy array in set-up code (a log's packets, stacked).
Packet = Array | np.ndarray

S = TypeVar("S")


class DownlinkMeas(NamedTuple):
    """One 50 Hz measurement packet for the off-board disturbance estimator.

    Attributes:
        v_w: (3,) measured velocity, world frame, m/s.
        omega_b: (3,) measured body rate, rad/s.
        q_wb: (4,) measured attitude quaternion (w, x, y, z), body to world.
        f: () commanded collective thrust, N, mean over the last frame.
        M_b: (3,) commanded body moment, N m, mean over the last frame.
        valid: () False when the packet was lost: predict without it.
    """

    v_w: Float[Packet, "3"]
    omega_b: Float[Packet, "3"]
    q_wb: Float[Packet, "4"]
    f: Float[Packet, ""]
    M_b: Float[Packet, "3"]
    valid: Bool[Packet, ""]


class DisturbanceEstimator(Protocol[S]):
    """init(x0) -> state; update(state, meas, info) -> (state, F_dist_w, tau_dist_b).

    `x0` is the first DownlinkMeas; `info` a FrameInfo (see below). An estimator may also
    define `tag(state) -> int` (for example the recognised context), which the loop logs.
    """

    def init(self, x0) -> S: ...

    def update(self, state: S, meas: DownlinkMeas, info) -> tuple[S, Array, Array]: ...


class FrameInfo(NamedTuple):
    """What the off-board side may know at a frame besides the packet.

    On hardware and in log replay the truths are unknown (NaN, context -1); in simulation they are
    filled in. Deployed estimators ignore them; training uses the reference (and the true
    disturbance for the supervised loss) and the FullContext oracle uses the true context.

    Attributes:
        t: () s. p_meas: (3,) measured position of the newest packet (overhead camera / EKF).
        ref_p, ref_v: (3,) reference position and velocity at t.
        F_true_w, tau_true_b: (3,) true disturbance: in simulation the aerodynamic force and
            torque the plant applied over the last frame, on a log its reference force; NaN
            when unknown.
        context: () int, true context index (-1 when unknown).
    """

    t: Float[Packet, ""]
    p_meas: Float[Packet, "3"]
    ref_p: Float[Packet, "3"]
    ref_v: Float[Packet, "3"]
    F_true_w: Float[Packet, "3"]
    tau_true_b: Float[Packet, "3"]
    context: Packet
