"""Reference trajectories: derivatives, smoothness, geometry, speeds, limits and validation."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cnmhe.dynamics import crazyflie21
from cnmhe.trajectories import (
    TRAINING_LINE_END,
    TRAINING_LINE_START,
    TRAJECTORIES,
    Hold,
    Move,
    RampProfile,
    Trajectory,
    figure8,
    hover,
    line,
    make_trajectory,
    square,
)

LO, HI = np.array([0.0, 0.0, 0.0]), np.array([1.5, 1.5, 1.0])  # the test environments
PARAMS = crazyflie21()
ALL = {"hover_c0": hover(0), "hover_c2": hover(2), "square": square(), "figure8": figure8(),
       "line": line()}


@pytest.fixture(scope="module", params=sorted(ALL))
def traj(request) -> Trajectory:
    return ALL[request.param]


def _dense(tr: Trajectory, dt: float = 1e-3):
    t = tr.times(dt)
    return t, tr.sample(t)


def test_derivatives_match_finite_differences(traj):
    t = np.random.default_rng(0).uniform(0.0, traj.duration, 300)
    h = 1e-5
    r, rp, rm = traj.sample(t), traj.sample(t + h), traj.sample(t - h)
    np.testing.assert_allclose((rp.p - rm.p) / (2 * h), r.v, atol=1e-8)
    np.testing.assert_allclose((rp.v - rm.v) / (2 * h), r.a, atol=1e-7)
    np.testing.assert_allclose((rp.a - rm.a) / (2 * h), r.j, atol=1e-6)


def test_no_jumps_at_joins_or_anywhere(traj):
    eps = 1e-9
    for label, t0, _ in traj.phases[1:]:
        before, after = traj.sample(np.array([t0 - eps])), traj.sample(np.array([t0 + eps]))
        for x, y in zip(before[:4], after[:4], strict=True):
            assert np.max(np.abs(x - y)) < 1e-6, label
    # Over a dense grid, each step of p, v, a is bounded by the next derivative times dt.
    dt = 1e-3
    _, r = _dense(traj, dt)
    for x, dx in ((r.p, r.v), (r.v, r.a), (r.a, r.j)):
        step = np.linalg.norm(np.diff(x, axis=0), axis=-1)
        bound = np.linalg.norm(dx, axis=-1).max() * dt
        assert step.max() <= 1.001 * bound + 1e-12


def test_start_end_and_hold_after_the_end(traj):
    first = traj.sample(np.array([-1.0, 0.0]))
    np.testing.assert_allclose(first.p, [traj.start, traj.start])
    for d in first[1:4]:
        np.testing.assert_allclose(d, 0.0, atol=1e-12)
    end = traj.sample(np.array([traj.duration]))
    late = traj.sample(np.array([[traj.duration + 0.5, traj.duration + 60.0]]))
    assert late.p.shape == (1, 2, 3) and late.yaw.shape == (1, 2)
    np.testing.assert_allclose(late.p[0], np.repeat(end.p, 2, axis=0))
    for d in (late.v, late.a, late.j, late.yaw_rate):
        np.testing.assert_array_equal(d, 0.0)
    assert traj.start[2] == 0.0  # every flight starts on the floor


@pytest.mark.parametrize("corner, xy", [(0, (0.2, 0.2)), (1, (1.3, 0.2)), (2, (1.3, 1.3)),
                                        (3, (0.2, 1.3))])
def test_hover_holds_five_seconds_at_half_a_metre_and_lands_at_start(corner, xy):
    tr = hover(corner)
    np.testing.assert_allclose(tr.start, (*xy, 0.0))
    t, r = _dense(tr)
    # Within a nanometre of the top: the hold plus the last and first few ms of the moves.
    at_top = np.linalg.norm(r.p - np.array([*xy, 0.5]), axis=-1) < 1e-9
    assert np.all(np.linalg.norm(r.v[at_top], axis=-1) < 1e-6)
    idx = np.flatnonzero(at_top)
    assert np.all(np.diff(idx) == 1)  # one contiguous hold
    assert t[idx[-1]] - t[idx[0]] == pytest.approx(5.0, abs=0.02)
    (_, h0, h1), = [ph for ph in tr.phases if ph[0] == "hold"]
    assert h1 - h0 == pytest.approx(5.0, abs=1e-12)
    assert r.p[:, 2].max() == pytest.approx(0.5, abs=1e-12)
    np.testing.assert_allclose(r.p[-1], tr.start, atol=1e-12)
    np.testing.assert_allclose(r.p[:, :2], np.broadcast_to(xy, (t.size, 2)), atol=1e-12)


def test_square_visits_the_corners_clockwise():
    tr = square()
    t, r = _dense(tr, 1e-2)
    up = r.p[:, 2] > 0.5 - 1e-9
    x, y = r.p[up, 0], r.p[up, 1]
    # Shoelace area: negative for a clockwise path seen from above (z up); |area| = side^2.
    area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    assert area == pytest.approx(-(1.1**2), rel=1e-3)
    # Where it (nearly) stops at altitude, in time order, merging neighbouring samples.
    slow = up & (np.linalg.norm(r.v, axis=-1) < 1e-3)
    stops = [r.p[i, :2] for i in np.flatnonzero(slow)]
    order = [stops[0]] + [b for a, b in zip(stops, stops[1:], strict=False)
                          if np.linalg.norm(b - a) > 1e-2]
    np.testing.assert_allclose(order, [(0.2, 0.2), (0.2, 1.3), (1.3, 1.3), (1.3, 0.2),
                                       (0.2, 0.2)], atol=1e-4)
    np.testing.assert_allclose(r.p[-1], tr.start, atol=1e-12)


@pytest.mark.parametrize("tr", [square(), line()], ids=["square", "line"])
def test_cruise_speed_is_point_three(tr):
    cruises = [(t0, t1) for label, t0, t1 in tr.phases if label.startswith(("side", "cruise"))]
    assert len(cruises) == (4 if tr.kind == "square" else 1)
    for t0, t1 in cruises:
        t = np.linspace(t0, t1, 2001)
        speed = np.linalg.norm(tr.sample(t).v, axis=-1)
        assert speed.max() == pytest.approx(0.3, rel=0.05)
        assert np.median(speed) == pytest.approx(0.3, rel=0.05)
    np.testing.assert_allclose(tr.sample(np.array([tr.duration])).p[0],
                               (1.5, 0.75, 0.5) if tr.kind == "line" else tr.start, atol=1e-12)


def test_figure8_crosses_its_centre_and_has_the_mean_speed():
    tr = figure8()
    (_, t0, t1), = [ph for ph in tr.phases if ph[0] == "figure8"]
    centre = np.array([0.75, 0.75, 0.5])
    assert 15.0 < t1 - t0 < 25.0
    mid = tr.sample(np.array([(t0 + t1) / 2]))
    np.testing.assert_allclose(mid.p[0], centre, atol=1e-12)  # phase pi: the crossing
    assert np.linalg.norm(mid.v) > 0.3
    t = np.linspace(t0, t1, 20001)
    p = tr.sample(t).p
    mean_speed = np.sum(np.linalg.norm(np.diff(p, axis=0), axis=-1)) / (t1 - t0)
    assert mean_speed == pytest.approx(0.3, rel=0.1)
    assert mean_speed == pytest.approx(0.3, rel=1e-3)  # by construction, tighter than asked
    off = p[:, :2] - centre[:2]
    np.testing.assert_allclose(np.abs(off).max(axis=0), [0.6, 0.6], atol=1e-3)  # fills the space
    # A figure-8, not a loop: both lobes are used (x changes sign) and it is flat.
    assert off[:, 0].min() < -0.59 and off[:, 0].max() > 0.59
    np.testing.assert_allclose(p[:, 2], 0.5, atol=1e-12)


def test_every_trajectory_fits_the_environment_and_the_vehicle():
    for tr in [*ALL.values(), hover(1), hover(3), figure8(loops=2)]:
        tr.check(LO, HI, PARAMS)
        tr.check(LO, HI, PARAMS, margin=0.1 if tr.kind != "line" else 0.0)
        _, r = _dense(tr, 1e-2)
        assert np.all(r.p >= LO - 1e-12) and np.all(r.p <= HI + 1e-12)


def test_check_raises_out_of_bounds():
    tr = line((0.2, 0.75, 0.5), (1.8, 0.75, 0.5))
    with pytest.raises(ValueError, match=r"'line' leaves the flight space at t = .* s: p = "):
        tr.check(LO, HI, PARAMS)
    with pytest.raises(ValueError, match="leaves the flight space"):
        square(margin=0.05).check(LO, HI, PARAMS, margin=0.1)


def test_check_raises_when_too_fast():
    with pytest.raises(ValueError, match=r"thrust .* above the limit .* = 0\.448 N; fix: lower"):
        line(climb_speed=2.0, ramp_s=0.3).check(LO, HI, PARAMS)
    fast8 = figure8(speed=1.4)
    # Peak horizontal acceleration about 8.7 m/s^2: thrust within limits, tilt about 42 deg.
    a = np.linalg.norm(fast8.sample(fast8.times(0.005)).a[..., :2], axis=-1).max()
    assert np.degrees(np.arctan(a / 9.81)) > 35.0
    with pytest.raises(ValueError, match=r"tilt of .* above max_tilt_deg = 35.0 deg; fix: lower"):
        fast8.check(LO, HI, PARAMS)
    fast8.check(LO, HI, PARAMS, max_tilt_deg=60.0, thrust_fraction=0.9)


def test_yaw_option_and_make_trajectory():
    r = hover(1, yaw=0.5).sample(np.linspace(0, 12, 7))
    np.testing.assert_array_equal(r.yaw, 0.5)
    np.testing.assert_array_equal(r.yaw_rate, 0.0)
    for name in TRAJECTORIES:
        tr = make_trajectory(name, LO, HI)
        assert tr.kind == name
    assert make_trajectory("hover", LO, HI, corner=2).name == "hover_c2"
    np.testing.assert_allclose(make_trajectory("line").start,
                               (*TRAINING_LINE_START[:2], 0.0))
    assert TRAINING_LINE_END == (1.5, 0.75, 0.5)


@pytest.mark.parametrize("build, field", [
    (lambda: hover(4), "corner"),
    (lambda: hover(1.0), "corner"),
    (lambda: hover(hold_s=-1.0), "hold_s"),
    (lambda: hover(bounds_lo=(0.0, 0.0)), "bounds_lo"),
    (lambda: square(bounds_hi=(1.5, -1.0, 1.0)), "bounds_hi"),
    (lambda: square(speed=0.0), "speed"),
    (lambda: square(speed=3.5), "speed"),
    (lambda: square(ramp_s=0.0), "ramp_s"),
    (lambda: square(yaw=4.0), "yaw"),
    (lambda: figure8(height=1.2), "height"),
    (lambda: figure8(margin=0.8), "margin"),
    (lambda: figure8(loops=0), "loops"),
    (lambda: figure8(ramp_s=12.0), "ramp_s"),
    (lambda: line(end=TRAINING_LINE_START), "end"),
    (lambda: line(start=(0.0, 0.75, 0.0)), "ground_z"),
    (lambda: line(speed=-1.0), "speed"),
    (lambda: line(start=(0.0, np.nan, 0.5)), "start"),
    (lambda: make_trajectory("circle"), r"allowed: \('hover', 'square', 'figure8', 'line'\)"),
    (lambda: make_trajectory("line", end=(3.0, 0.75, 0.5)), "line end"),
    (lambda: line().sample(np.array([0.0, np.nan])), "t must be finite"),
    (lambda: line().check(LO, HI, PARAMS, margin=-1.0), "margin"),
    (lambda: Trajectory("bad", "custom", (Hold((0.0, 0.0, 0.0), 1.0),
                                          Hold((0.0, 0.0, 0.1), 1.0))), "make them meet"),
    (lambda: Move((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), RampProfile(2.0, 0.5, 1.0)),
     "profile.distance"),
    (lambda: Trajectory("bad", "circle", (Hold((0.0, 0.0, 0.0), 1.0),)), "kind"),
])
def test_bad_arguments_name_the_field(build, field):
    with pytest.raises(ValueError, match=field):
        build()


@given(st.floats(0.01, 10.0), st.floats(0.05, 3.0), st.floats(0.1, 3.0))
def test_ramp_profile_rest_to_rest(distance, rate, ramp_s):
    prof = RampProfile.from_rate(distance, rate, ramp_s)
    assert prof.duration == pytest.approx(ramp_s + distance / prof.rate, rel=1e-12)
    assert prof.rate <= rate
    tau = np.linspace(0.0, prof.duration, max(401, int(50 * prof.duration / ramp_s)))
    s, ds, d2s, d3s = prof.evaluate(tau)
    assert s[0] == 0.0 and s[-1] == pytest.approx(distance, rel=1e-12)
    for d in (ds, d2s, d3s):
        assert abs(d[0]) < 1e-12 and abs(d[-1]) < 1e-9
    assert np.all(ds >= 0.0) and ds.max() <= prof.rate * (1 + 1e-12)
    assert np.all(np.diff(s) >= -1e-12)  # never goes back
    # Trapezoid integration of ds over the whole profile gives the distance.
    assert np.trapezoid(ds, tau) == pytest.approx(distance, rel=1e-4)


def test_move_direction_and_length():
    mv = Move.at_speed((0.0, 0.0, 0.0), (0.3, 0.4, 0.0), 0.25, 0.5)
    assert mv.profile.distance == pytest.approx(0.5)
    p, v, _, _ = mv.evaluate(np.linspace(0.0, mv.duration, 11))
    np.testing.assert_allclose(p[-1], (0.3, 0.4, 0.0), atol=1e-12)
    np.testing.assert_allclose(np.cross(v, [0.6, 0.8, 0.0]), 0.0, atol=1e-12)
