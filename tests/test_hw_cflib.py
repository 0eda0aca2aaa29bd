"""The cflib adapter against a fake of the cflib surface it uses (no cflib import): the log
blocks it builds (names, types, sizes within a log packet), the state it assembles from them,
the commander calls it makes and their rate."""

import importlib.util
from types import SimpleNamespace

import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.control import Setpoint
from cnmhe.dynamics import RotorGeometry, crazyflie21
from cnmhe.experiments import loop_config, resolve_method
from cnmhe.hardware import VehicleLink, fly_over_link
from cnmhe.hardware._cflib import LOG_PAYLOAD_BYTES, TYPE_BYTES, CflibLink
from cnmhe.io import ThrustMap
from cnmhe.sim import Uplink, environment_scenario
from cnmhe.world import default_lab

# The firmware's table of contents for the variables the adapter may ask for: their stored types.
TOC = {"stateEstimate": {n: "float" for n in ("x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy",
                                                "qz")},
       "gyro": {n: "float" for n in "xyz"},
       "motor": {f"m{i}": "uint16_t" for i in range(1, 5)},
       "pm": {"vbat": "float"}}


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t

    def sleep(self, dt):
        assert dt > 0
        self.t += dt


class FakeLogConfig:
    def __init__(self, name, period_in_ms):
        self.name, self.period_in_ms = name, period_in_ms
        self.variables = []  # (name, fetch type)
        self.callbacks = []
        self.data_received_cb = SimpleNamespace(add_callback=self.callbacks.append)
        self.started = False

    def add_variable(self, name, fetch_as=None):
        self.variables.append((name, fetch_as))

    def start(self):
        self.started = True

    def stop(self):
        self.started = False


class FakeCf:
    def __init__(self, clock, toc):
        self.calls = []  # (time, what, args)
        self.params = {"deck.bcFlow2": "1", "deck.bcLighthouse4": "0",
                       "stabilizer.estimator": "2"}
        self.configs = []
        rec = lambda what: (lambda *a, **k: self.calls.append((clock(), what, a)))
        self.commander = SimpleNamespace(
            send_full_state_setpoint=rec("full_state"), send_setpoint=rec("rpyt"),
            send_notify_setpoint_stop=rec("notify_stop"), send_stop_setpoint=rec("stop"))
        self.high_level_commander = SimpleNamespace(takeoff=rec("takeoff"), land=rec("land"))
        self.extpos = SimpleNamespace(send_extpose=rec("extpose"))
        self.param = SimpleNamespace(set_value=lambda n, v: self.params.__setitem__(n, v),
                                     get_value=lambda n: self.params.get(n, "0"))

        def add_config(conf):
            for name, _ in conf.variables:  # cflib refuses a variable the TOC lacks
                group, var = name.split(".")
                if var not in toc.get(group, {}):
                    raise KeyError(name)
            self.configs.append(conf)

        self.log = SimpleNamespace(add_config=add_config,
                                   toc=SimpleNamespace(toc={g: dict(v) for g, v in toc.items()}))

    def emit(self, timestamp_ms, values):
        """The firmware sends every block once with these values (a dict name -> value)."""
        for conf in self.configs:
            data = {n: values[n] for n, _ in conf.variables}
            for cb in conf.callbacks:
                cb(timestamp_ms, data, conf)


def fake_cflib(clock, toc=TOC):
    state = SimpleNamespace(drivers=0, uri=None, cf=None, open=False)

    class SyncCrazyflie:
        def __init__(self, uri, cf):
            state.uri, self.cf = uri, cf
            state.cf = cf

        def open_link(self):
            state.open = True

        def close_link(self):
            state.open = False

    def init_drivers():
        state.drivers += 1

    lib = SimpleNamespace(crtp=SimpleNamespace(init_drivers=init_drivers),
                          Crazyflie=lambda rw_cache=None: FakeCf(clock, toc),
                          LogConfig=FakeLogConfig, SyncCrazyflie=SyncCrazyflie)
    return lib, state


