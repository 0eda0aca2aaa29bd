"""Model files and banks: round trip, and a clear refusal of truncated, edited, foreign or
inconsistent files."""

import json
import zipfile

import jax
import numpy as np
import pytest

from cnmhe.contextual import BankManifest, PerformanceTable, load_bank, write_manifest
from cnmhe.estimation._weights import WeightMap
from cnmhe.learning._artifact import load_model, read_meta, save_model
from cnmhe.learning._nets import build_net


def skeleton(meta):
    return build_net(meta["net"]["kind"], jax.random.key(1), WeightMap())


def make_model(path, context="no_wind", kind="weightnet", seed=0):
    from cnmhe.learning._nets import net_spec

    net = build_net(kind, jax.random.key(seed), WeightMap())
    save_model(path, net, {"kind": "neuromhe", "context": context, "net": net_spec(kind)})
    return net


def test_round_trip_restores_the_network(tmp_path):
    net = make_model(tmp_path / "m.cnmhe", seed=3)
    back, meta = load_model(tmp_path / "m.cnmhe", skeleton)
    x = np.linspace(-1, 1, 6)
    np.testing.assert_array_equal(net(x), back(x))
    assert meta["context"] == "no_wind" and len(meta["weights_sha256"]) == 64


def test_truncated_file_is_refused(tmp_path):
    make_model(tmp_path / "m.cnmhe")
    data = (tmp_path / "m.cnmhe").read_bytes()
    (tmp_path / "t.cnmhe").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="truncated"):
        read_meta(tmp_path / "t.cnmhe")


def _rewrite(src, dst, meta_edit=None, weights_edit=None):
    with zipfile.ZipFile(src) as z:
        meta = json.loads(z.read("meta.json"))
        blob = z.read("weights.eqx")
    if meta_edit:
        meta_edit(meta)
    if weights_edit:
        blob = weights_edit(blob)
    with zipfile.ZipFile(dst, "w") as z:
        z.writestr("meta.json", json.dumps(meta))
        z.writestr("weights.eqx", blob)


def test_edited_weights_and_other_versions_are_refused(tmp_path):
    make_model(tmp_path / "m.cnmhe")
    flip = lambda b: b[:-9] + bytes([b[-9] ^ 1]) + b[-8:]
    _rewrite(tmp_path / "m.cnmhe", tmp_path / "e.cnmhe", weights_edit=flip)
    with pytest.raises(ValueError, match="checksum"):
        read_meta(tmp_path / "e.cnmhe")
    _rewrite(tmp_path / "m.cnmhe", tmp_path / "v.cnmhe",
             meta_edit=lambda m: m.update(format_version=99))
    with pytest.raises(ValueError, match="format_version 99"):
        read_meta(tmp_path / "v.cnmhe")
    (tmp_path / "x.cnmhe").write_text("not a model")
    with pytest.raises(ValueError, match="not a readable model"):
        read_meta(tmp_path / "x.cnmhe")


def test_weights_that_do_not_fit_the_architecture_are_refused(tmp_path):
    make_model(tmp_path / "m.cnmhe", kind="fixed")
    _rewrite(tmp_path / "m.cnmhe", tmp_path / "w.cnmhe",
             meta_edit=lambda m: m["net"].update(kind="weightnet"))
    with pytest.raises(ValueError, match="checksum|do not fit"):
        load_model(tmp_path / "w.cnmhe", skeleton)


@pytest.fixture()
def bank(tmp_path):
    (tmp_path / "models").mkdir()
    names = ["no_wind", "headwind_high"]
    for i, c in enumerate(names):
        make_model(tmp_path / "models" / f"{c}.cnmhe", context=c, seed=i)
    V = PerformanceTable(np.array([[0.01, 0.05], [0.02, 0.03]]), tuple(names), tuple(names),
                         metric="rmse_ape", seeds=(0,), command="test")
    write_manifest(tmp_path, BankManifest(source="sim", models=tuple(names),
                                          space_contexts=tuple(names), budget=2, full=False,
                                          recognizer=None, selection={"gp": {"names": names}}),
                   table=V)
    return tmp_path


def test_bank_round_trip(bank):
    b = load_bank(bank)
    assert b.contexts == ["no_wind", "headwind_high"]
    assert b.table.best_model_for("headwind_high") == "headwind_high"
    assert b.model_file("no_wind").name == "no_wind.cnmhe"


def test_bank_whose_manifest_disagrees_with_its_files_is_refused(bank):
    (bank / "models" / "headwind_high.cnmhe").unlink()
    with pytest.raises(ValueError, match="missing"):
        load_bank(bank)


def test_bank_with_a_replaced_model_is_refused(bank):
    make_model(bank / "models" / "no_wind.cnmhe", context="no_wind", seed=7)
    with pytest.raises(ValueError, match="checksum"):
        load_bank(bank)


def test_bank_whose_model_was_trained_elsewhere_is_refused(bank):
    m = json.loads((bank / "manifest.json").read_text())
    m["models"][0]["context"] = "tailwind_low"
    (bank / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(ValueError, match="trained on 'no_wind'"):
        load_bank(bank)


def test_not_a_bank(tmp_path):
    with pytest.raises(ValueError, match="no manifest.json"):
        load_bank(tmp_path)
