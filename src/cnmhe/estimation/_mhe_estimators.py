"""Ready disturbance estimators on top of the MHE (the protocol of `_protocol.py`).

- `FixedWeightMHE(cfg, theta)`: the fixed-weight MHE baseline, one theta for every step.
- `NeuroMHE(cfg, weightmap, net)`: theta = weightmap(net([v_w, omega_b] measured)) per step.
Both return the newest estimate's disturbance states: F_dist_w = d_f (world, N) and
tau_dist_b = d_t (body, N m), the quantities the disturbance-aware Lee controller subtracts.
`init(x0)` takes the first DownlinkMeas (or None, or a (12,) state) as the initial guess;
`update(state, meas, info=None)` ignores the FrameInfo (a deployed estimator sees no truth).
"""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.core
import jax.numpy as jnp

from cnmhe._types import Array, Float
from cnmhe.estimation._features import features_of
from cnmhe.estimation._mhe import MHEConfig, MHEState, mhe_init, mhe_step
from cnmhe.estimation._mhe_model import IDF, IDT
from cnmhe.estimation._protocol import DownlinkMeas
from cnmhe.estimation._weights import WeightMap, check_theta, default_theta


class FixedWeightMHE(eqx.Module):
    """MHE with constant weights theta (25,) (checked at construction; default: `default_theta`).

    Attributes:
        cfg: the MHE configuration.
        theta: (25,) weights.
    """

    cfg: MHEConfig
    theta: Float[Array, "25"]

    def __init__(self, cfg: MHEConfig | None = None, theta=None):
        self.cfg = MHEConfig() if cfg is None else cfg
        theta = default_theta(self.cfg.dt) if theta is None else theta
        if not isinstance(theta, jax.core.Tracer):
            theta = check_theta(theta)
        self.theta = jnp.asarray(theta, dtype=jnp.float64)

    def init(self, x0=None) -> MHEState:
        return mhe_init(self.cfg, x0)

    def update(self, state: MHEState, meas: DownlinkMeas, info=None
               ) -> tuple[MHEState, Float[Array, "3"], Float[Array, "3"]]:
        state, sol = mhe_step(self.cfg, state, meas, self.theta)
        return state, sol.x_new[IDF], sol.x_new[IDT]


class NeuroMHE(eqx.Module):
    """MHE whose weights come from a network of the packet's features at every step (the
    measured [v_w, omega_b] in the paper; heading-free ones for a `features="heading_free"` net).

    Attributes:
        cfg: the MHE configuration.
        weightmap: raw output (25,) -> theta (25,); its horizon and r11 must match cfg.
        net: any callable module (6,) -> (25,) raw output (e.g. `cnmhe.learning.WeightNet`).
    """

    cfg: MHEConfig
    weightmap: WeightMap
    net: Callable

    def __check_init__(self):
        if self.weightmap.horizon != self.cfg.horizon:
            raise ValueError(f"NeuroMHE: weightmap.horizon = {self.weightmap.horizon} differs "
                             f"from cfg.horizon = {self.cfg.horizon}")
        if self.weightmap.r11 != self.cfg.r11:
            raise ValueError(f"NeuroMHE: weightmap.r11 = {self.weightmap.r11} differs from "
                             f"cfg.r11 = {self.cfg.r11}")

    def theta(self, state: MHEState, meas: DownlinkMeas) -> Float[Array, "25"]:
        """The weights this packet gets: weightmap(net(features)), with the network's feature
        set (its `features` attribute, "paper" when it has none: `_features.py`)."""
        kind = getattr(self.net, "features", "paper")
        return self.weightmap(self.net(features_of(self.cfg, kind, state, meas)))

    def init(self, x0=None) -> MHEState:
        return mhe_init(self.cfg, x0)

    def update(self, state: MHEState, meas: DownlinkMeas, info=None
               ) -> tuple[MHEState, Float[Array, "3"], Float[Array, "3"]]:
        state, sol = mhe_step(self.cfg, state, meas, self.theta(state, meas))
        return state, sol.x_new[IDF], sol.x_new[IDT]

