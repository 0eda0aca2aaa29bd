"""Where a run's time went on JAX's tracing, lowering and compiling, from a CNMHE_COMPILE_LOG file.

    CNMHE_COMPILE_LOG=runs/compiles.jsonl make test
    python scripts/compile_report.py runs/compiles.jsonl [--top 25]

Prints the totals, then the seconds by test file (a README command's process counts for the
test that ran it), by command, and the programs that cost most (a name compiled many times is
a program built for many shapes or settings). A compile that the persistent cache answered is
counted too, with the time its load took (seconds for a large program: the closed-loop
gradient's executable loads in 7-18 s).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections import defaultdict
from pathlib import Path


def load(path: Path) -> list[dict]:
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            print(f"{path}:{n}: not a JSON line (a process killed while writing?); skipped",
                  file=sys.stderr)
    return rows


def test_file(test: str) -> str:
    """'tests/test_x.py::test_y (call)' -> 'tests/test_x.py'; '' -> '(no test)'."""
    return test.split("::")[0] if test else "(no test)"


def table(title: str, groups: dict[str, dict[str, float]], top: int) -> None:
    print(f"\n{title}")
    print(f"{'':60s} {'trace s':>8s} {'lower s':>8s} {'compile s':>9s} {'n':>5s}")
    order = sorted(groups, key=lambda k: -sum(v for c, v in groups[k].items() if c != "n"))
    for key in order[:top]:
        g = groups[key]
        print(f"{key[:60]:60s} {g['trace']:8.1f} {g['lower']:8.1f} {g['compile']:9.1f} "
              f"{int(g['n']):5d}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("log", type=Path, help="the CNMHE_COMPILE_LOG file of a run")
    ap.add_argument("--top", type=int, default=25, help="rows per table (default 25)")
    args = ap.parse_args(argv)
    if not args.log.is_file():
        print(f"compile_report: no file {args.log}; run with CNMHE_COMPILE_LOG={args.log}",
              file=sys.stderr)
        return 2
    rows = load(args.log)

    def empty():
        return {"trace": 0.0, "lower": 0.0, "compile": 0.0, "n": 0.0}

    by_file, by_command, by_fun = (defaultdict(empty) for _ in range(3))
    total = empty()
    for r in rows:
        command = r["command"].split(" -m pytest")[0] if "pytest" in r["command"] else r["command"]
        fun = re.sub(r"^jit\((.*)\)$", r"\1", r["fun"])  # a trace is named f, its compile jit(f)
        for g in (by_file[test_file(r["test"])], by_command[command], by_fun[fun], total):
            g[r["kind"]] += r["s"]
            g["n"] += r["kind"] == "compile"
    print(f"{len(rows)} events from {len({r['pid'] for r in rows})} processes: trace "
          f"{total['trace']:.0f} s, lower {total['lower']:.0f} s, compile {total['compile']:.0f} s "
          f"({int(total['n'])} compiles or cache loads)")
    table("By test file", by_file, args.top)
    table("By command (a pytest worker, or a README command it ran)", by_command, args.top)
    table("By program", by_fun, args.top)
    return 0


if __name__ == "__main__":
    sys.exit(main())
