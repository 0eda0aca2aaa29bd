"""Does the learning pay in the closed loop? Base, hand-tuned MHE, the closed-loop fixed theta,
NeuroMHE with the paper's loss, NeuroMHE with the closed-loop loss and the true-force oracle on
every context's training route, held-out seeds.

    python scripts/closed_loop_study.py --bank runs/reproduce/bank --paper runs/paper_loss
        [--seeds 5] [--out runs/closed_loop_study]

--bank holds the closed-loop models (models/<c>.cnmhe and their fixed starts models/fixed/,
as `cnmhe select --full` and `cnmhe reproduce` write them); --paper the paper-loss models
(trained there with `--train-paper` if missing: `cnmhe select --full --loss paper` trains the
same). Writes OUT/study.json and OUT/study.md.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cnmhe
from cnmhe.experiments._clstudy import closed_loop_study, study_markdown
from cnmhe.experiments._simsource import train_models
from cnmhe.learning import LossConfig, TrainConfig
from cnmhe.world import BUILTIN_LABS, builtin_lab, default_lab, load_lab

cnmhe.configure()  # float64, CPU devices, compile cache: before any array


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("--bank", type=Path, required=True)
    ap.add_argument("--paper", type=Path, required=True)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--contexts", default=None, help="comma-separated (default all 13)")
    ap.add_argument("--train-paper", action="store_true",
                    help="train the missing paper-loss models into --paper first")
    ap.add_argument("--episodes", type=int, default=20, help="paper-loss training cap")
    ap.add_argument("--lab", default=None, help="lab file or name (default the paper's)")
    ap.add_argument("--out", type=Path, default=Path("runs/closed_loop_study"))
    a = ap.parse_args()
    lab = (default_lab() if a.lab is None else builtin_lab(a.lab) if a.lab in BUILTIN_LABS
           else load_lab(a.lab))
    contexts = [c.strip() for c in a.contexts.split(",")] if a.contexts else None
    t0 = time.perf_counter()
    if a.train_paper:
        # the paper's method: its loss (Eq. 8, learned online) and its six inputs
        cfg = TrainConfig(loss=LossConfig(kind="paper"), max_episodes=a.episodes,
                          features="paper")
        train_models(a.paper, contexts or [c.name for c in lab.contexts], cfg.as_dict(),
                     lab=lab)
        print(f"paper-loss models ready in {time.perf_counter() - t0:.0f} s", flush=True)
    study = closed_loop_study(a.bank, a.paper, seeds=a.seeds, contexts=contexts, lab=lab)
    study["wall_s"] = time.perf_counter() - t0
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "study.json").write_text(json.dumps(study, indent=1) + "\n")
    md = study_markdown(study)
    (a.out / "study.md").write_text(md)
    print(md)
    print(f"wrote {a.out}/study.json and study.md in {study['wall_s']:.0f} s")


if __name__ == "__main__":
    main()
