"""Position from motion capture: the option's parsing, the source against a fake of the
`motioncapture` surface it uses (which calls, at what rate, which body, a body lost), and the
cflib adapter with it (the fake cflib of test_hw_cflib): poses go to `extpos.send_extpose`, a
lost body withholds the state, and the loop treats it as a lost state: hold, then land."""

import importlib.util
import time
from types import SimpleNamespace

import numpy as np
import pytest

from cnmhe.dynamics import crazyflie21
from cnmhe.experiments import loop_config, resolve_method
from cnmhe.hardware import CflibLink, MocapSource, MocapSpec, fly_over_link
from cnmhe.sim import environment_scenario
from cnmhe.world import default_lab
from test_hw_cflib import FakeClock, _values, fake_cflib

URI = "radio://0/80/2M/E7E7E7E7E7"
POSE = ((0.4, 0.5, 0.6), (0.0, 0.0, 0.1, 0.995))  # position, quaternion (x, y, z, w)


class FakeMocap:
    """A connection: each waitForNextFrame() is one frame of `bodies(frame)` (name -> pose, or
    a missing name); `wait` sleeps (the threaded test) or not (the clock is the test's)."""

    def __init__(self, bodies, wait=0.0, fail_after=None):
        self.bodies, self.wait, self.fail_after = bodies, wait, fail_after
        self.frame = 0

    def waitForNextFrame(self):
        if self.fail_after is not None and self.frame >= self.fail_after:
            raise RuntimeError("connection lost")
        if self.wait:
            time.sleep(self.wait)
        self.frame += 1

    @property
    def rigidBodies(self):
        return {name: SimpleNamespace(name=name, position=np.array(p, np.float32),
                                      rotation=SimpleNamespace(x=q[0], y=q[1], z=q[2], w=q[3]))
                for name, (p, q) in self.bodies(self.frame).items()}


def fake_motioncapture(bodies, **kw):
    connects = []

    def connect(system, cfg):
        connects.append((system, dict(cfg)))
        if cfg["hostname"] == "unreachable":
            raise RuntimeError("no route to host")
        mc = FakeMocap(bodies, **kw)
        connects.append(mc)
        return mc

    return SimpleNamespace(connect=connect), connects


@pytest.mark.parametrize("text, spec", [
    ("vicon:192.168.1.10:cf1", MocapSpec("vicon", "192.168.1.10", "cf1")),
    ("optitrack:10.0.0.2", MocapSpec("optitrack", "10.0.0.2", "cf")),
    ("vrpn:lab.local:3883:cf7", MocapSpec("vrpn", "lab.local:3883", "cf7")),
    ("Qualisys:mocap:Crazyflie", MocapSpec("qualisys", "mocap", "Crazyflie")),
])
def test_the_option_parses(text, spec):
    assert MocapSpec.parse(text) == spec


@pytest.mark.parametrize("text, message", [
    ("vicon", r"--mocap 'vicon': give TYPE:HOST\[:BODY\]"),
    ("kinect:1.2.3.4", r"--mocap 'kinect': the system is one of vicon, optitrack"),
    ("vrpn:lab.local:3883", r"'3883' reads as a port; name the rigid body after it: "
                            r"TYPE:HOST:3883:BODY"),
    ("vicon::cf", r"give TYPE:HOST\[:BODY\]"),
])
def test_bad_options_are_refused_naming_the_fix(text, message):
    with pytest.raises(ValueError, match=message):
        MocapSpec.parse(text)


def _steady(frame):
    return {"cf1": POSE, "wand": ((9.0, 9.0, 9.0), (0, 0, 0, 1))}


