"""The true-force oracle: in the loop it returns the previous frame's true disturbance exactly,
unknown truths give zeros, and feeding the truth forward tracks better than feeding nothing."""

import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.estimation import DownlinkMeas, FrameInfo, TrueForceOracle, ZeroEstimator
from cnmhe.experiments._labloop import lab_loop
from cnmhe.sim import sim_key, simulate, training_scenario
from cnmhe.world import default_lab

N_FRAMES = 150  # 3 s: the rise from the floor up into the jet's aim point
SEED = 3


@pytest.fixture(scope="module")
def flights():
    """The oracle and the zero estimator, disturbance-aware, rising into the strong tailwind jet.

    The line starts at its middle (where the jet is aimed), so the 3 s rise ends inside the jet.
    """
    start = default_lab().training_line.middle
    sc = training_scenario("tailwind_high", n_frames=N_FRAMES, start=start)
    cfg = lab_loop(None, disturbance_aware=True)
    return {name: simulate(cfg, est, sc, sim_key(SEED))
            for name, est in (("oracle", TrueForceOracle()), ("zero", ZeroEstimator()))}


def _meas():
    z3 = jnp.zeros(3)
    return DownlinkMeas(z3, z3, jnp.array([1.0, 0.0, 0.0, 0.0]), jnp.zeros(()), z3,
                        jnp.asarray(True))


def _info(F_true_w, tau_true_b):
    z3 = jnp.zeros(3)
    return FrameInfo(jnp.zeros(()), z3, z3, z3, jnp.asarray(F_true_w, float),
                     jnp.asarray(tau_true_b, float), jnp.asarray(-1))


@pytest.mark.slow
def test_in_the_loop_it_returns_the_last_frames_truth_exactly(flights):
    r = flights["oracle"]
    assert not r.crashed.any()
    assert np.abs(r.F_true_w).max() > 0.02  # the jet pushes: the check is not on zeros
    assert np.array_equal(r.F_est_w[1:], r.F_true_w[:-1])
    assert np.array_equal(r.tau_est_b[1:], r.tau_true_b[:-1])
    # before the first frame nothing has been applied yet: the loop's carry starts at zero
    assert np.all(r.F_est_w[0] == 0.0) and np.all(r.tau_est_b[0] == 0.0)


def test_unknown_truths_give_zeros_not_nan():
    oracle = TrueForceOracle()
    state = oracle.init(_meas())
    nan3 = jnp.full(3, jnp.nan)
    for F, tau in ((nan3, nan3), ([0.1, jnp.nan, 0.0], [0.0, 0.0, jnp.inf])):
        _, F_w, tau_b = oracle.update(state, _meas(), _info(F, tau))
        assert np.array_equal(F_w, np.zeros(3)) and np.array_equal(tau_b, np.zeros(3))
    # a known force beside an unknown torque passes: each truth is judged on its own
    _, F_w, tau_b = oracle.update(state, _meas(), _info([0.1, -0.2, 0.3], nan3))
    assert np.array_equal(F_w, [0.1, -0.2, 0.3]) and np.array_equal(tau_b, np.zeros(3))


def test_torque_false_returns_the_force_and_zero_torque():
    oracle = TrueForceOracle(torque=False)
    _, F_w, tau_b = oracle.update(oracle.init(_meas()), _meas(),
                                  _info([0.1, -0.2, 0.3], [1e-3, 2e-3, 3e-3]))
    assert np.array_equal(F_w, [0.1, -0.2, 0.3]) and np.array_equal(tau_b, np.zeros(3))
    _, _, tau_b = TrueForceOracle().update(oracle.init(_meas()), _meas(),
                                           _info([0.1, -0.2, 0.3], [1e-3, 2e-3, 3e-3]))
    assert np.array_equal(tau_b, [1e-3, 2e-3, 3e-3])


@pytest.mark.slow
def test_feeding_the_truth_forward_beats_feeding_nothing(flights):
    def rms(r):
        return float(np.sqrt(np.mean(np.sum((r.p_w - r.p_ref) ** 2, axis=1))))

    # about 0.10 m against 0.12 m on seeds 0..4 (the rise's lag dominates both)
    assert rms(flights["oracle"]) < 0.95 * rms(flights["zero"])
