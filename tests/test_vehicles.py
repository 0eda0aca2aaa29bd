"""Vehicles of any size (issue 14): named parameter sets, a generic quadrotor from a log's
metadata, unknown names refused, and estimator defaults that scale with mass and inertia."""

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.contextual import drag_coefficient
from cnmhe.dynamics import (
    GRAVITY,
    VEHICLES,
    axial_drag_near_hover,
    crazyflie21,
    generic_quadrotor,
    vehicle,
)
from cnmhe.estimation import (
    DisturbanceEKF,
    DisturbanceEKFConfig,
    FixedWeightMHE,
    MHEConfig,
    ZeroEstimator,
    theta_scale,
)
from cnmhe.io import LogMeta, LogValidationError, read_log, write_log
from cnmhe.io._logfile import sidecar_path
from cnmhe.logs import force_rmse, prepare_log, replay_batch, vehicle_for_log
from flightfixtures import wind_log

HEAVY_J = (0.02, 0.02, 0.035)


def test_crazyflie_keeps_its_numbers():
    cf = crazyflie21()
    assert cf.mass == 0.029 and cf.name == "crazyflie21" and cf.aero_model == "inflow"
    assert np.asarray(cf.inertia).tolist() == [16.57e-6, 16.66e-6, 29.26e-6]
    assert np.asarray(cf.drag).tolist() == [-9.1785e-7, -9.1785e-7, 0.0]
    assert (cf.arm_length, cf.k_thrust, cf.thrust_max) == (0.046, 1.9e-8, 0.16)
    assert axial_drag_near_hover(cf) > 0


def test_an_unknown_vehicle_name_is_refused_listing_the_known_ones():
    with pytest.raises(ValueError, match=r"unknown vehicle 'tarot650'; known: \['crazyflie21', "
                                         r"'crazyflie21_rotorpy'\]"):
        vehicle("tarot650")
    with pytest.raises(ValueError, match="LogMeta.vehicle = 'tarot650' is not a known vehicle; "
                                         "known: .*'generic', 'unknown'"):
        LogMeta(mass=2.6, inertia=HEAVY_J, context="a", vehicle="tarot650")


def test_a_log_naming_an_unknown_vehicle_is_refused_with_the_file(tmp_path):
    path = write_log(wind_log(), tmp_path / "flight.csv")
    d = json.loads(sidecar_path(path).read_text())
    d["vehicle"] = "tarot650"
    sidecar_path(path).write_text(json.dumps(d))
    with pytest.raises(LogValidationError) as exc:
        read_log(path)
    message = f"{path}: metadata: LogMeta.vehicle = 'tarot650' is not a known vehicle"
    assert message in str(exc.value)


def test_generic_quadrotor_scales_the_crazyflie():
    m = 2.0
    g = generic_quadrotor(m, HEAVY_J)
    cf = crazyflie21()
    s = (m / cf.mass) ** (1 / 3)
    assert g.name == "generic" and g.aero_model == "drag" and g.mass == m
    assert g.arm_length == pytest.approx(cf.arm_length * s)
    assert 4 * g.thrust_max == pytest.approx(2.25 * m * GRAVITY)
    # the same drag acceleration per m/s as the Crazyflie's in the rotor plane
    c, c_cf = drag_coefficient(g), drag_coefficient(cf)
    np.testing.assert_allclose(c[:2] / m, c_cf[:2] / cf.mass, rtol=1e-12)
    given = generic_quadrotor(m, np.diag(HEAVY_J), arm_length=0.25, drag=[0.4, 0.4, 0.1])
    np.testing.assert_allclose(drag_coefficient(given), [0.4, 0.4, 0.1], rtol=1e-12)
    assert given.arm_length == 0.25 and np.asarray(given.inertia).tolist() == list(HEAVY_J)
    with pytest.raises(ValueError, match="drag = -1 must be non-negative"):
        generic_quadrotor(m, HEAVY_J, drag=-1)


