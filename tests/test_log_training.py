"""Training from flight logs and selecting a bank over the logs' contexts (`cnmhe train --logs`,
`cnmhe select --logs`, `cnmhe replay --bank`): the force loss, the split, the context space,
training that really lowers the force error, V consistent with a fresh replay, and clear errors.
"""

import dataclasses
import json
import shutil
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from cnmhe.cli import app
from cnmhe.contextual import PerformanceTable
from cnmhe.io import read_log, write_log
from cnmhe.learning import ForceLoss, LossConfig, TrainConfig
from cnmhe.logs._bank import bank_estimator_from_folder, select_from_logs, train_on_logs
from cnmhe.logs._estimators import example_log_paths, model_estimator
from cnmhe.logs._logset import load_log_set, log_context_space, rmse_by_context
from cnmhe.logs._train import (
    _fly_jit,
    default_log_config,
    log_loss,
    log_train_config,
    train_from_logs,
    training_flights,
)

runner = CliRunner()
LINES = ("headwind_low", "left_crosswind_high", "updraft_high")


@pytest.fixture(scope="module")
def log_dir(tmp_path_factory):
    """The six example training lines (3 contexts x seeds 0, 1) in a folder of their own."""
    d = tmp_path_factory.mktemp("logs")
    for p in example_log_paths():
        if p.name.startswith("line_"):
            shutil.copy(p, d / p.name)
    return d


@pytest.fixture(scope="module")
def logset(log_dir):
    return load_log_set(sorted(log_dir.iterdir()))


def relabel(path, out, label, value=()):
    log = read_log(path)
    log = log.replace(meta=dataclasses.replace(log.meta, context=label, context_value=value),
                      context=np.full(len(log), label, dtype=object))
    return write_log(log, out)


# -- the force loss ----------------------------------------------------------------------------

def test_force_loss_weighs_the_force_states_only():
    loss = LossConfig(kind="force").as_loss()
    assert isinstance(loss, ForceLoss) and loss.states == (3, 4, 5, 9, 10, 11)
    assert np.allclose(loss.W[:3], 1e4) and np.all(loss.W[3:] == 0)
    info = type("Info", (), {"F_true_w": jnp.array([0.01, -0.02, 0.03]),
                             "tau_true_b": jnp.full(3, jnp.nan)})()
    target = loss.target_row(info)
    assert np.all(np.isfinite(target)) and np.allclose(target[:3], [0.01, -0.02, 0.03])
    xhat = jax.random.normal(jax.random.key(0), (11, 12)) * 0.01
    tgt = jnp.tile(target, (11, 1))
    base = loss(xhat, tgt, xhat[:, :6])
    # moving the torque estimates changes nothing; the loss is the hand formula
    # sum_k |d_f,k - F_ref,k|^2 / (0.01 N)^2 / (N + 1):
    assert loss(xhat.at[:, 9:].add(1.0), tgt, xhat[:, :6]) == pytest.approx(base)
    e = xhat[:, 3:6] - tgt[:, :3]
    assert base == pytest.approx(float(jnp.sum(e * e) * 1e4 / 11), rel=1e-12)


def test_kinematic_losses_are_refused_for_logs_and_supervised_means_force():
    for kind in ("paper", "blend"):
        with pytest.raises(ValueError, match="use --loss force"):
            log_train_config(TrainConfig(loss=LossConfig(kind=kind)))
    # "supervised" (the command line's default) is the force loss on logs, by name, not rewritten
    cfg = TrainConfig(loss=LossConfig(kind="supervised", force_scale=0.02))
    assert log_train_config(cfg) is cfg
    assert log_loss(cfg.loss) == log_loss(LossConfig(kind="force", force_scale=0.02))
    assert log_loss(cfg.loss) == ForceLoss(0.02)


# -- the data set ------------------------------------------------------------------------------

def test_split_holds_out_the_last_log_of_each_context(logset):
    assert logset.contexts == list(LINES)
    for c in LINES:
        assert [logset.names[i] for i in logset.train[c]] == [f"line_{c}_s0"]
        assert [logset.names[i] for i in logset.validation[c]] == [f"line_{c}_s1"]
    assert logset.shared == []
    assert set(logset.validation_indices()).isdisjoint(
        i for c in LINES for i in logset.train[c])


def test_split_shares_logs_when_a_context_has_too_few(log_dir):
    ls = load_log_set(sorted(log_dir.iterdir()), holdout=2)
    assert ls.shared == list(LINES) and ls.train == ls.validation
    ls0 = load_log_set(sorted(log_dir.iterdir()), holdout=0, contexts=["updraft_high"])
    assert ls0.contexts == ["updraft_high"] and len(ls0.train["updraft_high"]) == 2
    with pytest.raises(ValueError, match="the logs hold"):
        load_log_set(sorted(log_dir.iterdir()), contexts=["gale"])
    with pytest.raises(ValueError, match="integer >= 0"):
        load_log_set(sorted(log_dir.iterdir()), holdout=-1)


