"""The off-board side of one 50 Hz frame, compiled once: the disturbance estimator's update
(MHE, recogniser and network of a method) and the setpoint it makes: the full-state packet of
`sim.command`, or (the attitude path) this project's Lee controller's attitude and thrust.

It is the closed loop's own off-board code (`estimator.update`, `sim.command`), not a copy:
`fly_over_link` feeds it the packets a link delivers instead of the simulated radio's.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from cnmhe.control import Setpoint
from cnmhe.estimation import DownlinkMeas, FrameInfo
from cnmhe.hardware._attitude import attitude_command
from cnmhe.hardware._link import SETPOINT_KINDS, SetpointKind, StatePacket
from cnmhe.sim import LoopConfig, command


def _step(cfg: LoopConfig, estimator, setpoint: SetpointKind, est, meas: DownlinkMeas,
          info: FrameInfo, sp: Setpoint):
    est, F, tau = estimator.update(est, meas, info)
    tag = estimator.tag(est) if hasattr(estimator, "tag") else jnp.asarray(-1)
    if setpoint == "attitude":
        F_ff = F if cfg.disturbance_aware else jnp.zeros_like(F)
        out = attitude_command(cfg, info.p_meas, meas.v_w, meas.q_wb, sp, F_ff)
    else:
        out = command(cfg, sp, F, tau)
    return est, out, F, tau, jnp.asarray(tag, jnp.int32)


def as_meas(pkt: StatePacket, valid: bool) -> DownlinkMeas:
    """The estimator's packet from a state packet (`valid` False: it is the held old one)."""
    f = lambda x: jnp.asarray(np.asarray(x, float))
    return DownlinkMeas(f(pkt.v_w), f(pkt.omega_b), f(pkt.q_wb), f(pkt.f), f(pkt.M_b),
                        jnp.asarray(bool(valid)))


def frame_info(t: float, pkt: StatePacket, sp: Setpoint) -> FrameInfo:
    """What the off-board side knows at t besides the packet: no truths (NaN, context -1)."""
    nan3 = jnp.full(3, jnp.nan, dtype=float)  # typed: a weak type would compile twice
    return FrameInfo(jnp.asarray(t, dtype=float), jnp.asarray(np.asarray(pkt.p_w, float)), sp.p,
                     sp.v,
                     nan3, nan3, jnp.asarray(-1, jnp.int32))


class OffboardStep:
    """`step(est, meas, info, sp) -> (est, setpoint, F_w, tau_b, tag)`, one compiled program.

    Args:
        cfg: the loop configuration (its path decides what the uplink carries).
        estimator: the method's disturbance estimator (`cnmhe.estimation` protocol).
        setpoint: "full_state" (the setpoint is `sim.command`'s Uplink) or "attitude" (an
            `AttitudeSetpoint` of the Lee controller run here).
    """

    def __init__(self, cfg: LoopConfig, estimator, setpoint: SetpointKind = "full_state"):
        if setpoint not in SETPOINT_KINDS:
            raise ValueError(f"OffboardStep: setpoint = {setpoint!r}; use one of "
                             f"{list(SETPOINT_KINDS)}")
        self.cfg, self.estimator, self.setpoint = cfg, estimator, setpoint

        def step(est, meas, info, sp):
            return _step(cfg, estimator, setpoint, est, meas, info, sp)

        # The configuration and the estimator (its networks, its bank) are the same for the
        # whole flight: closed over, they are constants of the one program, and a call flattens
        # only the frame's small pytrees (about 1 ms less per frame than passing them in).
        self._jit = eqx.filter_jit(step)

    def init(self, pkt: StatePacket):
        """The estimator's state from the first packet (as the closed loop: not yet valid)."""
        meas0 = as_meas(pkt, False)
        est = self.estimator.init(meas0._replace(f=jnp.zeros(()), M_b=jnp.zeros(3)))
        # strongly typed leaves: the step returns strong ones, and a weakly typed leaf going in
        # would compile the step a second time on the second frame
        return jax.tree.map(lambda x: jnp.asarray(x, dtype=x.dtype)
                            if isinstance(x, jax.Array) and x.weak_type else x, est)

    def __call__(self, est, meas: DownlinkMeas, info: FrameInfo, sp: Setpoint):
        return self._jit(est, meas, info, sp)

    def compile(self, est, meas: DownlinkMeas, info: FrameInfo, sp: Setpoint) -> None:
        """Compile before take-off: one call whose result is thrown away (the step is pure)."""
        jax.block_until_ready(self(est, meas, info, sp))

    def programs(self) -> int:
        """How many programs the step holds (1 after a flight: nothing recompiled)."""
        return self._jit._cached._cache_size()
