"""Replaying log files: the shipped example logs, bad logs refused before anything runs, a
Crazyflie CSV against the same flight in the schema, resampling, and what replay_logs writes."""

import json

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from cnmhe.dynamics import RotorGeometry, crazyflie21
from cnmhe.estimation._ekf_dist import DisturbanceEKF
from cnmhe.estimation._zero import ZeroEstimator
from cnmhe.io import LogValidationError, ThrustMap, import_crazyflie, read_log, write_log
from cnmhe.logs._estimators import example_log_paths
from cnmhe.logs._replay import ReplayWarning, log_to_packets, prepare_log, replay
from cnmhe.logs._replay_logs import replay_logs

LINE = "line_left_crosswind_high_s0"
FIELDS = ("t", "p_w", "v_w", "q_wb", "omega_b", "thrust", "M_b", "F_res_w", "context", "valid")


def rows(log, sel):
    return log.replace(**{k: getattr(log, k)[sel] for k in FIELDS if getattr(log, k) is not None})


@pytest.fixture(scope="module")
def examples():
    return {p.name.split(".")[0]: p for p in example_log_paths()}


@pytest.fixture(scope="module")
def line_log(examples):
    """The example training line from its third row: row 0 is lost (the link's one-frame
    latency) and row 1 is the vehicle at rest with zero thrust, which no PWM command gives."""
    log = read_log(examples[LINE])
    assert not log.valid[0] and log.valid[1:].all() and log.thrust[1] == 0
    return rows(log, slice(2, None))


def test_example_logs_load_validate_and_are_small(examples):
    assert len(examples) == 7
    assert sum(p.stat().st_size for p in examples.values()) < 2_000_000
    for name, path in examples.items():
        log = read_log(path)  # validates
        assert np.allclose(np.diff(log.t), 0.02)
        assert log.F_res_w is not None and log.reference_force_source == "measured"
        assert log.meta.notes["export"].startswith("packets")
        ctx = "environment_3" if name.startswith("env3") else name[5:-3]
        assert log.meta.context == ctx and (log.context == ctx).all()
        assert np.isfinite(log.reference_force()[log.valid]).all()
        # a wind context pushes the vehicle: the measured force reaches several mN
        assert np.abs(log.F_res_w).max() > 5e-3


def _write_csv(cols: dict, meta, path, sidecar=True):
    frame = pd.DataFrame({k: (v.astype(int) if k == "valid" else v) for k, v in cols.items()})
    frame.to_csv(path, index=False)
    if sidecar:
        path.with_name(path.name + ".meta.json").write_text(json.dumps(meta.as_dict()))
    return path


def _broken(kind: str, line_log, path):
    cols = {k: np.array(v) for k, v in line_log.columns().items()}
    if kind == "missing_column":
        del cols["v_y"]
    elif kind == "nan":
        cols["omega_y"][20] = np.nan
    elif kind == "time_backwards":
        cols["t"][[30, 31]] = cols["t"][[31, 30]]
    elif kind == "duplicate_time":
        cols["t"][40] = cols["t"][39]
    elif kind == "quaternion":
        cols["q_w"][10] = 2.0
    elif kind == "thrust_in_grams":
        cols["thrust"] = cols["thrust"] * 1000 / 9.81
    return _write_csv(cols, line_log.meta, path, sidecar=kind != "no_metadata")


BAD = [("missing_column", r"column 'v_y': missing \(required\)"),
       ("nan", r"column 'omega_y', row 20 .*NaN value"),
       ("time_backwards", r"column 't', row 31 .*time goes backwards"),
       ("duplicate_time", r"column 't', row 40 .*duplicated timestamp"),
       ("quaternion", r"column 'q_w', row 10 .*quaternion norm"),
       ("thrust_in_grams", r"column 'thrust'.*x m g"),
       ("no_metadata", r"no metadata: expected the sidecar"),
       ("missing_file", r"no flight log at")]


@pytest.mark.parametrize("kind,match", BAD, ids=[b[0] for b in BAD])
def test_bad_logs_are_refused_before_anything_is_written(kind, match, line_log, examples,
                                                         tmp_path):
    bad = tmp_path / f"{kind}.csv"
    if kind != "missing_file":
        _broken(kind, line_log, bad)
    out = tmp_path / "out"
    with pytest.raises(LogValidationError, match=match) as exc:
        replay_logs([examples[LINE], bad], {"zero": ZeroEstimator()}, out)
    assert str(bad) in str(exc.value)
    assert not out.exists()