def test_context_space_from_simulator_names_or_context_values(logset, tmp_path):
    space = log_context_space(logset)
    assert space.names == LINES and space.dims == ("wind_fwd", "wind_left", "wind_up")
    src = example_log_paths()
    paths = [relabel(src[1], tmp_path / "a.parquet", "fan_1ms", (1.0,)),
             relabel(src[3], tmp_path / "b.parquet", "fan_3ms", (3.0,)),
             relabel(src[5], tmp_path / "c.parquet", "fan_2ms", (2.0,))]
    sp = log_context_space(load_log_set(paths))
    assert sp.names == ("fan_1ms", "fan_2ms", "fan_3ms")
    assert np.allclose(sp.embedding[:, 0], [0.0, 0.5, 1.0])
    relabel(src[2], tmp_path / "d.parquet", "fan_3ms", (2.5,))
    with pytest.raises(ValueError, match="disagree on context_value"):
        log_context_space(load_log_set([*paths, tmp_path / "d.parquet"]))
    relabel(src[2], tmp_path / "e.parquet", "porch", ())
    with pytest.raises(ValueError, match=r"\['porch'\] have no context_value"):
        log_context_space(load_log_set([*paths[:1], tmp_path / "e.parquet"]))
    with pytest.raises(ValueError, match="single context"):
        log_context_space(load_log_set(paths[:1]))


def test_a_log_without_reference_force_cannot_train(logset):
    prep = logset.preps[0]
    blind = dataclasses.replace(prep, info=prep.info._replace(
        F_true_w=np.full_like(np.asarray(prep.info.F_true_w), np.nan)))
    with pytest.raises(ValueError, match="no reference force"):
        training_flights([blind], ["blind"])


# -- training ----------------------------------------------------------------------------------

@pytest.mark.slow
def test_training_from_logs_lowers_the_force_error_and_records_its_logs(logset, tmp_path):
    ctx = "left_crosswind_high"
    s = train_on_logs(logset, ctx, tmp_path, default_log_config(episodes=3))
    curve = [c["mean_loss"] for c in json.loads(zipfile.ZipFile(s["model"]).read(
        "meta.json"))["training"]["curve"]]
    assert len(curve) == 3 and curve[-1] < curve[0]
    j = LINES.index(ctx)
    rm = s["force_rmse_by_context"]
    name = [n for n in rm if n.startswith("neuromhe")][0]
    # The network starts at the hand-tuned weights: training must beat them on the held-out
    # log of its own context (measured 4.90 -> about 4.3 mN after 3 episodes).
    assert rm[name][j] < 0.97 * rm["mhe"][j]
    meta = json.loads(zipfile.ZipFile(s["model"]).read("meta.json"))
    assert meta["context"] == ctx and meta["training"]["source"] == "logs"
    assert [d["name"] for d in meta["training"]["logs"]] == [f"line_{ctx}_s0"]
    assert meta["training"]["split"]["validation"] == [f"line_{ctx}_s1"]
    assert len(meta["training"]["logs"][0]["sha256"]) == 64
    assert (tmp_path / "models" / f"{ctx}.curve.png").is_file()
    # the per-context table equals a fresh replay of the written model file
    row, _ = rmse_by_context(logset, model_estimator(s["model"], logset.vehicle)[1])
    assert np.allclose(row, rm[name], rtol=1e-12)


@pytest.mark.slow
def test_training_is_deterministic_and_compiles_once(logset):
    """Two trainings in one process give the same model from one compiled scan: the optimiser
    and the loss are static values that compare equal, not new objects."""
    idx = logset.train["updraft_high"]
    fl = training_flights([logset.preps[i] for i in idx], ["u"])
    cfg = default_log_config(episodes=2)
    a = train_from_logs(fl, "updraft_high", cfg, vehicle=logset.vehicle)
    compiled = _fly_jit._cached._cache_size()
    b = train_from_logs(fl, "updraft_high", dataclasses.replace(cfg), vehicle=logset.vehicle)
    assert _fly_jit._cached._cache_size() == compiled
    assert [c["mean_loss"] for c in a.curve] == [c["mean_loss"] for c in b.curve]
    la, lb = jax.tree.leaves(a.net), jax.tree.leaves(b.net)
    assert all(np.array_equal(x, y) for x, y in zip(la, lb, strict=True))
    assert a.meta["mhe"] == {"horizon": cfg.horizon, "dt": 0.02}
    assert a.meta["training"]["loss"] == "force"


