"""Replay metrics as the literature reports them (issue 14): pooled force RMSE after a warm-up,
low-pass observers with a cutoff chosen on training logs, units after the magnitude, tables for
a 100-column terminal, each warning once, and the metadata cases that used to go wrong."""

import io
import json

import numpy as np
import pytest
from rich.console import Console

import cnmhe.cli._logs as log_commands
from cnmhe.estimation import LowPassObserver, ZeroEstimator
from cnmhe.io import LogMeta, LogValidationError, read_log, write_log
from cnmhe.io._logfile import sidecar_path
from cnmhe.logs import (
    choose_cutoff,
    force_unit,
    lowpass_name,
    pooled,
    prepare_log,
    reference_estimators,
    replay_batch,
    replay_logs,
    squared_errors,
    vehicle_for_log,
)
from flightfixtures import wind_log


def test_pooled_rmse_counts_every_sample_after_the_warmup():
    t = np.arange(10) * 0.5
    F_ref = np.zeros((10, 3))
    F = np.zeros((10, 3))
    F[:4, 0] = 100.0  # the start-up transient: outside a 2 s warm-up
    F[4:, 0] = np.arange(6)
    valid = np.ones(10, bool)
    e = squared_errors(F, F_ref, valid, t, warmup_s=2.0)
    assert len(e) == 6 and e.tolist() == [0, 1, 4, 9, 16, 25]
    other = squared_errors(F[4:], F_ref[4:], valid[4:], t[4:], 0.0)
    p = pooled([e, other, np.zeros(0)])
    assert p == {"rmse": pytest.approx(np.sqrt(110 / 12)), "n_samples": 12, "n_flights": 2}
    # the warm-up counts from the first valid packet, and invalid or NaN rows never count
    valid[:3] = False
    F_ref[5] = np.nan
    assert len(squared_errors(F, F_ref, valid, t, 1.0)) == 4
    assert pooled([])["rmse"] is None


def test_units_follow_the_magnitude():
    assert force_unit([0.004, 0.3]) == (1e3, "mN")
    assert force_unit([0.2, 1.5, None]) == (1.0, "N")
    assert force_unit([]) == (1e3, "mN")


def test_the_lowpass_observer_recovers_the_wind_force():
    log = prepare_log(wind_log(2.0, sigma_v=0.0, seconds=12.0))
    veh = vehicle_for_log(log.log.meta)[0]
    (F, tau, _), = replay_batch(LowPassObserver(veh, 2.0), [(log.meas, log.info)])
    late = slice(200, None)
    err = np.abs(F[late] - np.asarray(log.info.F_true_w)[late]).max()
    assert err < 0.05 * np.abs(np.asarray(log.info.F_true_w)).max()  # lag of a 2 Hz filter only
    assert np.all(np.isfinite(tau))
    with pytest.raises(ValueError, match="cutoff_hz = 0.0 must be a positive number"):
        LowPassObserver(veh, 0.0)


@pytest.mark.slow
def test_the_cutoff_is_chosen_on_the_training_logs():
    # noisier velocity wants a slower filter
    veh = vehicle_for_log(wind_log().meta)[0]
    quiet = [prepare_log(wind_log(sigma_v=0.0005, seed=s)) for s in (0, 1)]
    noisy = [prepare_log(wind_log(sigma_v=0.05, seed=s)) for s in (0, 1)]
    fc_quiet, scores = choose_cutoff(quiet, veh)
    fc_noisy, _ = choose_cutoff(noisy, veh)
    assert fc_noisy < fc_quiet and scores[fc_quiet] == min(scores.values())
    assert set(reference_estimators(veh, [0.5, 2])) == {"zero", "lp0_5Hz", "lp2Hz"}
    assert lowpass_name(0.25) == "lp0_25Hz"


