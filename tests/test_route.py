"""The cross route: inside the training space, through the jet's aim point at cruise speed in
all four headings, two hovers there, smooth, as long as documented; its scenario is a training
scenario of the same context."""

import jax
import numpy as np
import pytest

from cnmhe.sim import FRAME_DT, ROUTE_FRAMES, n_frames_for, route_scenario, training_scenario
from cnmhe.sim._route import route_trajectory
from cnmhe.trajectories import cross
from cnmhe.world import default_lab

LAB = default_lab()
CENTRE = np.asarray(LAB.training_line.middle)
DT = 1e-3  # s: the fine grid the continuity and crossing checks sample


@pytest.fixture(scope="module")
def fine():
    """The default route and its reference every millisecond."""
    traj = route_trajectory()
    t = np.arange(0.0, traj.duration + DT / 2, DT)
    return traj, t, traj.sample(t)


def test_the_route_stays_inside_the_training_space(fine):
    _, _, ref = fine
    lo, hi = (np.asarray(b) for b in LAB.training_bounds)
    assert np.all(ref.p >= lo - 1e-12) and np.all(ref.p <= hi + 1e-12)


@pytest.mark.parametrize("heading", [(1, 0), (-1, 0), (0, 1), (0, -1)])
def test_it_crosses_the_centre_at_cruise_speed_in_every_heading(fine, heading):
    _, t, ref = fine
    u = np.array([*heading, 0.0])
    near = np.linalg.norm(ref.p - CENTRE, axis=1) < 1e-3
    speed = np.linalg.norm(ref.v, axis=1)
    along = ref.v @ u
    crossing = near & (speed > 0.29) & (along > 0.999 * speed)
    assert crossing.any(), heading
    assert np.allclose(speed[crossing], LAB.training_line.speed, atol=1e-9)
    # one pass through the centre in this heading, not a stop there: ~2 mm of travel in 1 ms steps
    assert 5 <= crossing.sum() <= 8, crossing.sum()
    assert np.ptp(t[crossing]) < 0.01


def test_it_hovers_at_the_centre_twice_for_hover_s():
    hover_s = 1.5
    traj = route_trajectory(hover_s=hover_s)
    hovers = [(t0, t1) for label, t0, t1 in traj.phases if label.startswith("hover")]
    assert len(hovers) == 2
    for t0, t1 in hovers:
        assert t1 - t0 == pytest.approx(hover_s)
        ref = traj.sample(np.linspace(t0, t1, 101))
        assert np.allclose(ref.p, CENTRE, atol=1e-12)
        assert np.all(ref.v == 0.0) and np.all(ref.a == 0.0)


def test_p_v_a_are_continuous(fine):
    _, _, ref = fine
    # a jump bounded by the largest slope times DT (speed 0.3 m/s, |a| < 1 m/s^2, |j| < 5 m/s^3)
    for x, limit in ((ref.p, 0.31 * DT), (ref.v, 1.0 * DT), (ref.a, 5.0 * DT)):
        assert np.max(np.linalg.norm(np.diff(x, axis=0), axis=1)) < limit


def test_duration_is_the_documented_formula_and_forty_seconds_by_default(fine):
    traj, _, _ = fine
    assert traj.duration == pytest.approx(40.0)
    h, v, tr, hover_s, rise = 0.45, 0.25, 0.8, 3.0, 0.4
    other = cross((0.0, 0.0, rise), h, v, hover_s=hover_s, ramp_s=tr, climb_speed=0.2)
    assert other.duration == pytest.approx(tr + rise / 0.2 + 8 * tr + 12 * h / v
                                           + 2 * hover_s + 1.0)
    assert other.kind == "custom" and np.all(other.sample(np.array([0.0])).yaw == 0.0)


def test_route_frames_are_whole_windows_covering_the_route(fine):
    traj, _, _ = fine
    assert ROUTE_FRAMES % 100 == 0
    assert (ROUTE_FRAMES - 1) * FRAME_DT >= traj.duration
    # the smallest multiple at or above the default frame count (the route and its tail)
    assert ROUTE_FRAMES - 100 < n_frames_for(traj) <= ROUTE_FRAMES
    assert route_scenario("no_wind", n_frames=ROUTE_FRAMES).ref_p.shape == (ROUTE_FRAMES, 3)


def test_route_scenario_is_a_training_scenario_of_the_context():
    name = "tailwind_high"
    sc, line = route_scenario(name), training_scenario(name)
    assert int(sc.fixed_context) == LAB.context_by_name(name).index == int(line.fixed_context)
    fans, fans_line = jax.tree.leaves(sc.field), jax.tree.leaves(line.field)
    assert len(fans) == len(fans_line) > 0
    assert all(np.array_equal(a, b) for a, b in zip(fans, fans_line, strict=True))
    assert np.array_equal(sc.bounds_lo, line.bounds_lo)
    assert np.array_equal(sc.bounds_hi, line.bounds_hi)
    assert np.array_equal(sc.label_winds, line.label_winds)
    assert np.allclose(sc.p0, CENTRE - [0.6, 0.0, 0.5])  # on the floor below A


@pytest.mark.parametrize("kw, field", [
    ({"half_length": 0.0}, "half_length"), ({"half_length": -1.0}, "half_length"),
    ({"speed": 0.0}, "speed"), ({"hover_s": -1.0}, "hover_s"),
    ({"hover_s": float("nan")}, "hover_s"), ({"ground_z": 0.5}, "ground_z"),
    ({"climb_speed": 0.0}, "climb_speed"), ({"ramp_s": 0.0}, "ramp_s"), ({"yaw": 4.0}, "yaw"),
])
def test_bad_arguments_name_the_field(kw, field):
    with pytest.raises(ValueError, match=field):
        cross((0.75, 0.75, 0.5), **kw)


def test_bad_centre_and_a_route_leaving_the_space_are_refused():
    with pytest.raises(ValueError, match="centre"):
        cross((0.75, 0.75))
    with pytest.raises(ValueError, match="half_length"):
        route_scenario("no_wind", half_length=1.5)
    with pytest.raises(ValueError, match="unknown context"):
        route_scenario("gale")
