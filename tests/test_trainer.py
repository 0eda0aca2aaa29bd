"""The one trainer (learning/_trainer.py) on a scripted source: the stop per model, the errors of
an episode without a valid update, resume equal to an uninterrupted run, the progress callback,
the model metadata from the MHE it trains, and one compile for equal optimiser settings."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.estimation import MHEConfig, WeightMap
from cnmhe.learning import (
    ClippedAdam,
    LossConfig,
    TrainConfig,
    build_net,
    latest_checkpoint,
    learner,
    train,
)

N_UPDATES = 5  # per sample
WM = WeightMap(horizon=10)


class Scripted:
    """A source whose sample adds 1 to every network leaf; the episode's mean loss is a function
    of the steps taken so far (read from the network, so that a resumed run sees the same)."""

    label = "scripted: "
    no_update_hint = "check the script"

    def __init__(self, losses, n_samples=1, dt=0.01, data=None):
        self.losses = losses  # model i -> steps taken -> mean loss
        self.names = tuple(f"m{i}" for i in range(len(losses)))
        self.mhe = MHEConfig(horizon=10, dt=dt)
        self.n_samples = n_samples
        self.data = data
        self.calls = []  # the `active` flags of every run, in order
        self.z0 = float(build_net("fixed", jax.random.key(0), WM, dt).z[0])

    def steps(self, net) -> int:
        return round(float(net.z[0]) - self.z0)

    def run(self, sample, nets, opt_states, active):
        # As the closed-loop source does, a stopped model is skipped (net kept, zero sums).
        self.calls.append(list(active))
        nets = [eqx.tree_at(lambda n: n.z, net, net.z + 1.0) if a else net
                for net, a in zip(nets, active, strict=True)]
        sums = np.array([[N_UPDATES * f(self.steps(n)), 2.0 * N_UPDATES, N_UPDATES] if a
                         else [0.0, 0.0, 0] for f, n, a in zip(self.losses, nets, active,
                                                               strict=True)])
        return nets, opt_states, sums

    def meta(self, i):
        return {"script": i, "training": {"source": "script"}}


SUPERVISED = LossConfig(kind="supervised")
CFG = TrainConfig(net="fixed", max_episodes=6, min_episodes=2, tol=1e-3, loss=SUPERVISED)
FLAT_AT_3 = lambda t: 10.0 - t if t < 3 else 1.0  # converges at episode 4
MOVING = lambda t: 10.0 / t  # never within tol


def test_each_model_stops_on_its_own_and_keeps_its_converged_network():
    res = train(Scripted([FLAT_AT_3, MOVING]), CFG)
    assert [len(r.curve) for r in res] == [4, 6]
    assert [r.converged for r in res] == [True, False]
    assert [c["mean_loss"] for c in res[0].curve] == [9.0, 8.0, 1.0, 1.0]
    assert res[0].curve[0] == {"episode": 1, "mean_loss": 9.0, "mean_grad_norm": 2.0,
                               "updates": N_UPDATES, "wall_s": res[0].curve[0]["wall_s"]}
    # model 0 keeps the network of episode 4, model 1 the last one
    source = Scripted([MOVING])
    assert [source.steps(r.net) for r in res] == [4, 6]


def test_a_stopped_model_is_flagged_inactive_to_the_source():
    source = Scripted([FLAT_AT_3, MOVING])
    res = train(source, CFG)
    # model 0 stops after episode 4, so episodes 5 and 6 skip it; it keeps episode 4's network
    assert source.calls == [[True, True]] * 4 + [[False, True]] * 2
    assert [source.steps(r.net) for r in res] == [4, 6]


@pytest.mark.parametrize("sums,what", [((0.0, 0.0, 0), "mean loss 0.0"),
                                       ((np.nan, 1.0, 5), "mean loss nan")])
def test_an_episode_without_a_valid_update_is_an_error(sums, what):
    class Broken(Scripted):
        def run(self, sample, nets, opt_states, active):
            return nets, opt_states, np.array([sums])

    with pytest.raises(RuntimeError, match=rf"training m0: episode 1 produced no valid update "
                                           rf"\({what}\); check the script"):
        train(Broken([MOVING]), CFG)


def test_resume_continues_as_an_uninterrupted_run(tmp_path):
    whole = train(Scripted([FLAT_AT_3, MOVING]), CFG)
    short = dataclasses.replace(CFG, max_episodes=2)
    train(Scripted([FLAT_AT_3, MOVING]), short, checkpoint_dir=tmp_path)
    assert latest_checkpoint(tmp_path).name == "episode-0002"
    seen = []
    res = train(Scripted([FLAT_AT_3, MOVING]), CFG, checkpoint_dir=tmp_path, resume=True,
                progress=lambda *a: seen.append(a))
    assert seen[0] == ("scripted: episode 3", 3, 6)
    assert latest_checkpoint(tmp_path).name == "episode-0006"
    for a, b in zip(whole, res, strict=True):
        assert [c["mean_loss"] for c in a.curve] == [c["mean_loss"] for c in b.curve]
        assert a.converged == b.converged and float(a.net.z[0]) == float(b.net.z[0])
    with pytest.raises(ValueError, match="other training data"):
        train(Scripted([FLAT_AT_3, MOVING], data={"logs": ["x"]}), CFG, checkpoint_dir=tmp_path,
              resume=True)


def test_progress_counts_samples_and_meta_follows_the_mhe():
    seen = []
    (res,) = train(Scripted([MOVING], n_samples=2, dt=0.01), dataclasses.replace(
        CFG, max_episodes=2), progress=lambda *a: seen.append(a))
    assert seen == [("scripted: episode 1", 1, 4), ("scripted: episode 1", 2, 4),
                    ("scripted: episode 2", 3, 4), ("scripted: episode 2", 4, 4)]
    assert res.meta["mhe"] == {"horizon": 10, "dt": 0.01}
    assert res.meta["kind"] == "fixed" and res.meta["context"] == "m0"
    assert res.meta["script"] == 0 and res.meta["training"]["source"] == "script"
    assert res.meta["training"]["config"] == dataclasses.replace(CFG, max_episodes=2).as_dict()
    with pytest.raises(ValueError, match="horizon 10, the TrainConfig 5"):
        train(Scripted([MOVING]), dataclasses.replace(CFG, horizon=5))


def test_default_loss_is_the_command_lines():
    assert TrainConfig().loss == LossConfig(kind="closed_loop")
    assert TrainConfig().stop_rule == "held_out" and CFG.stop_rule == "loss_change"
    # the rates: the paper's for the window losses, the measured ones for the closed loop
    assert CFG.rate == 1e-4 and TrainConfig().rate == 0.01
    assert TrainConfig(net="fixed").rate == 0.05 and TrainConfig(lr=3e-3).rate == 3e-3


class HeldOut(Scripted):
    """A scripted source with held-out flights: model i's held-out loss after t steps."""

    def __init__(self, losses, held):
        super().__init__(losses)
        self.held = held

    def held_out(self, nets):
        return np.array([h(self.steps(n)) for h, n in zip(self.held, nets, strict=True)])


