"""The closed-loop loss recomputes its ticks in reverse mode (`run_frames(..., remat=True)`), and
a flight does not.

The values are checked elsewhere: the loss's gradient, through this path, against central
finite differences of the same rollout (test_closed_loop_grad.py). Recomputing against storing
(the same gradient to 2e-12, docs/training.md) was measured once rather than kept as a test: it
compiles two gradient programs of its own, 70 s of the suite on two cores."""

import jax
import jax.extend

from cnmhe.estimation import ZeroEstimator
from cnmhe.experiments._labloop import lab_loop
from cnmhe.sim import init_carry, route_scenario, run_frames
from cnmhe.sim._windows import window_loss


def _primitives(jaxpr) -> set[str]:
    """Every primitive's name in a jaxpr and in the jaxprs nested in its equations."""
    names = set()
    for eqn in jaxpr.eqns:
        names.add(eqn.primitive.name)
        for sub in jax.extend.core.jaxprs_in_params(eqn.params):
            names |= _primitives(sub)
    return names


def _has_remat(fn, *args) -> bool:
    return any(n.startswith(("remat", "checkpoint")) for n in
               _primitives(jax.make_jaxpr(fn)(*args).jaxpr))


def test_the_closed_loop_loss_recomputes_its_ticks_and_a_flight_does_not():
    cfg = lab_loop(None, disturbance_aware=True)
    sc = route_scenario("tailwind_high", n_frames=3)
    est = ZeroEstimator()
    carry = init_carry(cfg, est, sc, jax.random.key(3))
    assert _has_remat(lambda c: window_loss(cfg, est, sc, c, 0), carry)
    assert not _has_remat(lambda c: run_frames(cfg, est, sc, c, 0), carry)
