"""The report's section on the trained models: how each stopped, what it gained on its
held-out flights, and where its force-estimate error sits (bands and lag)."""

from __future__ import annotations

from cnmhe.report._render import Heading, Paragraph, Table


def _mm(loss_m2) -> str:
    return "-" if loss_m2 is None else f"{1e3 * float(loss_m2) ** 0.5:.1f}"


def _mN(x) -> str:
    return "-" if x is None else f"{1e3 * float(x):.1f}"


def _row(name: str, meta: dict) -> tuple[str, ...]:
    tr = meta.get("training", {})
    curve = tr.get("curve", [])
    cfg = tr.get("config", {})
    loss = cfg.get("loss", {}).get("kind", "?")
    d = meta.get("diagnostics", {})
    before = curve[0].get("held_out_before") if curve else None
    held = [c["held_out"] for c in curve if "held_out" in c]
    best = min([before, *held]) if held and before is not None else None
    kept = next((c["kept"] for c in curve if "kept" in c), None)
    stop = (f"first rise, kept {kept}" if kept is not None else
            ("converged" if tr.get("converged") else "cap"))
    lag = d.get("lag_s")
    return (name, f"{meta.get('kind', '?')} ({loss})", f"{len(curve)} ({stop})", _mm(before),
            _mm(best), _mN(d.get("low")), _mN(d.get("mid")), _mN(d.get("high")),
            "-" if lag is None else f"{1e3 * lag:.0f}")


def model_blocks(models: list[tuple[str, dict]]) -> list:
    """Blocks of the section: one row per (name, model-file meta)."""
    if not models:
        return []
    rows = tuple(_row(n, m) for n, m in models)
    table = Table(("model", "kind (loss)", "episodes (stop)", "held-out before, mm",
                   "held-out after, mm", "< 0.5 Hz, mN", "0.5-2 Hz, mN", "> 2 Hz, mN",
                   "lag, ms"), rows,
                  caption="Held-out tracking: RMS of the closed-loop loss on the early-stop "
                          "flights (never the evaluation's), before training and at the model "
                          "kept. Force-estimate error on those flights by band, and its lag.")
    return [Heading("The trained models", 2),
            Paragraph("Each context's model as its file records it. Tracking depends on the "
                      "force estimate's error below about 2 Hz and on its lag; the position "
                      "loop filters out the error above 2 Hz."), table]