@pytest.fixture
def connected():
    clock = FakeClock()
    lib, state = fake_cflib(clock)
    link = CflibLink("radio://0/80/2M/E7E7E7E7E7", crazyflie21(), cflib=lib, clock=clock,
                     sleep=clock.sleep)
    link.connect()
    return link, state.cf, clock, state


def _values(pwm=(30000, 30000, 30000, 30000), **over):
    v = {"stateEstimate.x": 0.5, "stateEstimate.y": -0.25, "stateEstimate.z": 0.75,
         "stateEstimate.vx": 0.1, "stateEstimate.vy": 0.2, "stateEstimate.vz": -0.3,
         "stateEstimate.qw": 1.0, "stateEstimate.qx": 0.0, "stateEstimate.qy": 0.0,
         "stateEstimate.qz": 0.0, "gyro.x": 90.0, "gyro.y": -45.0, "gyro.z": 180.0,
         "pm.vbat": 3.95}
    v.update({f"motor.m{i + 1}": p for i, p in enumerate(pwm)})
    v.update(over)
    return v


def test_it_is_a_vehicle_link(connected):
    assert isinstance(connected[0], VehicleLink)


def test_log_blocks_names_types_sizes_and_rate(connected):
    _, cf, _, state = connected
    assert state.open and state.drivers == 1 and state.uri == "radio://0/80/2M/E7E7E7E7E7"
    blocks = {c.name: c for c in cf.configs}
    assert set(blocks) == {"cnmhe_posvel", "cnmhe_att", "cnmhe_motors"}
    assert all(c.period_in_ms == 10 and c.started for c in cf.configs)  # 100 Hz, running
    assert blocks["cnmhe_posvel"].variables == [
        (f"stateEstimate.{n}", "float") for n in ("x", "y", "z", "vx", "vy", "vz")]
    assert blocks["cnmhe_att"].variables == (
        [(f"stateEstimate.q{n}", "float") for n in "wxyz"]
        + [(f"gyro.{n}", "FP16") for n in "xyz"])
    assert blocks["cnmhe_motors"].variables == (
        [(f"motor.m{i}", "uint16_t") for i in range(1, 5)] + [("pm.vbat", "float")])
    sizes = {c.name: sum(TYPE_BYTES[t] for _, t in c.variables) for c in cf.configs}
    assert sizes == {"cnmhe_posvel": 24, "cnmhe_att": 22, "cnmhe_motors": 12}
    assert max(sizes.values()) <= LOG_PAYLOAD_BYTES == 26
    assert cf.params["commander.enHighLevel"] == "1"


def test_state_from_the_blocks_in_si_units(connected):
    link, cf, _, _ = connected
    assert link.latest_state() is None  # nothing logged yet
    cf.emit(1234, _values())
    pkt = link.latest_state()
    np.testing.assert_allclose(pkt.p_w, [0.5, -0.25, 0.75])
    np.testing.assert_allclose(pkt.v_w, [0.1, 0.2, -0.3])
    np.testing.assert_allclose(pkt.q_wb, [1, 0, 0, 0])
    np.testing.assert_allclose(pkt.omega_b, np.radians([90.0, -45.0, 180.0]))
    assert pkt.t == pytest.approx(1.234)
    # four equal motor commands: thrust 4 F(c) and no moment (hand-derived)
    F1 = ThrustMap.crazyflie_forster()(np.array(30000.0))
    assert pkt.f == pytest.approx(4 * float(F1))
    np.testing.assert_allclose(pkt.M_b, 0.0, atol=1e-12)
    assert link.latest_state() is None  # the same timestamp is not a new packet
    assert link.battery_v() == pytest.approx(3.95)


