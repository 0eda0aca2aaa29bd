"""report.md and report.html: the paper's evaluation reproduced in simulation, side by side with
the paper's numbers (Table I, the headline percentages, Figs. 4-7), the selection figures, the
configuration and a section on what the simulation supports and what it does not.

Layout of out_dir: report.md, report.html (self-contained), table1.csv, headline.json,
figures/*.png. Every file is written atomically.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from cnmhe.contextual import plot_table
from cnmhe.dynamics import crazyflie21
from cnmhe.io import atomic_write_text
from cnmhe.report._aggregate import INTERVAL_WORDS, MAX_APE_CASES, TABLE1_COLUMNS
from cnmhe.report._claims import Claim, assess_claims
from cnmhe.report._fig_envs import plot_environments
from cnmhe.report._fig_flights import ape_figure_name, path3d_figure_name, plot_flight_figures
from cnmhe.report._fig_lab import plot_context_speeds, plot_path_forces, plot_wind_labels
from cnmhe.report._fig_max_ape import plot_max_ape
from cnmhe.report._fig_selection import plot_budget, plot_selection
from cnmhe.report._models import model_blocks
from cnmhe.report._paper import (
    HEADLINE_TEXT,
    PAPER_HEADLINE,
    headline,
    paper_headline,
)
from cnmhe.report._render import (
    Block,
    Bullets,
    Code,
    Heading,
    Image,
    Paragraph,
    Table,
    render_html,
    render_markdown,
)
from cnmhe.report._results import EvalResults
from cnmhe.report._table1 import ENV_WORDS, TRAJ_WORDS, cell_table, table1, table1_blocks

FIGURES = "figures"
TITLE = "Contextual NeuroMHE: the paper's evaluation, reproduced in simulation"


def _pct(x: float) -> str:
    return f"{x:.1f} %" if math.isfinite(x) else "n/a"


def _headline_table(results: EvalResults) -> tuple[Table, list[str]]:
    ours, paper, recomputed = headline(results), PAPER_HEADLINE, paper_headline()
    rows = tuple((HEADLINE_TEXT[k], _pct(getattr(ours, k)), f"{paper[k]:.1f} %",
                  _pct(getattr(recomputed, k))) for k in PAPER_HEADLINE)
    table = Table(("Quantity", "Ours", "Paper (printed)", "Paper (recomputed)"), rows,
                  caption="Headline percentages, reduction = 100 (a - b) / a of the means.")
    return table, list(ours.notes)


def _make_figures(out_dir: Path, results, selection, table, study, records, lab=None
                  ) -> list[Image]:
    fig_dir = out_dir / FIGURES
    fig_dir.mkdir(parents=True, exist_ok=True)
    images = []
    plot_max_ape(results, fig_dir / "max_ape.png")
    images.append(Image(f"{FIGURES}/max_ape.png",
                        "Maximum APE of the square and figure-8 flights (Fig. 6): bars the mean "
                        "over seeds, whiskers the 95 % interval (t on the log scale), "
                        "diamonds the paper's averages."))
    envs = None if lab is None else lab.environments
    plot_environments(fig_dir / "environments.png", envs,
                      None if lab is None else lab.contexts)
    images.append(Image(f"{FIGURES}/environments.png",
                        "The three test environments (Figs. 4-5): quadrant contexts, fans (red "
                        "strong, blue weak), hover corners, square and figure-8 paths, mean "
                        "wind speed at flight height."))
    records = {k: v for k, v in (records or {}).items() if v}
    if lab is not None:
        images += _lab_figures(fig_dir, lab, records)
    plot_flight_figures(records, fig_dir, labels={m: results.label(m) for m in results.methods})
    for env, traj in records:
        where = f"environment {ENV_WORDS.get(env, env)}"
        images.append(Image(f"{FIGURES}/{ape_figure_name(env, traj)}",
                            f"APE over time, {where}, {TRAJ_WORDS.get(traj, traj)}; blue: low "
                            "wind, red: high wind, black lines: context switches (Fig. 7, "
                            "left)."))
        if traj == "figure8":
            images.append(Image(f"{FIGURES}/{path3d_figure_name(env)}",
                                f"Figure-8 in {where}: 3D path of each method (solid) against "
                                "the reference (dotted) (Fig. 7, right)."))
    if selection is not None:
        names = (table.context_names if table is not None
                 and len(table.context_names) == selection.mu.shape[1] else None)
        plot_selection(selection, fig_dir / "selection.png", names)
        images.append(Image(f"{FIGURES}/selection.png",
                            f"GP context selection, K = {len(selection.order)}: posterior mu ± "
                            "sigma and acquisition (Eq. 7) at each step, the pick in red."))
    if table is not None:
        plot_table(table, fig_dir / "V.png")
        images.append(Image(f"{FIGURES}/V.png",
                            f"Performance table V ({table.metric}): models x contexts, the best "
                            "model per context boxed."))
    if study is not None:
        plot_budget(study, fig_dir / "budget.png")
        images.append(Image(f"{FIGURES}/budget.png",
                            "Coverage loss (Eq. 5) against the budget K: GP rule (paper and "
                            "fitted alpha), random (mean, 5-95 %), k-median, oracle greedy, "
                            "brute force."))
    return images


def _lab_figures(fig_dir: Path, lab, records) -> list[Image]:
    """The lab's wind as the paths meet it: labels along the paths, force along the base
    controller's flights, training speeds against the speeds met."""
    plot_wind_labels(fig_dir / "wind_labels.png", lab.environments, lab.contexts,
                     lab.paths.height)
    images = [Image(f"{FIGURES}/wind_labels.png",
                    "Mean wind speed on the flight plane and the per-frame label (the nearest "
                    "training context to the wind met) along the hover points, the square and "
                    "the figure-8.")]
    base = {k: v["base"] for k, v in records.items() if "base" in v}
    if base:
        # the flights' vehicle: the evaluation flies the Crazyflie 2.1 (records carry no mass)
        plot_path_forces(fig_dir / "path_forces.png", base, float(crazyflie21().mass))
        images.append(Image(f"{FIGURES}/path_forces.png",
                            "Disturbance force along the base controller's flights as a "
                            "fraction of the weight, with its median and 95th percentile."))
        met: dict[int, list] = {}
        for rec in base.values():
            speed = np.linalg.norm(np.asarray(rec.wind_w), axis=1)
            for c, v in zip(np.asarray(rec.context), speed, strict=True):
                met.setdefault(int(c), []).append(float(v))
        plot_context_speeds(fig_dir / "context_speeds.png", lab.contexts,
                            {k: np.asarray(v) for k, v in met.items() if k != 0})
        images.append(Image(f"{FIGURES}/context_speeds.png",
                            "Each context's training speed (diamonds) beside the wind speeds "
                            "the base controller's test flights met in the frames labelled "
                            "with it (boxes; gusts included)."))
    return images


