"""A model file's members are size-checked before they are read: an archive whose meta.json
inflates to gigabytes is refused from its declared size, not read into memory."""

import json
import zipfile

import pytest

from cnmhe.learning import _artifact
from cnmhe.learning._artifact import read_meta


def bomb(path, meta_bytes: int, weights: bytes = b""):
    """A small archive whose meta.json inflates to meta_bytes (valid JSON, mostly spaces)."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        with z.open("meta.json", "w") as f:
            head, tail = b'{"format_version": 1, "pad": "', b'"}'
            f.write(head)
            f.write(b" " * (meta_bytes - len(head) - len(tail)))
            f.write(tail)
        z.writestr("weights.eqx", weights)
    return path


def test_an_inflating_meta_json_is_refused_from_its_declared_size(tmp_path, monkeypatch):
    path = bomb(tmp_path / "bomb.cnmhe", 20_000_000)
    assert path.stat().st_size < 100_000
    read = []
    monkeypatch.setattr(zipfile.ZipFile, "read", lambda self, *a, **k: read.append(a))
    with pytest.raises(ValueError) as err:
        read_meta(path)
    assert str(err.value) == (
        f"model file {path}: its meta.json is 20 MB once unpacked, more than the 16 MB a "
        "model's metadata may take (a few kB is usual): the file is damaged or not a model "
        "file; retrain or copy it again")
    assert read == []  # refused before any member was read


def test_a_member_larger_than_its_declared_size_is_refused(tmp_path):
    # An archive that declares 1 kB for a 20 MB meta.json (both headers edited): zipfile stops
    # unpacking at the declared size, and the cut member fails its CRC check.
    path = bomb(tmp_path / "m.cnmhe", 20_000_000)
    data = bytearray(path.read_bytes())
    local = data.index(b"PK\x03\x04")          # meta.json's local header comes first
    central = data.index(b"PK\x01\x02")        # and its central-directory entry
    data[local + 22:local + 26] = (1000).to_bytes(4, "little")
    data[central + 24:central + 28] = (1000).to_bytes(4, "little")
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=rf"model file {path} is not a readable model archive "
                                         r"\(truncated or not a model: Bad CRC-32"):
        read_meta(path)


def test_meta_json_that_is_not_a_json_object_is_refused_naming_the_file(tmp_path):
    for name, text in [("a.cnmhe", b"{not json"), ("b.cnmhe", b"[1, 2]"),
                       ("c.cnmhe", b"[" * 100_000 + b"]" * 100_000)]:
        path = tmp_path / name
        with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("meta.json", text)
            z.writestr("weights.eqx", b"")
        with pytest.raises(ValueError, match=rf"model file {path}: its meta.json is not a JSON "
                                             r"object .*retrain or copy it again"):
            read_meta(path)


def test_a_normal_model_file_still_reads(tmp_path):
    import jax

    from cnmhe.estimation._weights import WeightMap
    from cnmhe.learning._nets import build_net, net_spec

    net = build_net("fixed", jax.random.key(0), WeightMap())
    path = _artifact.save_model(tmp_path / "m.cnmhe", net, {"kind": "fixed",
                                                           "net": net_spec("fixed")})
    meta, blob = read_meta(path)
    assert meta["kind"] == "fixed" and len(blob) > 0
    assert json.loads(json.dumps(meta)) == meta
