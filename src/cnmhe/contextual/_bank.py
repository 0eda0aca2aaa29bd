"""The model bank: a folder of trained models plus a manifest.

    BANK/
      manifest.json   format, models in selection order (context, file, sha256), the selection
                      trace (acquisition values and GP posterior at each step), the selector
                      and its options (SelectionConfig.as_dict), notes
      V.json, V.csv   the performance table (models x contexts)
      models/<context>.cnmhe

Loading checks that every model the manifest lists exists, that its file's checksum and its own
metadata (context, format version) agree with the manifest, and that V's rows are the bank's
models: a bank whose manifest disagrees with its files is refused with a message saying which.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

from cnmhe.contextual._table import PerformanceTable
from cnmhe.io._atomic import atomic_write_text
from cnmhe.learning._artifact import read_meta

BANK_FORMAT = 1


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclass
class ModelBank:
    """A loaded bank: model files by context (selection order), V, and the manifest."""

    root: Path
    contexts: list[str]
    files: list[Path]
    table: PerformanceTable | None
    manifest: dict = field(default_factory=dict)

    def model_file(self, context: str) -> Path:
        if context not in self.contexts:
            raise ValueError(f"bank {self.root} has no model for context {context!r}; it has "
                             f"{self.contexts}")
        return self.files[self.contexts.index(context)]


def write_manifest(root: str | Path, contexts: list[str], *, table: PerformanceTable | None = None,
                   selection: dict | None = None, notes: dict | None = None,
                   selector: dict | None = None, **extra) -> Path:
    """Write manifest.json (and V.json / V.csv) for the models already in root/models;
    `selector` records which rule picked them (e.g. {"selector": "transfer", ...})."""
    root = Path(root)
    entries = []
    for c in contexts:
        f = root / "models" / f"{c}.cnmhe"
        if not f.is_file():
            raise ValueError(f"bank {root}: model file for {c!r} missing at {f}")
        entries.append({"context": c, "file": f"models/{c}.cnmhe", "sha256": file_sha256(f)})
    if table is not None:
        table.save(root / "V.json")
        table.save(root / "V.csv")
    manifest = {"format": BANK_FORMAT, "models": entries, "selection": selection or {},
                "selector": selector or {}, "notes": notes or {}, "has_table": table is not None,
                **extra}
    path = root / "manifest.json"
    atomic_write_text(path, json.dumps(manifest, indent=1, default=_jsonable))
    return path


def _jsonable(x):
    import numpy as np

    if isinstance(x, np.ndarray | np.generic):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def load_bank(root: str | Path) -> ModelBank:
    """Load and check a bank folder (see the module docstring)."""
    root = Path(root)
    mpath = root / "manifest.json"
    if not mpath.is_file():
        raise ValueError(f"{root} is not a model bank: no manifest.json (create one with "
                         "`cnmhe select`)")
    try:
        manifest = json.loads(mpath.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"bank {root}: manifest.json is not valid JSON ({exc})") from exc
    if manifest.get("format") != BANK_FORMAT:
        raise ValueError(f"bank {root}: manifest format {manifest.get('format')!r}, this version "
                         f"reads {BANK_FORMAT}")
    contexts, files = [], []
    for i, e in enumerate(manifest.get("models", [])):
        f = root / e["file"]
        if not f.is_file():
            raise ValueError(f"bank {root}: manifest lists {e['file']} (model {i}, context "
                             f"{e['context']!r}) but the file is missing")
        if file_sha256(f) != e["sha256"]:
            raise ValueError(f"bank {root}: {e['file']} does not match the manifest's checksum "
                             "(replaced or edited after the bank was written)")
        meta, _ = read_meta(f)
        if meta.get("context") != e["context"]:
            raise ValueError(f"bank {root}: {e['file']} was trained on {meta.get('context')!r}, "
                             f"the manifest says {e['context']!r}")
        contexts.append(e["context"])
        files.append(f)
    if not contexts:
        raise ValueError(f"bank {root}: the manifest lists no models")
    table = None
    if manifest.get("has_table"):
        vpath = root / "V.json"
        if not vpath.is_file():
            raise ValueError(f"bank {root}: the manifest promises V.json, which is missing")
        table = PerformanceTable.load(vpath)
        if list(table.model_names) != contexts:
            raise ValueError(f"bank {root}: V's rows {list(table.model_names)} are not the bank's "
                             f"models {contexts}")
    return ModelBank(root, contexts, files, table, manifest)