def _lab_blocks(lab) -> list:
    """The simulated lab's settings: what the calibration chose, and where it comes from."""
    fans = ", ".join(f"{name}: D {m.diameter:g} m, U0 {m.outlet_speed:g} m/s, turbulence "
                     f"{100 * m.turbulence_intensity:.0f} %" for name, m in lab.fan_models)
    s, p = lab.sensing, lab.paths
    rows = (("lab", f"{lab.name} ({lab.source}, digest {lab.digest()})"),
            ("fans", fans),
            ("sensing path", s.path),
            ("camera", f"{s.camera_rate_hz:g} Hz, {1000 * s.camera_latency_s:.0f} ms late, "
                       f"{1000 * s.camera_pos_std_m:g} mm noise"),
            ("radio packet loss", f"{100 * s.link_loss:.0f} % each way"),
            ("paths", f"height {p.height:g} m, square {p.square_speed:g} m/s, figure-8 "
                      f"{p.figure8_speed:g} m/s, climb {p.climb_speed:g} m/s"))
    return [Heading("The simulated lab", 2),
            Paragraph(lab.description),
            Table(("Setting", "Value"), rows, numeric=False)]


def _claims_table(claims) -> Table:
    rows = tuple((c.claim, c.verdict, c.evidence) for c in (Claim(*c) for c in claims))
    return Table(("Claim", "Verdict", "Evidence"), rows,
                 tuple((False, True, False) for _ in rows), numeric=False)


def _crash_blocks(results: EvalResults) -> list:
    crashed = results.crashed_rows()
    if not crashed:
        return [Paragraph("No flight crashed.")]
    rows = tuple((results.label(r.method), str(r.env), r.trajectory, str(r.corner), str(r.seed))
                 for r in crashed)
    return [Paragraph(f"{len(crashed)} of {len(results.rows)} flights crashed; they count in "
                      "their cells as crashed and are left out of every mean."),
            Table(("Method", "Env", "Trajectory", "Corner", "Seed"), rows, numeric=False)]


