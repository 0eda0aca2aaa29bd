"""Training checkpoints: one folder per episode, published by one rename.

CKDIR/episode-NNNN holds, for every model being trained (one per name, e.g. per context),
NAME.cnmhe (the network after the episode), NAME.done.cnmhe (the network it converged with, once
it has) and NAME.opt.eqx (the optimiser state), plus progress.json (the names, the episodes done,
the training configuration and, where the source gives one, what it trained on). Every file is
written into a staging folder first and one rename publishes it, so a kill at any moment leaves
either the previous checkpoint or this one, never a network of one episode beside the optimiser
state of another. On resume only the episode cap may change.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

import equinox as eqx

from cnmhe.io import process_alive
from cnmhe.learning._artifact import load_model, save_model

CHECKPOINT_PREFIX = "episode-"
# The options a resumed run may change: it may be extended with more episodes.
_EXTENDABLE = ("max_episodes", "min_episodes")


class Progress(NamedTuple):
    """The state of a training run after `episodes` episodes (one entry per model)."""

    episodes: int
    nets: list
    opt_states: list
    curves: list[list[dict]]
    done: list  # the converged network, or None while it trains


MetaOf = Callable[[int, object, bool], dict]  # (model index, net, converged) -> model metadata


def save_checkpoint(ckdir: Path, names: Sequence[str], config: dict, state: Progress,
                    meta_of: MetaOf, data: dict | None = None) -> Path:
    """Write `state` as CKDIR/episode-NNNN (N = state.episodes) and remove older episodes.

    Args:
        names: one per model (file names in the folder). config: the TrainConfig as a dict.
        meta_of: the model-file metadata of model i. data: what the run trains on (compared on
            resume), or None.
    """
    ckdir.mkdir(parents=True, exist_ok=True)
    final = ckdir / f"{CHECKPOINT_PREFIX}{state.episodes:04d}"
    staging = ckdir / f".staging-{os.getpid()}"
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir()
    try:
        _write_files(staging, names, config, state, meta_of, data)
        if final.exists():  # the same episode again (a resumed run that redid it)
            shutil.rmtree(final)
        _publish(staging, final)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    _prune(ckdir, keep=final)
    return final


def _write_files(folder: Path, names, config: dict, state: Progress, meta_of: MetaOf,
                 data: dict | None) -> None:
    for i, name in enumerate(names):
        save_model(folder / f"{name}.cnmhe", state.nets[i],
                   meta_of(i, state.nets[i], state.done[i] is not None))
        if state.done[i] is not None:
            save_model(folder / f"{name}.done.cnmhe", state.done[i],
                       meta_of(i, state.done[i], True))
        eqx.tree_serialise_leaves(folder / f"{name}.opt.eqx", state.opt_states[i])
    progress = {"contexts": list(names), "episodes": state.episodes, "config": config}
    if data is not None:
        progress["data"] = data
    # progress.json last: a staging folder without it was cut short
    (folder / "progress.json").write_text(json.dumps(progress, indent=1))


def _publish(staging: Path, final: Path) -> None:
    os.replace(staging, final)


def _prune(ckdir: Path, keep: Path) -> None:
    """Remove older episodes and the staging folders that killed runs left behind."""
    for old in ckdir.glob(f"{CHECKPOINT_PREFIX}*"):
        if old != keep and old.is_dir():
            shutil.rmtree(old, ignore_errors=True)
    for staging in ckdir.glob(".staging-*"):
        pid = staging.name.rsplit("-", 1)[-1]
        if pid.isdigit() and not process_alive(int(pid)):
            shutil.rmtree(staging, ignore_errors=True)


def latest_checkpoint(ckdir: str | Path) -> Path | None:
    """The newest complete checkpoint folder in CKDIR, or None."""
    done = sorted(p for p in Path(ckdir).glob(f"{CHECKPOINT_PREFIX}*")
                  if p.is_dir() and p.name[len(CHECKPOINT_PREFIX):].isdigit())
    return done[-1] if done else None


def _resumable(config: dict) -> dict:
    return {k: v for k, v in config.items() if k not in _EXTENDABLE}


def load_checkpoint(ckdir: Path, names: Sequence[str], config: dict,
                    skeleton: Callable[[dict], object], opt_like: Sequence,
                    data: dict | None = None) -> Progress:
    """The state in CKDIR's newest checkpoint; ValueError (in words, with the fix) when it is
    damaged or was made for other names, other options (except the episode cap) or other data.

    Args:
        names, config, data: as given to `save_checkpoint` by the run that resumes.
        skeleton: meta -> a network of the right shapes. opt_like: an optimiser state per model
            (the structure to read into).
    """
    folder = latest_checkpoint(ckdir)
    damaged = (f"the checkpoint in {ckdir} is damaged ({{}}); delete that folder to start over, "
               "or run without --resume")
    if folder is None:
        raise ValueError(damaged.format("no episode-NNNN folder"))
    try:
        state = json.loads((folder / "progress.json").read_text())
        saved = [str(c) for c in state["contexts"]]
        saved_cfg = state["config"]
        episodes = int(state["episodes"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(damaged.format(f"{folder.name}/progress.json: {exc}")) from exc
    if saved != list(names):
        raise ValueError(f"the checkpoint in {ckdir} is for contexts {saved}, not "
                         f"{list(names)}; use another --out or run without --resume")
    config = json.loads(json.dumps(config))  # as JSON gives it back (tuples become lists)
    if _resumable(saved_cfg) != _resumable(config):
        diff = sorted(k for k in set(saved_cfg) | set(config)
                      if k not in _EXTENDABLE and saved_cfg.get(k) != config.get(k))
        raise ValueError(f"the checkpoint in {ckdir} was made with other training options "
                         f"({', '.join(diff)} differ); resume with the same options (only "
                         "--episodes may change), or run without --resume")
    if state.get("data") != json.loads(json.dumps(data)):
        raise ValueError(f"the checkpoint in {ckdir} was made from other training data; use "
                         "another --out or run without --resume")
    nets, opts, curves, done = [], [], [], []
    try:
        for i, name in enumerate(names):
            net, meta = load_model(folder / f"{name}.cnmhe", skeleton)
            nets.append(net)
            curves.append(meta["training"]["curve"])
            opts.append(eqx.tree_deserialise_leaves(folder / f"{name}.opt.eqx", opt_like[i]))
            d = folder / f"{name}.done.cnmhe"
            done.append(load_model(d, skeleton)[0] if d.exists() else None)
    except (OSError, ValueError, KeyError, RuntimeError) as exc:
        raise ValueError(damaged.format(exc)) from exc
    return Progress(episodes, nets, opts, curves, done)