def test_held_out_rule_stops_at_the_first_rise_and_keeps_the_network_before_it():
    """Model 0's held-out loss falls for 3 episodes then rises: it keeps episode 3's network;
    model 1's rises at once: it keeps its start; model 2's falls to the cap."""
    cfg = dataclasses.replace(CFG, loss=LossConfig(), max_episodes=6)
    dip = lambda t: [5.0, 4.0, 3.0, 2.0, 2.5, 1.0, 0.5][t]
    res = train(HeldOut([MOVING] * 3, [dip, lambda t: 5.0 + t, lambda t: 5.0 - 0.1 * t]), cfg)
    src = Scripted([MOVING])
    assert [src.steps(r.net) for r in res] == [3, 0, 6]
    assert [r.converged for r in res] == [True, True, False]
    assert [len(r.curve) for r in res] == [4, 1, 6]
    assert res[0].curve[0]["held_out_before"] == 5.0
    assert [c["held_out"] for c in res[0].curve] == [4.0, 3.0, 2.0, 2.5]
    assert res[0].curve[-1]["kept"] == 3 and res[1].curve[-1]["kept"] == 0
    assert "kept" not in res[2].curve[-1]
    with pytest.raises(ValueError, match="needs a source with held-out flights"):
        train(Scripted([MOVING]), cfg)


@pytest.mark.slow
def test_equal_optimiser_settings_share_one_compile():
    """The optimiser is a static field of the learning estimator: two trainings with equal
    settings (separate objects) must not trace the compiled step again."""
    sup = TrainConfig(loss=SUPERVISED)
    assert ClippedAdam(1e-4, 1.0) == sup.optimiser
    assert hash(ClippedAdam(1e-4, 1.0)) == hash(sup.optimiser)
    traces = []
    listen = lambda event, *a, **k: traces.append(event) if "jaxpr_trace" in event else None
    mhe = MHEConfig(horizon=10)

    @eqx.filter_jit
    def first_step(est):
        return est.optimiser.update(jax.tree.map(jnp.ones_like, est.params), est.opt_state,
                                    est.params)[0]

    def run(cfg):
        net = build_net("weightnet", jax.random.key(0), WM, mhe.dt)
        state = cfg.optimiser.init(eqx.filter(net, eqx.is_array))
        return first_step(learner(cfg, mhe, cfg.loss.as_loss(), net, state, delay=1))

    run(TrainConfig(loss=SUPERVISED))  # compiled here
    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        run(TrainConfig(loss=SUPERVISED))  # a new config, optimiser and loss: the same values
        assert traces == []
        run(TrainConfig(loss=SUPERVISED, lr=1e-3))  # another value: a new program
        assert len(traces) >= 1
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
