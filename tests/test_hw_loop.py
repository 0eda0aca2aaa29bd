"""The off-board loop over the simulated Crazyflie (sim://): the same flight as `cnmhe fly`,
compiled once, and its records."""

import jax
import numpy as np
import pytest

from cnmhe.dynamics import crazyflie21
from cnmhe.experiments import fly_one, loop_config, resolve_method
from cnmhe.hardware import SimCrazyflie, fly_over_link, sim_programs
from cnmhe.hardware._records import link_log, link_record
from cnmhe.io import validate_log
from cnmhe.sim import environment_scenario
from cnmhe.world import default_lab

pytestmark = pytest.mark.slow  # whole flights: `make test-fast` skips this file

FRAMES = 150  # 3 s: the rise of a hover and the start of its hold
PROGRAMS_BEFORE = []  # the simulated vehicle's compiled frames before the link flight


@pytest.fixture(scope="module")
def lab():
    return default_lab()


@pytest.fixture(scope="module")
def mhe_pair(lab):
    """One hover flown by `cnmhe fly`'s loop and the same over sim://, same seed."""
    m = resolve_method("mhe", lab=lab)
    cfg = loop_config(m, lab)
    sc = environment_scenario(3, "hover", n_frames=FRAMES, lab=lab)
    ref = fly_one(m, sc, 7, cfg=cfg)
    PROGRAMS_BEFORE.append(sim_programs())  # other tests in this process may have compiled
    link = SimCrazyflie(cfg, sc, seed=7)
    link.connect()
    flight = fly_over_link(link, cfg, m.estimator, sc)
    return ref, flight, link


def test_sim_link_flies_the_closed_loops_flight(mhe_pair):
    # The vehicle side is sim.onboard_frame between the simulator's radio links and the off-board
    # side the closed loop's own code, with the same frame keys: the same flight, to round-off.
    ref, flight, link = mhe_pair
    rec = jax.tree.map(lambda x: x[:FRAMES], link_record(flight, link.truth()))
    assert flight.outcome == "completed" and flight.events == []
    assert (flight.phase[:FRAMES] == "fly").all()
    np.testing.assert_allclose(rec.p_w, ref.record.p_w, atol=1e-9)
    np.testing.assert_allclose(rec.F_est_w, ref.record.F_est_w, atol=1e-9)
    np.testing.assert_allclose(rec.F_true_w, ref.record.F_true_w, atol=1e-9)
    np.testing.assert_array_equal(rec.downlink_ok, ref.record.downlink_ok)
    np.testing.assert_array_equal(rec.uplink_ok, ref.record.uplink_ok)
    assert rec.p_w[-1, 2] > 0.4  # it rose: the flight is not a trivial one on the floor
    # the reference ends at 3 s in the air: the vehicle lands on its own, then stops
    assert (flight.phase[FRAMES:] == "land").all() and link.calls[-1][0] == "stop"
    assert link.truth().p_w[-1, 2] < 0.03


def test_nothing_recompiles_in_the_loop(mhe_pair):
    _, flight, _ = mhe_pair
    assert flight.programs == 1  # the off-board step: compiled before take-off, reused
    assert sim_programs() - PROGRAMS_BEFORE[0] <= 1  # the vehicle's frame: once at most
    timing = flight.timing()
    assert timing["frames"] == FRAMES
    assert 0 < timing["p50_ms"] <= timing["p99_ms"] <= timing["max_ms"]


def test_flight_log_is_in_the_schema_and_holds_the_packets(mhe_pair, lab):
    _, flight, _ = mhe_pair
    log = link_log(flight, crazyflie21(), "no_wind", source="test")
    validate_log(log)
    assert len(log.t) == len(flight.t)
    # row k is the packet held in frame k: frame 0 holds the vehicle's initial packet (one
    # frame of latency: nothing has arrived yet)
    assert not log.valid[0] and log.valid[5]
    np.testing.assert_allclose(log.p_w[0], flight.packets.p_w[0])
