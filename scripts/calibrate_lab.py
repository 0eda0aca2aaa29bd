"""Calibrate the simulated lab on the base controller alone (issue 12, item 3).

    python scripts/calibrate_lab.py [--lab FILE] [--out DIR] [--seeds 2] [--quick]
        [--write-lab FILE] [--json PATH]

Flies only the Base controller (EKF + Lee, disturbance-unaware) on Table I's paths over the
candidate path speeds, camera latencies and packet losses, then the candidate fan speeds and
turbulence (a coordinate search, cnmhe.experiments._calibrate), with calibration seeds that no
test flight uses, and picks the candidate whose nine cells are closest to the paper's Base row
in the worst cell (|ln(sim / paper)|). Writes calibration.md (the chosen settings, paper vs
simulated per cell, the top candidates) and calibration.json into --out; --write-lab writes the
lab with the chosen settings. No other method is flown or looked at.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cnmhe
from cnmhe.experiments._calibrate import (
    QUICK_GRID,
    STAGES,
    CalibrationGrid,
    calibrate,
    calibration_markdown,
    lab_with,
)
from cnmhe.experiments._seeds import calibration_seed
from cnmhe.io import atomic_write_text, json_default
from cnmhe.world import LabError, default_lab, load_lab, write_lab

cnmhe.configure()  # float64, CPU devices, compile cache: before any array


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("--lab", type=Path, default=None, help="lab file (default: the paper lab)")
    ap.add_argument("--out", type=Path, default=Path("runs/calibration"))
    ap.add_argument("--seeds", type=int, default=2, help="calibration flights per path")
    ap.add_argument("--quick", action="store_true", help="two candidates only (a smoke run)")
    ap.add_argument("--write-lab", type=Path, default=None,
                    help="write the lab with the chosen settings here")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    a = ap.parse_args()
    if not 1 <= a.seeds <= 20:
        sys.exit(f"error: --seeds {a.seeds}: use 1..20 calibration flights per path")
    if a.out.exists() and not a.out.is_dir():
        sys.exit(f"error: --out '{a.out}' is a file, not a folder; give a folder name")
    try:
        lab = load_lab(a.lab) if a.lab is not None else default_lab()
    except LabError as e:
        sys.exit(f"error: {e}")
    grid = QUICK_GRID if a.quick else CalibrationGrid()
    n = sum(len(grid.stage(names, grid.start())) for names in STAGES)
    print(f"calibrating lab {lab.name!r} on the base controller: {n} candidates x 36 paths x "
          f"{a.seeds} seeds", file=sys.stderr)
    t0 = time.perf_counter()
    cal = calibrate(grid, lab=lab, seeds=tuple(calibration_seed(k) for k in range(a.seeds)),
                    progress=lambda line: print(f"  {line} ({time.perf_counter() - t0:.0f} s)",
                                                file=sys.stderr))
    text = calibration_markdown(cal)
    text += f"\nWall time {time.perf_counter() - t0:.0f} s on this machine.\n"
    a.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.out / "calibration.md", text)
    record = {"lab": lab.name, "seeds": a.seeds, "chosen": cal.chosen,
              "results": list(cal.results)}
    payload = json.dumps(record, indent=1, default=json_default)
    atomic_write_text(a.out / "calibration.json", payload)
    if a.json is not None:
        atomic_write_text(a.json, payload)
    if a.write_lab is not None:
        write_lab(lab_with(lab, cal.chosen["setting"]), a.write_lab)
    print(text)


if __name__ == "__main__":
    main()