def test_source_sends_the_bodys_pose_at_most_at_its_rate():
    clock = FakeClock()
    lib, connects = fake_motioncapture(_steady)
    sent = []
    src = MocapSource(MocapSpec("vicon", "192.168.1.10", "cf1"), lambda *a: sent.append(
        (clock(), a)), motioncapture=lib, clock=clock)
    src.open(threaded=False)
    assert connects[0] == ("vicon", {"hostname": "192.168.1.10"})
    for _ in range(200):  # one second of a 200 Hz system
        clock.t += 0.005
        assert src.step()
    assert src.frames == 200 and len(sent) == src.sent == 100  # 100 Hz: every other frame
    (x, y, z), (qx, qy, qz, qw) = POSE
    assert all(a == pytest.approx((x, y, z, qx, qy, qz, qw), abs=1e-7) for _, a in sent)
    np.testing.assert_allclose(np.diff([t for t, _ in sent]), 0.01)  # the wand never sent
    assert src.tracking() and src.bodies_seen == ("cf1", "wand")


def test_a_lost_body_sends_nothing_and_stops_tracking():
    clock = FakeClock()
    gone = range(40, 100)  # frames 40..99 of 200 Hz: 0.3 s without the body
    bodies = lambda k: {} if k in gone else {"cf1": POSE} if k != 120 else {
        "cf1": ((np.nan, 0.0, 0.0), POSE[1])}  # a non-finite pose counts as unseen
    lib, _ = fake_motioncapture(bodies)
    sent, tracking = [], []
    src = MocapSource(MocapSpec("vicon", "h", "cf1"), lambda *a: sent.append(clock()),
                      motioncapture=lib, clock=clock, max_rate_hz=200.0)
    src.open(threaded=False)
    for _ in range(150):
        clock.t += 0.005
        src.step()
        tracking.append(src.tracking())
    t = np.array(sent) - 100.0
    assert not np.any((t > 0.2 + 1e-9) & (t < 0.5 - 1e-9))  # frames 40..99 sent nothing
    assert not np.isclose(t, 0.6).any() and len(sent) == 150 - 60 - 1  # frame 120: NaN
    tr = np.array(tracking)  # tr[i]: after frame i + 1, at 0.005 (i + 1) s
    assert tr[:58].all()  # lost only once unseen for 0.1 s (last seen: frame 39, 0.195 s)
    assert not tr[59:99].any() and tr[99:].all()  # back at frame 100; one NaN frame is no loss


def test_a_failed_connection_is_a_connection_error_and_closes_the_link():
    clock = FakeClock()
    lib, state = fake_cflib(clock)
    mlib, _ = fake_motioncapture(_steady)
    link = CflibLink(URI, cflib=lib, clock=clock, sleep=clock.sleep, motioncapture=mlib,
                     mocap=MocapSpec("optitrack", "unreachable", "cf1"), mocap_threaded=False)
    with pytest.raises(ConnectionError, match=r"--mocap optitrack:unreachable:cf1: cannot "
                                              r"connect to the optitrack system at unreachable"):
        link.connect()
    assert not state.open


@pytest.mark.skipif(importlib.util.find_spec("motioncapture") is not None,
                    reason="motioncapture installed")
def test_without_motioncapture_the_message_says_how_to_install_it():
    src = MocapSource(MocapSpec("vicon", "h"), lambda *a: None)
    with pytest.raises(ImportError, match=r"pip install 'contextual-neuromhe\[hardware\]'"):
        src.open()


def test_threaded_source_streams_until_closed_and_a_dropped_stream_is_lost():
    lib, connects = fake_motioncapture(_steady, wait=0.002, fail_after=40)
    sent = []
    src = MocapSource(MocapSpec("vicon", "h", "cf1"), lambda *a: sent.append(a),
                      motioncapture=lib, max_rate_hz=1000.0)
    src.open()
    deadline = time.monotonic() + 5.0
    while src.error is None and time.monotonic() < deadline:
        time.sleep(0.01)
    src.close()
    assert len(sent) == 40 and connects[1].frame == 40
    assert src.error == "RuntimeError: connection lost" and not src.tracking()


def _adapter(bodies):
    clock = FakeClock()
    lib, state = fake_cflib(clock)
    mlib, _ = fake_motioncapture(bodies)
    link = CflibLink(URI, crazyflie21(), cflib=lib, clock=clock, sleep=clock.sleep,
                     motioncapture=mlib, mocap=MocapSpec("vicon", "h", "cf1"),
                     mocap_threaded=False)
    link.connect()
    return link, state.cf, clock


