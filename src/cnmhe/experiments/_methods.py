"""The flight methods: which off-board estimator feeds the controller, and whether the
controller uses its disturbance estimate."""

from __future__ import annotations

from dataclasses import dataclass

from cnmhe.estimation import ZeroEstimator

METHODS = ("base", "mhe", "neuromhe", "one", "k", "full", "random-k", "kmedian-k")


@dataclass(frozen=True)
class Method:
    """A method of the evaluation: an estimator and the controller's use of it."""

    name: str
    estimator: object
    disturbance_aware: bool
    has_estimate: bool


def check_method(name: str) -> str:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; allowed: {', '.join(METHODS)}")
    return name


def base_method() -> Method:
    """The paper's Base Controller: EKF + disturbance-unaware Lee, no disturbance estimate."""
    return Method("base", ZeroEstimator(), disturbance_aware=False, has_estimate=False)