def test_every_problem_of_every_log_is_reported_at_once(line_log, tmp_path):
    paths = [_broken(k, line_log, tmp_path / f"{k}.csv") for k in ("nan", "quaternion")]
    with pytest.raises(LogValidationError) as exc:
        replay_logs(paths + [tmp_path / "absent.parquet"], {"zero": ZeroEstimator()},
                    tmp_path / "out")
    assert len(exc.value.errors) == 3
    with pytest.raises(ValueError, match="estimator name 'F x'"):
        replay_logs(paths, {"F x": ZeroEstimator()}, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def _pwm(thrust, tm: ThrustMap):
    return (-tm.b + np.sqrt(tm.b**2 - 4 * tm.a * (tm.c0 - thrust))) / (2 * tm.a)


def _crazyflie_csv(log, path):
    """The flight as cflib would log it: ms, deg/s, PWM motors through Förster's map."""
    tm = ThrustMap.crazyflie_forster()
    geom = RotorGeometry.from_params(crazyflie21())
    per_motor = np.concatenate([log.thrust[:, None], log.M_b], -1) @ np.asarray(
        geom.allocation_inv).T
    assert per_motor.min() > tm.c0 and per_motor.max() < tm(65535.0)
    d = {"timestamp": 1000.0 * log.t}
    for k, ax in enumerate("xyz"):
        d[f"stateEstimate.{ax}"] = log.p_w[:, k]
        d[f"stateEstimate.v{ax}"] = log.v_w[:, k]
    for k, ax in enumerate("wxyz"):
        d[f"stateEstimate.q{ax}"] = log.q_wb[:, k]
    for k, ax in enumerate("xyz"):
        d[f"gyro.{ax}"] = np.rad2deg(log.omega_b[:, k])
    for k in range(4):
        d[f"motor.m{k + 1}"] = _pwm(per_motor[:, k], tm)
    pd.DataFrame(d).to_csv(path, index=False)
    return path


def test_crazyflie_csv_and_the_schema_give_the_same_estimates(line_log, tmp_path):
    schema = read_log(write_log(line_log, tmp_path / "flight.parquet"))
    cf = import_crazyflie(_crazyflie_csv(line_log, tmp_path / "cf.csv"), context=LINE)
    p_schema, p_cf = prepare_log(schema), prepare_log(cf)
    assert (p_schema.moment_source, p_cf.moment_source) == ("log", "motors")
    assert not p_schema.resample.resampled and not p_cf.resample.resampled
    np.testing.assert_allclose(p_cf.meas.f, p_schema.meas.f, rtol=1e-12)
    np.testing.assert_allclose(p_cf.meas.M_b, p_schema.meas.M_b, rtol=0, atol=1e-15)
    np.testing.assert_allclose(p_cf.meas.omega_b, p_schema.meas.omega_b, rtol=1e-12, atol=0)
    ekf = DisturbanceEKF()
    F_s, tau_s, _ = replay(ekf, p_schema.meas, p_schema.info)
    F_c, tau_c, _ = replay(ekf, p_cf.meas, p_cf.info)
    assert np.abs(F_s).max() > 5e-3
    np.testing.assert_allclose(F_c, F_s, rtol=0, atol=1e-10)
    np.testing.assert_allclose(tau_c, tau_s, rtol=0, atol=1e-13)


def test_a_100_hz_log_is_resampled_to_50_hz_and_replays_like_the_50_hz_log(line_log):
    t2 = np.arange(line_log.t[0], line_log.t[-1] + 1e-9, 0.01)
    lin = lambda a: np.stack([np.interp(t2, line_log.t, c) for c in np.asarray(a).T], -1)
    q = lin(line_log.q_wb)
    fast = line_log.replace(
        t=t2, p_w=lin(line_log.p_w), v_w=lin(line_log.v_w),
        q_wb=q / np.linalg.norm(q, axis=-1, keepdims=True), omega_b=lin(line_log.omega_b),
        thrust=np.interp(t2, line_log.t, line_log.thrust), M_b=lin(line_log.M_b),
        F_res_w=lin(line_log.F_res_w), context=np.full(len(t2), LINE, object),
        valid=np.ones(len(t2), bool))
    prep = prepare_log(fast)
    assert prep.resample.resampled and prep.resample.n_in == len(t2)
    assert len(prep) == len(line_log)
    slow_meas, slow_info = log_to_packets(line_log)
    np.testing.assert_allclose(prep.meas.v_w, slow_meas.v_w, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(prep.meas.q_wb * slow_meas.q_wb, -1)), 1.0,
                               atol=1e-12)
    ekf = DisturbanceEKF()
    F_fast, *_ = replay(ekf, prep.meas, prep.info)
    F_slow, *_ = replay(ekf, slow_meas, slow_info)
    np.testing.assert_allclose(F_fast, F_slow, rtol=0, atol=1e-9)