def test_unequal_motors_give_the_geometrys_moment(connected):
    link, cf, _, _ = connected
    pwm = np.array([32000.0, 28000.0, 31000.0, 29000.0])
    cf.emit(10, _values(pwm=tuple(pwm)))
    pkt = link.latest_state()
    p = crazyflie21()
    wrench = np.asarray(RotorGeometry.from_params(p).allocation) @ \
        ThrustMap.crazyflie_forster()(pwm)
    assert pkt.f == pytest.approx(wrench[0])
    np.testing.assert_allclose(pkt.M_b, wrench[1:])
    assert np.abs(pkt.M_b).max() > 1e-5  # not trivially zero


def test_full_state_setpoint_carries_the_force_estimate_and_runs_at_50_hz(connected):
    link, cf, clock, _ = connected
    m = float(crazyflie21().mass)
    F_hat = np.array([0.01, -0.02, 0.005])
    a_ref = np.array([0.3, 0.0, -0.1])
    yaw, yaw_rate = 0.4, 0.1
    z3 = jnp.zeros(3)
    sp = Setpoint(jnp.array([1.0, 2.0, 0.5]), jnp.array([0.1, 0.0, 0.0]), jnp.asarray(a_ref),
                  z3, jnp.asarray(yaw), jnp.asarray(yaw_rate))
    for _ in range(50):  # one second of the loop
        link.send_setpoint(Uplink(sp, jnp.asarray(F_hat), z3))  # the "direct" path's packet
        link.wait_frame()
    calls = [c for c in cf.calls if c[1] == "full_state"]
    assert len(calls) == 50
    _, _, (pos, vel, acc, quat, rr, pr, yr) = calls[0]
    np.testing.assert_allclose(pos, [1.0, 2.0, 0.5])
    np.testing.assert_allclose(vel, [0.1, 0.0, 0.0])
    np.testing.assert_allclose(acc, a_ref - F_hat / m)  # a_ref - F_hat / m
    np.testing.assert_allclose(quat, [0, 0, np.sin(yaw / 2), np.cos(yaw / 2)])  # [qx qy qz qw]
    assert (rr, pr) == (0.0, 0.0) and yr == pytest.approx(np.degrees(yaw_rate))  # deg/s
    times = np.array([c[0] for c in calls])
    np.testing.assert_allclose(np.diff(times), 0.02)  # 50 Hz


def test_camera_path_packet_sends_its_acceleration_as_it_is(connected):
    # the camera path's uplink holds a = -F_hat / m and no force: the same feed-forward
    link, cf, _, _ = connected
    m = float(crazyflie21().mass)
    F_hat = np.array([0.01, -0.02, 0.005])
    z3 = jnp.zeros(3)
    sp = Setpoint(jnp.ones(3), z3, jnp.asarray(-F_hat / m), z3, jnp.asarray(0.0),
                  jnp.asarray(0.0))
    link.send_setpoint(Uplink(sp, z3, z3))
    acc = cf.calls[-1][2][2]
    np.testing.assert_allclose(acc, -F_hat / m)


def test_land_hands_over_to_the_high_level_commander_and_stop_stops(connected):
    link, cf, _, _ = connected
    link.land(0.0, 2.0)
    link.stop()
    assert [(w, a) for _, w, a in cf.calls] == [("notify_stop", ()), ("land", (0.0, 2.0)),
                                               ("stop", ())]


def test_wait_frame_keeps_the_frame_clock_and_resyncs_when_late(connected):
    link, _, clock, _ = connected
    link.wait_frame()
    t0 = clock.t
    link.wait_frame()
    assert clock.t == pytest.approx(t0 + 0.02)
    clock.t += 0.5  # the loop stalled
    link.wait_frame()
    assert clock.t == pytest.approx(t0 + 0.02 + 0.5 + 0.02)


def test_link_quality_counts_the_blocks_of_the_last_second(connected):
    link, cf, clock, _ = connected
    for k in range(50):  # half the packets of a second arrive
        cf.emit(k * 20, _values())
        clock.t += 0.02
    assert link.link_quality() == pytest.approx(0.5, abs=0.02)