# -- selection and the bank --------------------------------------------------------------------

@pytest.fixture(scope="module")
def bank(logset, tmp_path_factory):
    root = tmp_path_factory.mktemp("bank")
    res = select_from_logs(logset, 2, root, default_log_config(episodes=2), command="test")
    return root, res


@pytest.mark.slow
def test_select_from_logs_writes_a_bank_whose_V_a_fresh_replay_reproduces(bank, logset):
    root, res = bank
    space = log_context_space(logset)
    assert res.picks[0] == space.names[space.centre_index()]
    assert len(res.picks) == 2 and len(set(res.picks)) == 2
    V = PerformanceTable.load(root / "V.json")
    assert V.values.shape == (2, 3) and V.context_names == LINES and V.metric == "force_rmse_n"
    for i, p in enumerate(res.picks):
        row, _ = rmse_by_context(logset, model_estimator(root / "models" / f"{p}.cnmhe",
                                                         logset.vehicle)[1])
        assert np.allclose(V.values[i], row, rtol=1e-12)
    man = json.loads((root / "manifest.json").read_text())
    assert man["source"] == "logs" and man["budget"] == 2
    assert man["recognizer"]["contexts"] == list(LINES)
    assert np.asarray(man["recognizer"]["prototypes"]).shape == (3, 3)
    assert man["split"]["headwind_low"]["validation"] == ["line_headwind_low_s1"]
    assert (root / "V.png").is_file()
    # every trained model beats the hand-tuned MHE on its own context's held-out log
    base = res.baselines["mhe"]
    for i, p in enumerate(res.picks):
        assert V.values[i, LINES.index(p)] < base[LINES.index(p)]


@pytest.mark.slow
def test_bank_estimator_uses_the_best_pick_per_context_and_starts_calm(bank, logset):
    root, res = bank
    name, est = bank_estimator_from_folder(root, logset.vehicle)
    V = np.asarray(res.table.values)
    assert name == "bank-K2" and est.context_names == LINES
    assert np.array_equal(np.asarray(est.best_model), np.argmin(V, axis=0))
    protos = np.asarray(est.rec.prototypes)
    assert est.rec.initial == int(np.argmin(np.linalg.norm(protos, axis=1)))
    # the crosswind context's prototype has a large sideways wind (the jet's 4 m/s class)
    assert abs(protos[LINES.index("left_crosswind_high"), 1]) > 1.0


@pytest.mark.slow
def test_cli_replay_with_the_bank_writes_the_chosen_context(bank, log_dir, tmp_path):
    root, res = bank
    out = tmp_path / "replay"
    logs = [str(p) for p in sorted(log_dir.iterdir())][:2]
    r = runner.invoke(app, ["replay", *logs, "--bank", str(root), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "bank-K2" in r.output
    t = pq.read_table(next(out.glob("*.estimates.parquet")))
    chosen = set(t.column("context_bank-K2").to_pylist())
    assert chosen and chosen <= set(LINES)
    summary = json.loads((out / "summary.json").read_text())
    shares = summary["flights"][0]["chosen_contexts"]["bank-K2"]
    assert sum(shares.values()) == pytest.approx(1.0)
    assert len(list(out.glob("force_*.png"))) == 1 and (out / "rmse.png").is_file()
    # a log a bank model was trained on is flagged as in-sample, a held-out one is not
    for f in summary["flights"]:
        trained = f["context"] in res.picks and f["name"].endswith("_s0")
        assert f["trained_on_by"] == (["bank-K2"] if trained else [])
    assert any(f["trained_on_by"] for f in summary["flights"])
    assert "in-sample" in " ".join(r.output.split())


@pytest.mark.parametrize("args,match", [
    (["train", "--logs", "{logs}", "--context", "gale"], "no log in"),
    (["train", "--logs", "{logs}/nowhere", "--context", "x"], "not a folder"),
    (["train", "--logs", "{logs}", "--context", "updraft_high", "--loss", "paper"],
     "use --loss force"),
    (["select", "--logs", "{logs}", "--budget", "4"], "must lie in 1..3"),
    (["select", "--logs", "{logs}", "--contexts", "updraft_high"], "single context"),
    (["replay", "--example", "--bank", "{logs}"], "is not a model bank"),
])
def test_cli_log_commands_fail_clearly(args, match, log_dir, tmp_path):
    args = [a.replace("{logs}", str(log_dir)) for a in args]
    r = runner.invoke(app, [*args, "--out", str(tmp_path / "o")])
    assert r.exit_code == 2, r.output
    assert match in " ".join(r.output.split())
    assert not (tmp_path / "o").exists()
