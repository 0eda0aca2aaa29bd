"""Each safety check of the off-board loop triggered on the simulated Crazyflie, with the
landing (or motor stop) it produced, checked against the simulator's truth."""

import dataclasses

import numpy as np
import pytest

from cnmhe.experiments import loop_config, resolve_method
from cnmhe.hardware import FlightRefused, Safety, SimCrazyflie, SimFaults, fly_over_link
from cnmhe.sim import environment_scenario
from cnmhe.world import default_lab

FRAMES = 250  # 5 s of a hover: its rise (about 3 s) and the start of its hold
DT = 0.02


@pytest.fixture(scope="module")
def setup():
    lab = default_lab()
    m = resolve_method("base", lab=lab)
    cfg = loop_config(m, lab)
    sc = environment_scenario(3, "hover", n_frames=FRAMES, lab=lab)
    return m, cfg, sc


def _fly(setup, *, faults=None, vbat0=4.1, fence_sc=None, progress=None, safety=None,
         cfg=None):
    m, cfg_, sc = setup
    cfg = cfg or cfg_
    link = SimCrazyflie(cfg, sc, seed=3, vbat0=vbat0, faults=faults)
    link.connect()
    flight = fly_over_link(link, cfg, m.estimator, fence_sc or sc, safety=safety,
                           progress=progress)
    return link, flight


def _calls(link):
    return [what for what, _ in link.calls]


def test_low_battery_refuses_take_off(setup):
    m, cfg, sc = setup
    link = SimCrazyflie(cfg, sc, vbat0=3.4)
    link.connect()
    with pytest.raises(FlightRefused, match=r"battery 3\.40 V is below the take-off limit "
                                            r"3\.70 V \(--min-battery\)"):
        fly_over_link(link, cfg, m.estimator, sc)
    assert link.calls == [] and link.time_s == 0.0  # nothing flew


def test_geofence_breach_lands(setup):
    _, _, sc = setup
    # a fence 0.3 m high (no margin): the hover's rise to 0.5 m leaves it
    fence = sc._replace(bounds_hi=sc.bounds_hi.at[2].set(0.3))
    link, flight = _fly(setup, fence_sc=fence, safety=Safety(fence_margin_m=0.0))
    truth = link.truth()
    assert flight.outcome == "landed: geofence"
    (ev,) = flight.events
    assert ev.kind == "geofence" and ev.action == "land"
    k = round(ev.t / DT)
    # the state that tripped it is the first above the fence (one frame of radio latency)
    assert flight.packets.p_w[k, 2] > 0.3 >= flight.packets.p_w[k - 1, 2]
    assert _calls(link) == ["land", "stop"]
    assert truth.p_w[:, 2].max() < 0.4  # it turned back near the fence
    assert truth.p_w[-1, 2] < 0.02 and not truth.crashed.any()  # landed, on the floor
    assert (flight.phase[k:] == "land").all()


def test_state_loss_holds_then_lands(setup):
    t_loss = 3.6  # in the hover's hold at 0.5 m
    link, flight = _fly(setup, faults=SimFaults(state_outage_s=(t_loss, 99.0)))
    truth = link.truth()
    assert flight.outcome == "landed: state_lost"
    (ev,) = flight.events
    assert ev.kind == "state_lost"
    # the last packet arrives at t_loss (one frame of latency); 200 ms later the loop reacts
    assert flight.valid[round(t_loss / DT)] and not flight.valid[round(t_loss / DT) + 1]
    assert ev.t == pytest.approx(t_loss + 0.2, abs=DT / 2)
    hold = flight.phase == "hold"
    assert hold.sum() == round(0.5 / DT) and flight.sent[hold].all()
    assert np.ptp(flight.p_ref[hold], axis=0).max() == 0.0  # the last setpoint, held
    land_t = dict((w, t) for w, t in link.calls)["land"]
    assert land_t == pytest.approx(ev.t + 0.5, abs=DT / 2)
    assert not flight.valid[round(ev.t / DT):].any()  # no state came back
    k_land = round(land_t / DT)
    z_hold = truth.p_w[round(ev.t / DT):k_land, 2]
    assert np.ptp(z_hold) < 0.03  # the hold held its height
    assert truth.p_w[-1, 2] < 0.02 and not truth.crashed.any()  # landed blind, on its own
    assert _calls(link) == ["land", "stop"]