def test_replay_summary_pools_marks_in_sample_and_prints_newtons(tmp_path):
    paths = [write_log(wind_log(2.0, context=c, value=v, seed=s), tmp_path / f"{c}{s}.parquet")
             for c, v in (("a", 1.0), ("b", 0.5)) for s in (0, 1)]
    ests = {"zero": ZeroEstimator(), "lp": LowPassObserver(vehicle_for_log(
        wind_log().meta)[0], 1.0)}
    from cnmhe.logs import log_digest
    seen = {"lp": {log_digest(prepare_log(read_log(paths[0])))}}
    res = replay_logs(paths, ests, tmp_path / "out", plots=False, trained_on=seen,
                      warmup_s=1.0)
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["warmup_s"] == 1.0 and s["in_sample"] == {"a": ["lp"], "b": []}
    assert s["pooled"]["all"]["zero"]["n_flights"] == 4
    assert s["pooled"]["a"]["lp"]["rmse"] < s["pooled"]["a"]["zero"]["rmse"]
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "Force RMSE against the log's reference, N, pooled over every sample after a " \
           "warm-up of 1 s" in md and "a (in-sample: lp)" in md
    # the terminal tables fit 100 columns, long names shortened
    buf = io.StringIO()
    con = Console(file=buf, width=100)
    old = log_commands.console
    log_commands.console = con
    try:
        res.flights[0]["name"] = "a_very_long_flight_name_that_would_wrap_the_table_s0"
        log_commands.print_replay_tables(res)
    finally:
        log_commands.console = old
    lines = buf.getvalue().splitlines()
    assert max(len(x) for x in lines) <= 100 and "[N]" in buf.getvalue()
    assert any("a_very_long_flight_na~" in x for x in lines)


def test_each_warning_is_printed_once_with_its_count(capsys):
    flights = [{"name": f"f{i}", "warnings": ["no moment columns"]} for i in range(30)]
    flights.append({"name": "x", "warnings": ["inertia has off-diagonal terms"]})
    log_commands.print_warnings_once(flights)
    err = capsys.readouterr().err
    assert err.count("no moment columns") == 1 and "30 of 31 logs: no moment columns" in err
    assert "x: inertia has off-diagonal terms" in err
    assert log_commands._distinct(["a", "b", "a"]) == ["a (2 times)", "b"]


@pytest.mark.parametrize("value,kept", [(4.2, (4.2,)), (0.0, (0.0,)), ([0.0, 1.0], (0.0, 1.0)),
                                        (None, ())])
def test_a_scalar_or_zero_context_value_is_kept(tmp_path, value, kept):
    path = write_log(wind_log(), tmp_path / "flight.csv")
    d = json.loads(sidecar_path(path).read_text())
    d["context_value"] = value
    sidecar_path(path).write_text(json.dumps(d))
    assert read_log(path).meta.context_value == kept
    assert LogMeta(mass=1.0, inertia=(1e-2, 1e-2, 2e-2), context="a",
                   context_value=value if value is not None else ()).context_value == kept


@pytest.mark.parametrize("key,value,message", [
    ("context_value", {"speed": 2}, "metadata context_value must be a list of numbers"),
    ("context_value", [1.0, "x"], "metadata context_value must be a list of numbers"),
    ("rotor_drag", [1.0, -2.0, 0.0], "LogMeta.rotor_drag = [1.0, -2.0, 0.0] must be one or "
                                     "three non-negative numbers"),
    ("arm_length", 250, "LogMeta.arm_length = 250 m must lie in (0, 10]"),
    ("vehicle", "f450", "LogMeta.vehicle = 'f450' is not a known vehicle"),
])
def test_bad_metadata_is_refused_naming_the_file_and_field(tmp_path, key, value, message):
    path = write_log(wind_log(), tmp_path / "flight.csv")
    d = json.loads(sidecar_path(path).read_text())
    d[key] = value
    sidecar_path(path).write_text(json.dumps(d))
    with pytest.raises(LogValidationError) as exc:
        read_log(path)
    assert f"{path}: metadata: {message}" in str(exc.value)
