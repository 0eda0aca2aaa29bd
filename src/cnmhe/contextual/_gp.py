"""The GP on the trained models' own-context losses (Algorithm 1, line 3: mu_k, sigma_k).

scikit-learn's GaussianProcessRegressor with a fixed kernel: the notes measured that fitting
kernel hyper-parameters on 1-5 points hurts, so nothing is optimised. The targets are standardised
here, by a documented scale, instead of by sklearn's normalize_y (which has no floor and fails on a
single point).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from jaxtyping import Float


@dataclass(frozen=True)
class GPConfig:
    """Hyper-parameters of the selection GP (all fixed; nothing is fitted).

    Attributes:
        length_scale: RBF length scale in embedding units (contexts live in [0, 1]^d); the
            paper's 1.0.
        noise_var: observation-noise variance in *standardised* units (scikit-learn's `alpha`
            argument: the noise, not the gap slope of Eq. 6). 1e-4 = a noise std of 1 % of the
            target scale: training runs are stochastic, so the GP need not interpolate exactly.
        target_scale: fixed scale s of the losses (loss units); None (default) uses the observed
            std of the own-context losses, floored at `std_floor` x mean |loss| (and at 1e-12),
            so that with one observation the prior std is 10 % of that loss.
        std_floor: relative floor of the observed scale (see above).
    """

    length_scale: float = 1.0
    noise_var: float = 1e-4
    target_scale: float | None = None
    std_floor: float = 0.1

    def __post_init__(self):
        for field in ("length_scale", "noise_var", "std_floor"):
            value = getattr(self, field)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"GPConfig.{field} must be a positive finite number, got "
                                 f"{value!r}")
        ts = self.target_scale
        if ts is not None and not (isinstance(ts, int | float) and math.isfinite(ts) and ts > 0):
            raise ValueError(f"GPConfig.target_scale must be None or a positive finite number, "
                             f"got {ts!r}")


class GPPrediction(NamedTuple):
    """GP posterior over the query contexts, in the units of the targets.

    Attributes:
        mu: (m,) posterior mean.
        sigma: (m,) posterior standard deviation (>= 0).
        mean, scale: the standardisation used, y_std = (y - mean) / scale.
    """

    mu: np.ndarray
    sigma: np.ndarray
    mean: float
    scale: float


def target_standardisation(y: Float[np.ndarray, " k"], config: GPConfig) -> tuple[float, float]:
    """(mean, scale) of the targets as documented in GPConfig."""
    mean = float(np.mean(y))
    if config.target_scale is not None:
        return mean, float(config.target_scale)
    floor = max(config.std_floor * float(np.mean(np.abs(y))), 1e-12)
    return mean, max(float(np.std(y)), floor)


def gp_predict(x_train: Float[np.ndarray, "k d"], y_train: Float[np.ndarray, " k"],
               x_query: Float[np.ndarray, "m d"], config: GPConfig = GPConfig()
               ) -> GPPrediction:
    """Posterior mean and std of the GP over `x_query` (NumPy).

    Args:
        x_train: (k, d) embedded trained contexts, k >= 1.
        y_train: (k,) each trained model's loss on its own context (or its performance: the
            standardisation is sign-symmetric, so feeding -y returns -mu and the same sigma).
        x_query: (m, d) embedded candidate contexts.
    Returns:
        GPPrediction with mu, sigma (m,) in the units of y_train.
    """
    x_train = np.atleast_2d(np.asarray(x_train, float))
    y_train = np.asarray(y_train, float).reshape(-1)
    x_query = np.atleast_2d(np.asarray(x_query, float))
    if x_train.shape[0] != y_train.shape[0] or x_train.shape[0] == 0:
        raise ValueError(f"gp_predict: need k >= 1 matching points, got x_train "
                         f"{x_train.shape} and y_train {y_train.shape}")
    if not (np.all(np.isfinite(x_train)) and np.all(np.isfinite(y_train))):
        raise ValueError("gp_predict: training inputs and targets must be finite")
    # here, not at import: a command that fits no GP does not load scikit-learn
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel

    mean, scale = target_standardisation(y_train, config)
    kernel = (ConstantKernel(1.0, constant_value_bounds="fixed")
              * RBF(config.length_scale, length_scale_bounds="fixed"))
    # optimizer=None keeps the kernel fixed (documented; sklearn's annotation says str only)
    gp = GaussianProcessRegressor(kernel=kernel, alpha=config.noise_var,
                                  optimizer=None,  # pyright: ignore[reportArgumentType]
                                  normalize_y=False)
    gp.fit(x_train, (y_train - mean) / scale)
    mu_std, sigma_std = gp.predict(x_query, return_std=True)
    return GPPrediction(mean + scale * mu_std, scale * np.maximum(sigma_std, 0.0), mean, scale)