@pytest.mark.slow
def test_tilt_stops_the_motors(setup):
    # a knock of 30 rad/s about x tilts it past 30 degrees (the controller brakes it before
    # 90, where the simulator would call it a crash); the test's limit is 30 degrees
    # The simulator calls a flight crashed (and freezes it) beyond 90 degrees; a stopped
    # vehicle tumbles, so here only a vehicle upside down counts, and it falls to the floor.
    cfg = dataclasses.replace(setup[1], crash_tilt_deg=180.0)
    t_knock = 2.5
    link, flight = _fly(setup, faults=SimFaults(knock_at_s=t_knock,
                                                knock_rate_b=(30.0, 0.0, 0.0)),
                        safety=Safety(max_tilt_deg=30.0), cfg=cfg)
    assert flight.outcome == "stopped: tilt"
    (ev,) = flight.events
    assert ev.kind == "tilt" and ev.action == "stop"
    assert t_knock < ev.t <= t_knock + 0.1  # within a few frames of the knock
    assert _calls(link) == ["stop"]  # no landing: the motors stop at once
    for _ in range(25):  # 0.5 s more of the world: without thrust it falls
        link.wait_frame()
    truth = link.truth()
    k_stop = dict(link.calls)["stop"] / DT
    k0 = round(k_stop) + 3  # the motors' lag: thrust is gone a few frames after the stop
    # it falls freely (vertical acceleration -g) until it meets the floor, and stays there
    on_floor = truth.p_w[k0:, 2] <= 1e-9
    assert on_floor[-1] and not truth.crashed.any()
    end = k0 + int(np.argmax(on_floor))
    assert end - k0 >= 4, (k0, end)
    az = np.diff(truth.v_w[k0:end, 2]) / DT
    assert np.all(az == pytest.approx(-9.81, abs=1.0)), az


def test_keyboard_interrupt_lands(setup):
    t_int = 2.0

    def progress(status):
        if status.t >= t_int and status.phase == "fly":
            raise KeyboardInterrupt

    link, flight = _fly(setup, progress=progress)
    truth = link.truth()
    assert flight.outcome == "landed: interrupt"
    (ev,) = flight.events
    assert ev.kind == "interrupt" and ev.t == pytest.approx(t_int, abs=DT / 2)
    assert _calls(link) == ["land", "stop"]
    assert dict(link.calls)["land"] == pytest.approx(t_int + DT, abs=DT / 2)
    assert truth.p_w[-1, 2] < 0.02 and not truth.crashed.any()
    assert len(flight.t) == len(truth.p_w)  # one record per frame the vehicle flew
    np.testing.assert_allclose(np.diff(flight.t), DT)


def test_safety_limits_are_checked_when_built():
    with pytest.raises(ValueError, match=r"Safety.max_tilt_deg = 500"):
        Safety(max_tilt_deg=500)
    with pytest.raises(ValueError, match=r"Safety.state_timeout_s = -1"):
        Safety(state_timeout_s=-1)


def test_second_interrupt_while_landing_stops_the_motors(setup):
    seen = []

    def progress(status):
        if status.phase == "fly" and status.t >= 2.0 and not seen:
            seen.append(status.t)
            raise KeyboardInterrupt
        if status.phase == "land" and status.t >= 2.5 and len(seen) == 1:
            seen.append(status.t)
            raise KeyboardInterrupt

    link, flight = _fly(setup, progress=progress)
    assert flight.outcome == "stopped: interrupt"
    assert [ev.kind for ev in flight.events] == ["interrupt", "interrupt"]
    assert [ev.action for ev in flight.events] == ["land", "stop"]
    assert _calls(link) == ["land", "stop"]
    assert dict(link.calls)["stop"] == pytest.approx(2.5, abs=DT / 2)
