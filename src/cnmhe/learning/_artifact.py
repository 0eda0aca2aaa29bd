"""Trained models as single files, written atomically and checked on load.

A model file is a zip archive with two members:
- `meta.json`: format version, package version, the kind of model ("neuromhe" or "fixed"), the
  network architecture, the weight-map and MHE settings, the context it was trained on, the
  training configuration and curve, and the SHA-256 of the weights;
- `weights.eqx`: the network's leaves (equinox.tree_serialise_leaves).
Loading rebuilds the network skeleton from the metadata, verifies the checksum and the format
version, and raises a ValueError that says what is wrong (truncated, edited, other version).
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import equinox as eqx
import numpy as np

import cnmhe
from cnmhe.estimation import WeightMap
from cnmhe.io import atomic_write_bytes
from cnmhe.learning._nets import skeleton_from_meta

Net = TypeVar("Net")  # the network type the skeleton builds

FORMAT_VERSION = 1
# Largest unpacked members read: a model's meta.json takes a few kB (configuration, training
# curve, the digests of its training logs), its weights a few hundred kB. The sizes an archive
# declares are checked before a byte is unpacked (zipfile never unpacks past them: a member
# larger than declared fails its CRC check), so a small file cannot inflate into gigabytes.
MAX_META_BYTES = 16_000_000
MAX_WEIGHTS_BYTES = 512_000_000


def _weights_bytes(net) -> bytes:
    buf = io.BytesIO()
    eqx.tree_serialise_leaves(buf, net)
    return buf.getvalue()


def save_model(path: str | Path, net, meta: dict) -> Path:
    """Write net + meta to `path` atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = _weights_bytes(net)
    full = {**meta, "format_version": FORMAT_VERSION, "cnmhe_version": cnmhe.__version__,
            "weights_sha256": hashlib.sha256(blob).hexdigest()}
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("meta.json", json.dumps(full, indent=1, default=_jsonable))
        z.writestr("weights.eqx", blob)
    atomic_write_bytes(path, buf.getvalue())
    return path


def _jsonable(x):
    if isinstance(x, np.ndarray | np.generic):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def _check_size(z: zipfile.ZipFile, path: Path, name: str, limit: int, what: str,
                usual: str) -> None:
    size = z.getinfo(name).file_size
    if size > limit:
        raise ValueError(f"model file {path}: its {name} is {size / 1e6:.3g} MB once unpacked, "
                         f"more than the {limit / 1e6:g} MB a model's {what} may take ({usual} "
                         "is usual): the file is damaged or not a model file; retrain or copy it "
                         "again")


def _parse_meta(path: Path, raw: bytes) -> dict:
    try:
        meta = json.loads(raw)
    except (ValueError, RecursionError) as exc:  # bad JSON or UTF-8; absurdly deep nesting
        meta = exc
    if not isinstance(meta, dict):
        why = meta if isinstance(meta, Exception) else f"a JSON {type(meta).__name__}"
        raise ValueError(f"model file {path}: its meta.json is not a JSON object ({why}); the "
                         "file is damaged or not a model file: retrain or copy it again")
    return meta


def read_meta(path: str | Path) -> tuple[dict, bytes]:
    """(meta, weight bytes) of a model file, with every check except the skeleton's.

    The members' unpacked sizes are checked (at most MAX_META_BYTES and MAX_WEIGHTS_BYTES)
    before they are read."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"model file {path} does not exist")
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            lacking = sorted({"meta.json", "weights.eqx"} - names)
            if lacking:
                raise ValueError(f"model file {path} lacks {lacking}: not a model file")
            _check_size(z, path, "meta.json", MAX_META_BYTES, "metadata", "a few kB")
            _check_size(z, path, "weights.eqx", MAX_WEIGHTS_BYTES, "weights", "under 1 MB")
            raw = z.read("meta.json")
            blob = z.read("weights.eqx")
    except (zipfile.BadZipFile, EOFError, OSError, NotImplementedError) as exc:
        raise ValueError(f"model file {path} is not a readable model archive (truncated or not "
                         f"a model: {exc}); retrain or copy it again") from exc
    meta = _parse_meta(path, raw)
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise ValueError(f"model file {path} has format_version {version!r}; this cnmhe "
                         f"({cnmhe.__version__}) reads version {FORMAT_VERSION}: retrain it")
    digest = hashlib.sha256(blob).hexdigest()
    if digest != meta.get("weights_sha256"):
        raise ValueError(f"model file {path}: the weights' checksum does not match its metadata "
                         "(the file was edited or corrupted); retrain or copy it again")
    return meta, blob


def load_model(path: str | Path, skeleton_from_meta: Callable[[dict], Net]) -> tuple[Net, dict]:
    """(net, meta): `skeleton_from_meta(meta)` builds a network of the right shapes."""
    meta, blob = read_meta(path)
    skeleton = skeleton_from_meta(meta)
    try:
        net = eqx.tree_deserialise_leaves(io.BytesIO(blob), skeleton)
    except Exception as exc:  # shapes disagree with the metadata
        raise ValueError(f"model file {path}: the weights do not fit the architecture in its "
                         f"metadata ({exc})") from exc
    return net, meta


def load_net(path: str | Path) -> tuple[object, dict]:
    """(net, meta) of a model file: the network rebuilt from its metadata, then its weights."""
    wm = WeightMap()
    return load_model(path, lambda m: skeleton_from_meta(m, wm))
