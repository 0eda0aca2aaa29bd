"""Recomputing the ticks in reverse mode (`onboard_frame(..., remat=True)`, what the closed-loop
loss runs) gives the gradient of storing them, and the closed-loop loss does run it.

One on-board frame (10 ticks) in the jet of tailwind_high: the gradient of the frame's end
position, mean aerodynamic force and EKF velocity in the force estimate it was sent and in its
start velocity. The closed-loop loss's gradient through the remat path is checked against
finite differences in test_closed_loop_grad.py."""

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.estimation import ZeroEstimator
from cnmhe.experiments._labloop import lab_loop
from cnmhe.sim import command, init_carry, onboard_frame, route_scenario, run_frames
from cnmhe.sim._closed_loop import _setpoint
from cnmhe.sim._windows import window_loss

K = 40  # a frame of the route inside the jet
F0 = jnp.array([0.01, -0.02, 0.005])
V0 = jnp.array([0.3, -0.1, 0.05])


def _setup():
    cfg = lab_loop(None, disturbance_aware=True)
    sc = route_scenario("tailwind_high", n_frames=50)
    return cfg, sc, init_carry(cfg, ZeroEstimator(), sc, jax.random.key(3))


def _objective(remat: bool):
    cfg, sc, carry = _setup()
    # airborne at the reference point of frame K, rotors near hover speed
    on = carry.onboard
    on = on._replace(plant=on.plant._replace(p_w=sc.ref_p[K], rotor_speed=jnp.full(4, 2200.0)))
    k_s, k_g = jax.random.split(jax.random.key(11))

    def objective(F_est, v0):
        on0 = on._replace(plant=on.plant._replace(v_w=v0))
        up = command(cfg, _setpoint(sc, K), F_est, jnp.zeros(3))
        new, fo = onboard_frame(cfg, sc, on0, up, K, k_s, k_g, remat=remat)
        w = jnp.arange(1.0, 4.0)
        return jnp.sum(w * new.plant.p_w) + jnp.sum(w * fo.F_true_w) + jnp.sum(new.ekf.v_w)

    return objective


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
    cfg, sc, carry = _setup()
    sc = jax.tree.map(lambda a: a[:3] if a.shape[:1] == sc.ref_p.shape[:1] else a, sc)
    est = ZeroEstimator()
    assert _has_remat(lambda c: window_loss(cfg, est, sc, c, 0), carry)
    assert not _has_remat(lambda c: run_frames(cfg, est, sc, c, 0), carry)


@pytest.mark.slow  # two gradient programs of their own
def test_recomputed_ticks_give_the_stored_ticks_gradient():
    grad = lambda remat: jax.jit(jax.value_and_grad(_objective(remat), argnums=(0, 1)))(F0, V0)
    value_s, (gF_s, gv_s) = grad(False)
    value_r, (gF_r, gv_r) = grad(True)
    np.testing.assert_allclose(float(value_r), float(value_s), rtol=1e-13)
    # the force estimate and the start velocity both move the frame's end (no vacuous check)
    assert np.all(np.abs(np.asarray(gF_s)) > 1e-6) and np.all(np.abs(np.asarray(gv_s)) > 1e-4)
    np.testing.assert_allclose(np.asarray(gF_r), np.asarray(gF_s), rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(np.asarray(gv_r), np.asarray(gv_s), rtol=1e-10, atol=1e-14)