def test_adapter_forwards_poses_and_withholds_state_while_the_body_is_lost():
    seen = [True]
    link, cf, clock = _adapter(lambda k: {"cf1": POSE} if seen[0] else {})
    assert link.mocap is not None
    clock.t += 0.01
    link.mocap.step()
    (_, what, args), = [c for c in cf.calls if c[1] == "extpose"]
    assert args == pytest.approx((0.4, 0.5, 0.6, 0.0, 0.0, 0.1, 0.995), abs=1e-7)
    cf.emit(10, _values())
    assert link.latest_state() is not None
    items = {name: (ok, detail) for name, ok, detail in link.check()}
    assert items["motion capture"] == (True, "vicon at h: body 'cf1' tracked")
    cf.params["deck.bcFlow2"] = "0"  # no deck: motion capture is the position source
    assert link.check()[1] == ("positioning deck", True, "none (motion capture instead)")
    seen[0] = False
    for _ in range(30):  # 0.15 s of frames without the body
        clock.t += 0.005
        link.mocap.step()
    cf.emit(20, _values())
    assert link.latest_state() is None  # the state of an estimator without its position
    items = {name: (ok, detail) for name, ok, detail in link.check()}
    assert items["motion capture"] == (False, "vicon at h: body 'cf1' not seen (bodies seen: "
                                              "none)")
    link.close()
    assert link.mocap is None


def test_a_flight_that_loses_the_body_holds_then_lands():
    # The fake vehicle tracks each full-state setpoint; a 200 Hz system sees it until 2.0 s.
    # The adapter withholds the state from 2.1 s (0.1 s unseen), the loop holds from 2.3 s
    # (0.2 s without state) for 0.5 s, then the vehicle lands on its own.
    t_lost = 2.0
    clock = FakeClock()
    t0 = clock.t
    lib, state = fake_cflib(clock)
    mlib, _ = fake_motioncapture(lambda k: {"cf1": POSE} if clock.t - t0 < t_lost else {})
    pos = [np.array([0.2, 0.2, 0.0])]

    def sleep(dt):
        for _ in range(4):  # the mocap's frames within the loop's frame
            clock.sleep(dt / 4)
            link.mocap.step()
        cf = state.cf
        for _, what, args in cf.calls[-1:]:
            if what == "full_state":
                pos[0] = np.asarray(args[0], float)
            elif what == "land":
                pos[0] = np.array([pos[0][0], pos[0][1], args[0]])
        x, y, z = pos[0]
        cf.emit(int(round((clock.t - t0) * 1000)), _values(**{
            "stateEstimate.x": x, "stateEstimate.y": y, "stateEstimate.z": z, "gyro.x": 0.0,
            "gyro.y": 0.0, "gyro.z": 0.0}))

    link = CflibLink(URI, crazyflie21(), cflib=lib, clock=clock, sleep=sleep,
                     motioncapture=mlib, mocap=MocapSpec("vicon", "h", "cf1"),
                     mocap_threaded=False)
    link.connect()
    sleep(0.02)  # on the floor: tracked, streaming
    lab = default_lab()
    m = resolve_method("base", lab=lab)
    cfg = loop_config(m, lab)
    sc = environment_scenario(3, "hover", n_frames=250, lab=lab)
    flight = fly_over_link(link, cfg, m.estimator, sc)
    assert flight.outcome == "landed: state_lost"
    (ev,) = flight.events
    # (the loop's clock starts a frame after the vehicle's)
    assert ev.kind == "state_lost" and t_lost + 0.2 < ev.t <= t_lost + 0.1 + 0.2 + 0.02, ev.t
    assert (flight.phase == "hold").sum() == 25
    calls = state.cf.calls
    whats = [w for _, w, _ in calls]
    assert "land" in whats and whats[-1] == "stop"
    poses = np.array([t for t, w, _ in calls if w == "extpose"]) - t0
    assert poses.max() < t_lost  # nothing sent once the body was gone
    rate = np.sum(poses > 0.5) / (t_lost - 0.5)
    assert rate == pytest.approx(100.0, rel=0.05)  # 100 Hz from a 200 Hz system
