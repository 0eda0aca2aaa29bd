"""The off-board estimator protocol: what the 50 Hz side receives and returns.

The same estimators run on simulated flights, on logs and on hardware, so they see only this
packet, never the simulator.
"""

from typing import NamedTuple, Protocol, TypeVar

from cnmhe._types import Array, Bool, Float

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

    v_w: Float[Array, "3"]
    omega_b: Float[Array, "3"]
    q_wb: Float[Array, "4"]
    f: Float[Array, ""]
    M_b: Float[Array, "3"]
    valid: Bool[Array, ""]


class DisturbanceEstimator(Protocol[S]):
    """init(x0) -> state; update(state, meas) -> (state, F_dist_w, tau_dist_b)."""

    def init(self, x0) -> S: ...

    def update(self, state: S, meas: DownlinkMeas) -> tuple[S, Array, Array]: ...
