"""Training curves."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_training_curve(curve: list[dict], path: str | Path, title: str = "") -> Path:
    """Mean loss per episode (log scale) and mean gradient norm; with the held-out stop, the
    held-out loss beside the training loss (episode 0: before training)."""
    ep = [c["episode"] for c in curve]
    fig, ax = plt.subplots(1, 2, figsize=(8, 3))
    ax[0].semilogy(ep, [c["mean_loss"] for c in curve], "o-", label="training")
    if curve and "held_out" in curve[0]:
        h_ep = [0, *ep] if "held_out_before" in curve[0] else ep
        h = ([curve[0]["held_out_before"]] if "held_out_before" in curve[0] else []) + [
            c["held_out"] for c in curve]
        ax[0].semilogy(h_ep, h, "s--", color="tab:green", label="held-out")
        ax[0].legend(fontsize=8)
    ax[0].set_xlabel("episode")
    ax[0].set_ylabel("mean loss")
    ax[1].semilogy(ep, [c["mean_grad_norm"] for c in curve], "o-", color="tab:orange")
    ax[1].set_xlabel("episode")
    ax[1].set_ylabel("mean gradient norm")
    for a in ax:
        a.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
