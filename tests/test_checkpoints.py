"""Training checkpoints are one unit: a kill at any moment of a checkpoint write leaves either
the previous episode's checkpoint or the new one, with the network and the optimiser state of
the same episode; a damaged checkpoint and a changed option are said in words; --resume may
extend the episode cap."""

import json
import subprocess
import sys
import textwrap

import equinox as eqx
import jax
import numpy as np
import pytest
from typer.testing import CliRunner

import cnmhe.learning._checkpoint as C
from cnmhe.cli import app
from cnmhe.estimation import MHEConfig, WeightMap
from cnmhe.learning import TrainConfig, build_net

CONTEXTS = ["no_wind", "headwind_high"]

# Builds the state of episode e: every leaf of each network and of each optimiser state equals
# e (so a mixed pair is visible), and writes checkpoints for episodes 1 .. upto.
STATE = textwrap.dedent("""
    import os, sys
    import equinox as eqx, jax, jax.numpy as jnp
    import cnmhe; cnmhe.configure()
    import cnmhe.learning._checkpoint as C
    from cnmhe.estimation import MHEConfig, WeightMap
    from cnmhe.learning import TrainConfig, build_net, model_meta

    cfg = TrainConfig(max_episodes=5, samples=1)
    wm, mhe = WeightMap(horizon=cfg.horizon), MHEConfig(horizon=cfg.horizon)
    names = {contexts!r}
    opt = cfg.optimiser

    def fill(tree, e):
        return jax.tree.map(lambda x: jnp.full_like(x, e) if eqx.is_array(x) else x, tree)

    def state(e):
        nets = [fill(build_net(cfg.net, jax.random.key(0), wm, mhe.dt), e) for _ in names]
        opts = [fill(opt.init(eqx.filter(n, eqx.is_array)), e) for n in nets]
        curves = [[{{"episode": k + 1, "mean_loss": 1.0 / (k + 1)}} for k in range(e)]
                  for _ in names]
        return C.Progress(e, nets, opts, curves, [None] * len(names))

    def save(e):
        st = state(e)
        meta_of = lambda i, net, done: model_meta(cfg, mhe, names[i], st.curves[i], done)
        C.save_checkpoint(__import__("pathlib").Path({ckdir!r}), names, cfg.as_dict(), st,
                          meta_of)
""")


def _run(tmp_path, body: str) -> int:
    ckdir = str(tmp_path / "ck")
    code = STATE.format(contexts=CONTEXTS, ckdir=ckdir) + textwrap.dedent(body)
    return subprocess.run([sys.executable, "-c", code], capture_output=True).returncode


def _load(tmp_path, cfg=None, data=None):
    cfg = cfg or TrainConfig(max_episodes=5, samples=1)
    wm, mhe = WeightMap(horizon=cfg.horizon), MHEConfig(horizon=cfg.horizon)
    skeleton = lambda m: build_net(m["net"]["kind"], jax.random.key(0), wm, mhe.dt)
    like = [cfg.optimiser.init(eqx.filter(build_net(cfg.net, jax.random.key(0), wm, mhe.dt),
                                          eqx.is_array)) for _ in CONTEXTS]
    return C.load_checkpoint(tmp_path / "ck", CONTEXTS, cfg.as_dict(), skeleton, like, data)


def _episode_of(tmp_path) -> int:
    """The episode of the resumed state, after checking that every part agrees on it."""
    st = _load(tmp_path)
    seen = {st.episodes}
    nets, opts, curves = st.nets, st.opt_states, st.curves
    for net, opt, curve in zip(nets, opts, curves, strict=True):
        for leaf in jax.tree.leaves(eqx.filter(net, eqx.is_array)) + jax.tree.leaves(opt):
            seen.update(np.unique(np.asarray(leaf)).tolist())
        seen.add(len(curve))
    assert len(seen) == 1, f"a resumed checkpoint mixes episodes {sorted(seen)}"
    return int(seen.pop())


KILLS = {
    # while the staging folder is half written: after the first model file
    "mid-write": """
        save(1)
        real = C.save_model
        n = [0]
        def dying(*a, **k):
            n[0] += 1
            if n[0] == 2:
                os._exit(9)
            return real(*a, **k)
        C.save_model = dying
        save(2)
    """,
    # everything written, the rename not yet done
    "before-rename": """
        save(1)
        C._publish = lambda staging, final: os._exit(9)
        save(2)
    """,
    # renamed, the previous episode not yet removed
    "after-rename": """
        save(1)
        C._prune = lambda ckdir, keep: os._exit(9)
        save(2)
    """,
}


@pytest.mark.slow
@pytest.mark.parametrize("moment,expected", [("mid-write", 1), ("before-rename", 1),
                                             ("after-rename", 2)])
def test_a_kill_during_a_checkpoint_write_resumes_consistently(tmp_path, moment, expected):
    assert _run(tmp_path, KILLS[moment]) == 9
    assert _episode_of(tmp_path) == expected
    # and the next checkpoint write cleans up what the killed one left
    assert _run(tmp_path, "save(3)") == 0
    assert _episode_of(tmp_path) == 3
    assert sorted(p.name for p in (tmp_path / "ck").iterdir()) == ["episode-0003"]


@pytest.mark.slow
def test_resume_accepts_another_episode_cap_but_not_other_options(tmp_path):
    assert _run(tmp_path, "save(2)") == 0
    st = _load(tmp_path, TrainConfig(max_episodes=9, samples=1))
    assert st.episodes == 2 and len(st.curves[0]) == 2
    with pytest.raises(ValueError, match=r"\(lr differ\).*only --episodes may change"):
        _load(tmp_path, TrainConfig(max_episodes=5, samples=1, lr=1e-3))
    with pytest.raises(ValueError, match="made from other training data"):
        _load(tmp_path, data={"logs": ["0" * 64]})


def test_a_damaged_checkpoint_is_named_not_a_traceback(tmp_path):
    out = tmp_path / "bank"
    # the closed-loop default trains a fixed theta first: its checkpoints are in fixed/
    ep = out / "checkpoints" / "no_wind" / "fixed" / "episode-0001"
    ep.mkdir(parents=True)
    (ep / "progress.json").write_text('{"contexts": ["no_wi')  # cut short
    r = CliRunner().invoke(app, ["train", "--context", "no_wind", "--resume", "--samples", "1",
                                 "--windows", "1", "--episodes", "1", "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert "is damaged" in r.stderr and "progress.json" in r.stderr
    assert "Traceback" not in r.output and "JSONDecodeError" not in r.output


@pytest.mark.slow
def test_a_checkpoint_of_other_contexts_is_named(tmp_path):
    assert _run(tmp_path, "save(1)") == 0
    state = json.loads((tmp_path / "ck" / "episode-0001" / "progress.json").read_text())
    assert state["contexts"] == CONTEXTS
    cfg = TrainConfig(max_episodes=5, samples=1)
    with pytest.raises(ValueError, match="is for contexts"):
        C.load_checkpoint(tmp_path / "ck", ["no_wind"], cfg.as_dict(), None, [])


def test_one_episode_cap_is_accepted():
    """`--episodes 1` used to fail on an option the user never set (min_episodes)."""
    cfg = TrainConfig(max_episodes=1)
    assert cfg.min_episodes == 1
    r = CliRunner().invoke(app, ["train", "--context", "no_wind", "--episodes", "0"])
    assert r.exit_code == 2 and "--episodes must be >= 1" in r.stderr
    assert "TrainConfig" not in r.output
