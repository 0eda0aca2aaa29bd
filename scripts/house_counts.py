"""Count the signs of a house with two of everything, in src/cnmhe.

Prints one table (and writes JSON with --json PATH):
- duplicated definitions: top-level functions or classes whose name is defined in more than one
  module (private helpers included; `__init__`-style dunders and `main` excluded);
- private cross-package imports: `from cnmhe.<pkg>._<mod> import ...` in a module outside <pkg>;
- function-level imports: import statements inside a function body;
- functions returning dict: defs annotated `-> dict` (or `dict[...]`);
- files in experiments/.

Usage: python scripts/house_counts.py [--json PATH] [--list]
"""

from __future__ import annotations

import argparse
import ast
import json
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "src" / "cnmhe"


def _package(path: Path) -> str:
    rel = path.relative_to(ROOT)
    return rel.parts[0] if len(rel.parts) > 1 else ""


def _returns_dict(node: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    ann = node.returns
    if ann is None:
        return False
    if isinstance(ann, ast.Subscript):
        ann = ann.value
    return isinstance(ann, ast.Name) and ann.id == "dict"


def count() -> dict[str, list[str]]:
    defined: dict[str, list[str]] = defaultdict(list)
    found: dict[str, list[str]] = {"private cross-package imports": [],
                                   "function-level imports": [],
                                   "functions returning dict": []}
    for path in sorted(ROOT.rglob("*.py")):
        where = str(path.relative_to(ROOT))
        tree = ast.parse(path.read_text(encoding="utf-8"))
        pkg = _package(path)
        for node in tree.body:
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                if not node.name.startswith("__") and node.name != "main":
                    defined[node.name].append(where)
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                parts = node.module.split(".")
                if (parts[0] == "cnmhe" and len(parts) >= 3 and parts[2].startswith("_")
                        and parts[1] != pkg):
                    found["private cross-package imports"].append(f"{where}: {node.module}")
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                if _returns_dict(node):
                    found["functions returning dict"].append(f"{where}: {node.name}")
                for inner in ast.walk(node):
                    if isinstance(inner, ast.Import | ast.ImportFrom) and inner is not node:
                        names = inner.module if isinstance(inner, ast.ImportFrom) else \
                            ", ".join(a.name for a in inner.names)
                        found["function-level imports"].append(f"{where}: {node.name}: {names}")
    dupes = [f"{name}: {', '.join(places)}" for name, places in sorted(defined.items())
             if len(set(places)) > 1]
    files = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "experiments").glob("*.py"))
    return {"duplicated definitions": dupes, **found, "files in experiments/": files}


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("--json", type=Path, default=None, help="also write the counts here")
    ap.add_argument("--list", action="store_true", help="print every item, not only counts")
    args = ap.parse_args()
    counts = count()
    # Function-level imports nested in two functions are seen twice by ast.walk; count each once.
    counts["function-level imports"] = sorted(set(counts["function-level imports"]))
    width = max(len(k) for k in counts)
    print(f"| {'measure':<{width}} | count |")
    print(f"|{'-' * (width + 2)}|-------|")
    for key, items in counts.items():
        print(f"| {key:<{width}} | {len(items):>5} |")
    if args.list:
        for key, items in counts.items():
            print(f"\n## {key}")
            for item in items:
                print(f"- {item}")
    if args.json:
        args.json.write_text(json.dumps({k: len(v) for k, v in counts.items()}, indent=2))


if __name__ == "__main__":
    main()