def _config_blocks(results: EvalResults, manifest) -> list:
    blocks = [Heading("Configuration, seeds and timings", 2),
              Paragraph(f"Seeds: {', '.join(map(str, results.seeds)) or 'none'} "
                        f"({len(results.rows)} flights, methods: "
                        f"{', '.join(results.label(m) for m in results.methods)})."),
              Code(json.dumps(results.config, indent=1, sort_keys=True))]
    manifest = dict(manifest or {})
    timings = manifest.pop("timings", None)
    if timings:
        blocks.append(Table(("Stage", "Time [s]"),
                            tuple((str(k), f"{float(v):.1f}") for k, v in timings.items()),
                            caption="Timings."))
    if manifest:
        blocks += [Paragraph("Manifest:"), Code(json.dumps(manifest, indent=1, default=str))]
    return blocks


def write_report(out_dir: str | os.PathLike, results: EvalResults, *, selection=None,
                 table=None, study=None, records=None, manifest=None, claims=None, lab=None,
                 models=None) -> dict[str, Path]:
    """Write the report of an evaluation.

    Args:
        out_dir: folder to write into (created if needed).
        results: the evaluation (EvalResults).
        selection: optional cnmhe.contextual.SelectionTrace (selection.png).
        table: optional cnmhe.contextual.PerformanceTable V (V.png; also names the contexts of
            selection.png).
        study: optional cnmhe.contextual.StudyResult (budget.png).
        records: optional {(env, trajectory): {method: FlightRecord}} of one seed (Fig. 7
            figures); see load_records.
        manifest: optional dict shown in the configuration section; its "timings" entry
            (stage -> seconds) becomes a table.
        claims: optional list of (claim, verdict, evidence); default assess_claims(results).
        lab: optional cnmhe.world.Lab the flights were flown in: its settings become a
            section, and its wind, labels and forces figures.
        models: optional [(name, model-file meta)]: the trained models' section (stop,
            held-out tracking, force-error bands and lag).
    Returns:
        file name -> path of everything written (report.md, report.html, table1.csv,
        headline.json, figures/<name>.png).
    """
    if not isinstance(results, EvalResults):
        raise ValueError(f"write_report: results must be an EvalResults, got "
                         f"{type(results).__name__}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    claims = assess_claims(results) if claims is None else list(claims)
    images = _make_figures(out_dir, results, selection, table, study, records, lab)
    csv_text, _ = table1(results)
    ours_t1, paper_t1 = table1_blocks(results)
    head_table, head_notes = _headline_table(results)
    max_table = cell_table(results, "max_ape", MAX_APE_CASES,
                           f"Ours: maximum APE, m, {INTERVAL_WORDS}.")
    blocks: list[Block] = [Heading(TITLE, 1)]
    if results.notes:
        blocks.append(Paragraph(results.notes))
    blocks += [Paragraph("Simulated counterpart of the paper's section \"Real-World "
                         "Evaluation\": the same methods, environments and trajectories, "
                         "flown in the project's simulator over several seeds."),
               Heading("Headline percentages", 2), head_table,
               Paragraph("Definition (it reproduces the paper's printed numbers from its own "
                         "table): RMSE rows compare the means over the nine Table I cells; "
                         "max-APE rows compare the means over the six square and figure-8 "
                         "cases.")]
    if head_notes:
        blocks.append(Bullets(tuple(head_notes)))
    blocks += [Heading("Table I: RMSE APE", 2), ours_t1, paper_t1,
               Heading("Maximum APE (Fig. 6 cases)", 2), max_table]
    if any(r.force_rmse is not None for r in results.rows):
        blocks.append(cell_table(results, "force_rmse", TABLE1_COLUMNS,
                                 "Ours: disturbance-force estimate RMSE, N (methods with an "
                                 "estimate)."))
    if lab is not None:
        blocks += _lab_blocks(lab)
    blocks += model_blocks(list(models or []))
    blocks += [Heading("Crashes", 2), *_crash_blocks(results), Heading("Figures", 2), *images,
               Heading("What the simulation supports and what it does not", 2),
               _claims_table(claims), *_config_blocks(results, manifest)]
    written = {f"{FIGURES}/{Path(im.path).name}": out_dir / im.path for im in images}
    paths = {"table1.csv": out_dir / "table1.csv", "headline.json": out_dir / "headline.json",
             "report.md": out_dir / "report.md", "report.html": out_dir / "report.html"}
    atomic_write_text(paths["table1.csv"], csv_text)
    atomic_write_text(paths["headline.json"], json.dumps(
        _finite_or_none({"ours": headline(results).as_dict(), "paper": PAPER_HEADLINE}),
        indent=1, allow_nan=False) + "\n")
    atomic_write_text(paths["report.md"], render_markdown(blocks))
    atomic_write_text(paths["report.html"], render_html(blocks, out_dir, TITLE))
    return {**paths, **written}


def _finite_or_none(obj):
    """JSON has no NaN: undefined numbers become null."""
    if isinstance(obj, dict):
        return {k: _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite_or_none(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
