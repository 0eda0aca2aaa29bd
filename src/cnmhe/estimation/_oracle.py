"""An oracle that knows the true disturbance: the ceiling a perfect estimator would reach."""

import equinox as eqx
import jax.numpy as jnp


def _finite_or_zero(x):
    # A truth with any NaN or inf component is unknown as a whole: zero it, do not pass it on.
    return jnp.where(jnp.all(jnp.isfinite(x)), x, jnp.zeros_like(x))


class TrueForceOracle(eqx.Module):
    """The true disturbance it is handed: F_dist = info.F_true_w, tau_dist = info.tau_true_b.

    For simulation only. In the simulated loop the truths are the mean aerodynamic force (world
    frame, N) and torque (body frame, N m) of the previous frame, so the oracle is exact up to
    the loop's one-frame latency (the uplink adds its own). On hardware and in log replay the
    FrameInfo truths are NaN: a truth with a non-finite component then gives zeros (as the
    ZeroEstimator), never NaN.

    Attributes:
        torque: also return the true torque (static); False gives tau_dist = 0 (a force-only
            estimator's ceiling).
    """

    torque: bool = eqx.field(static=True, default=True)

    def init(self, x0):
        return jnp.zeros(())

    def update(self, state, meas, info):
        F_w = _finite_or_zero(jnp.asarray(info.F_true_w, dtype=meas.v_w.dtype))
        tau_b = jnp.asarray(info.tau_true_b, dtype=meas.v_w.dtype)
        tau_b = _finite_or_zero(tau_b) if self.torque else jnp.zeros_like(tau_b)
        return state, F_w, tau_b