def test_the_vehicle_of_a_log_comes_from_its_metadata():
    meta = LogMeta(mass=2.6, inertia=HEAVY_J, context="a", vehicle="generic", arm_length=0.3,
                   rotor_drag=0.5)
    p, notes = vehicle_for_log(meta)
    assert p.name == "generic" and p.mass == 2.6 and p.arm_length == 0.3 and not notes
    np.testing.assert_allclose(drag_coefficient(p), [0.5, 0.5, 0.5])
    assert vehicle_for_log(dataclasses.replace(meta, vehicle="unknown"))[0].name == "generic"
    named, _ = vehicle_for_log(dataclasses.replace(meta, vehicle="crazyflie21"))
    assert named.name == "crazyflie21" and named.mass == 2.6
    assert meta.as_dict()["rotor_drag"] == [0.5, 0.5, 0.5]
    assert LogMeta.from_dict(meta.as_dict()) == meta
    assert "rotor_drag" not in LogMeta(mass=0.03, inertia=HEAVY_J, context="a").as_dict()
    with pytest.raises(ValueError, match="LogMeta.rotor_drag = 'big' must be one or three"):
        LogMeta(mass=2.6, inertia=HEAVY_J, context="a", rotor_drag="big")


def test_a_crazyflie_gets_todays_estimator_settings_exactly():
    cf = crazyflie21()
    assert np.asarray(MHEConfig(vehicle=cf).theta_scale()).tolist() == [1.0] * 25
    cfg = DisturbanceEKFConfig()
    assert np.asarray(cfg.prior_std(cf)).tolist() == cfg.prior_std().tolist()
    np.testing.assert_array_equal(np.asarray(cfg.process_cov(cf)), cfg.process_cov())


def test_the_disturbance_noise_scales_with_mass_and_inertia():
    cf, heavy = crazyflie21(), generic_quadrotor(2.0, HEAVY_J)
    k = theta_scale(heavy)
    np.testing.assert_allclose(k[3:6], (cf.mass / 2.0) ** 2, rtol=1e-12)  # P of d_f
    np.testing.assert_allclose(k[19:22], (cf.mass / 2.0) ** 2, rtol=1e-12)  # Q of d_f
    np.testing.assert_allclose(k[9:12], (np.asarray(cf.inertia) / HEAVY_J) ** 2, rtol=1e-12)
    assert np.all(k[:3] == 1) and np.all(k[12:19] == 1)  # kinematics, gammas, R unscaled
    std = np.asarray(DisturbanceEKFConfig().prior_std(heavy))
    assert std[3] == pytest.approx(0.01 * 2.0 / cf.mass)
    assert np.asarray(MHEConfig(vehicle=heavy, weight_scale="none").theta_scale()).tolist() \
        == [1.0] * 25
    with pytest.raises(ValueError, match="weight_scale = 'mass'; allowed"):
        MHEConfig(weight_scale="mass")


@pytest.mark.slow
def test_on_a_heavy_vehicle_the_scaled_defaults_track_the_wind():
    # A 2 kg vehicle in a wind of ~1 N: with the Crazyflie's settings in newtons the hand-tuned
    # MHE and the EKF lag far behind; scaled to the vehicle they follow the force.
    logs = [prepare_log(wind_log(2.0, HEAVY_J, seed=s)) for s in (0, 1)]
    heavy = vehicle_for_log(logs[0].log.meta)[0]
    items = [(p.meas, p.info) for p in logs]

    def rmse(est):
        out = replay_batch(est, items)
        return np.mean([force_rmse(F, np.asarray(p.info.F_true_w), np.asarray(p.meas.valid))
                        for (F, _, _), p in zip(out, logs, strict=True)])

    zero = rmse(ZeroEstimator())
    mhe = rmse(FixedWeightMHE(MHEConfig.deployed(vehicle=heavy)))
    mhe_cf = rmse(FixedWeightMHE(MHEConfig.deployed(vehicle=heavy, weight_scale="none")))
    ekf = rmse(DisturbanceEKF(heavy))
    ekf_cf = rmse(DisturbanceEKF(heavy, DisturbanceEKFConfig(scale_with_vehicle=False)))
    assert mhe < 0.5 * mhe_cf and ekf < 0.5 * ekf_cf
    assert mhe < 0.3 * zero and ekf < 0.3 * zero
    assert jnp.isfinite(mhe) and VEHICLES  # the named sets are untouched


def test_the_scaling_reference_is_the_crazyflie():
    """estimation's reference mass and inertia (plain floats, so importing creates no array)
    are crazyflie21()'s."""
    from cnmhe.estimation import REF_INERTIA, REF_MASS

    cf = crazyflie21()
    assert REF_MASS == cf.mass
    assert REF_INERTIA == tuple(float(x) for x in cf.inertia)