def test_check_lists_what_is_missing():
    clock = FakeClock()
    toc = {g: dict(v) for g, v in TOC.items()}
    del toc["gyro"]["z"]
    lib, _ = fake_cflib(clock, toc)
    link = CflibLink("radio://0/80/2M/E7E7E7E7E7", cflib=lib, clock=clock, sleep=clock.sleep)
    with pytest.raises(ConnectionError, match=r"the firmware logs no gyro\.z; update it"):
        link.connect()


@pytest.mark.skipif(importlib.util.find_spec("cflib") is not None, reason="cflib installed")
def test_without_cflib_the_message_says_how_to_install_it():
    link = CflibLink("radio://0/80/2M/E7E7E7E7E7")
    with pytest.raises(ImportError, match=r"pip install 'contextual-neuromhe\[hardware\]'"):
        link.connect()


def test_check_reports_decks_estimator_and_battery(connected):
    link, cf, _, _ = connected
    cf.emit(10, _values())
    items = {name: (ok, detail) for name, ok, detail in link.check()}
    assert items["log variables"] == (True, "all present")
    assert items["positioning deck"] == (True, "deck.bcFlow2")
    assert items["estimator"][0] and items["battery"] == (True, "3.95 V")
    cf.params["deck.bcFlow2"] = "0"
    cf.params["stabilizer.estimator"] = "1"
    items = {name: (ok, detail) for name, ok, detail in link.check()}
    assert not items["positioning deck"][0] and not items["estimator"][0]


def test_a_flight_over_the_adapter_streams_setpoints_at_50_hz_then_lands():
    # A fake vehicle that tracks every setpoint perfectly: each frame it logs the last
    # full-state position. The loop over the adapter: 50 Hz setpoints, then the high-level
    # landing (the 3 s reference ends in the air), then the motors' stop.
    clock = FakeClock()
    lib, state = fake_cflib(clock)
    pos = [np.array([0.2, 0.2, 0.0])]

    def sleep(dt):
        clock.sleep(dt)
        cf = state.cf
        for _, what, args in cf.calls[-1:]:
            if what == "full_state":
                pos[0] = np.asarray(args[0], float)
            elif what == "land":
                pos[0] = np.array([pos[0][0], pos[0][1], args[0]])
        x, y, z = pos[0]
        cf.emit(int(clock.t * 1000), _values(**{"stateEstimate.x": x, "stateEstimate.y": y,
                                                "stateEstimate.z": z, "gyro.x": 0.0,
                                                "gyro.y": 0.0, "gyro.z": 0.0}))

    link = CflibLink("radio://0/80/2M/E7E7E7E7E7", crazyflie21(), cflib=lib, clock=clock,
                     sleep=sleep)
    link.connect()
    sleep(0.01)  # the vehicle streams its state on the floor
    lab = default_lab()
    m = resolve_method("base", lab=lab)
    cfg = loop_config(m, lab)
    sc = environment_scenario(3, "hover", n_frames=250, lab=lab)
    flight = fly_over_link(link, cfg, m.estimator, sc, n_frames=150)
    whats = [w for _, w, _ in state.cf.calls]
    assert whats[:150] == ["full_state"] * 150
    assert whats[150:152] == ["notify_stop", "land"] and whats[-1] == "stop"
    t = np.array([c[0] for c in state.cf.calls[:150]])
    np.testing.assert_allclose(np.diff(t), 0.02)  # 50 Hz on the frame clock
    # what was sent is the reference (base: no feed-forward), tracked by the fake
    sent_p = np.array([c[2][0] for c in state.cf.calls[:150]])
    np.testing.assert_allclose(sent_p, np.asarray(sc.ref_p)[:150], atol=1e-12)
    assert flight.outcome == "completed" and flight.valid[1:150].all()