def test_a_log_without_moment_or_motors_is_replayed_with_a_warning(line_log):
    with pytest.warns(ReplayWarning, match="body moment is taken as zero"):
        prep = prepare_log(line_log.replace(M_b=None))
    assert prep.moment_source == "zero" and not prep.meas.M_b.any()
    assert any("torque estimate absorbs" in w for w in prep.warnings)
    assert (prep.info.context == -1).all() and np.isnan(prep.info.ref_v).all()
    np.testing.assert_array_equal(prep.info.p_meas, line_log.p_w)


@pytest.mark.slow
def test_replay_logs_writes_estimates_summary_and_plots(examples, tmp_path):
    names = ["line_headwind_low_s0", "line_left_crosswind_high_s0", "line_left_crosswind_high_s1"]
    paths = [examples[n] for n in names]
    ests = {"ekf": DisturbanceEKF(), "zero": ZeroEstimator()}
    out = tmp_path / "replay"
    res = replay_logs(paths, ests, out, batch_size=2)  # groups of 2: the last one is filled
    t = pq.read_table(out / f"{names[0]}.estimates.parquet")
    axes = ("x", "y", "z")
    want = {"t", "valid", *(f"{q}_{n}_{a}" for q in ("F", "tau") for n in ests for a in axes),
            *(f"F_ref_{a}" for a in axes)}
    assert set(t.column_names) == want and t.num_rows == 576
    summary = json.loads((out / "summary.json").read_text())
    assert [f["name"] for f in summary["flights"]] == names
    for f, p in zip(summary["flights"], paths, strict=True):
        log = read_log(p)
        F_ref = log.F_res_w[log.valid]
        # The zero estimator's RMSE is the reference's RMS: checks the RMSE and the masking.
        assert f["rmse"]["zero"] == pytest.approx(np.sqrt(np.mean(np.sum(F_ref**2, -1))))
        assert f["rmse"]["ekf"] < 0.8 * f["rmse"]["zero"]
        assert f["resample"]["resampled"] and f["resample"]["n_invalid"] == 1
    ctx = summary["contexts"]["left_crosswind_high"]["ekf"]
    vals = [f["rmse"]["ekf"] for f in summary["flights"][1:]]
    assert ctx["n"] == 2 and ctx["mean"] == pytest.approx(np.mean(vals))
    assert ctx["lo"] < ctx["mean"] < ctx["hi"]
    assert summary["overall"]["ekf"]["n"] == 3
    assert "left_crosswind_high" in (out / "summary.md").read_text()
    for png in (f"force_{names[0]}.png", "rmse.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    F, tau = res.estimates[names[1]]["ekf"][:2]
    t1 = pq.read_table(out / f"{names[1]}.estimates.parquet")
    np.testing.assert_array_equal(t1.column("F_ekf_y").to_numpy(), F[:, 1])
    np.testing.assert_array_equal(t1.column("tau_ekf_z").to_numpy(), tau[:, 2])
    np.testing.assert_array_equal(t1.column("F_ref_x").to_numpy()[1:],
                                  read_log(paths[1]).F_res_w[1:, 0])
    F3, *_ = replay(ests["ekf"], *log_to_packets(read_log(paths[2])))
    np.testing.assert_allclose(res.estimates[names[2]]["ekf"][0], F3, rtol=0, atol=1e-15)
