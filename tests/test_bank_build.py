"""Algorithm 1 once (`contextual.build_bank`) against a source whose V is known by hand, and the
typed manifest it writes (`BankManifest`), including manifests written before it existed."""

import json

import jax
import numpy as np
import pytest

from cnmhe.contextual import (
    BankManifest,
    ContextSpace,
    RecognizerRecord,
    SelectionConfig,
    build_bank,
    file_sha256,
    load_bank,
    select_contexts,
)
from cnmhe.estimation import WeightMap
from cnmhe.learning import build_net, net_spec, save_model
from cnmhe.world import CONTEXT_NAMES, context_by_name

NAMES = ["no_wind", "headwind_low", "headwind_high", "tailwind_high", "updraft_low"]


class TableSource:
    """A source whose models are untrained files and whose V is a fixed table: row i is the
    model of context i evaluated on every context."""

    kind = "sim"
    metric = "rmse_ape"
    seeds = (0,)
    notes = "hand-made table"
    training = {"note": "none"}

    def __init__(self, V: np.ndarray):
        self.space = ContextSpace.paper(contexts=[context_by_name(c) for c in NAMES])
        self.V = V
        self.trained: list[str] = []
        self.evaluated: list[str] = []

    def train(self, root, contexts):
        for c in contexts:
            self.trained.append(c)
            net = build_net("fixed", jax.random.key(0), WeightMap())
            save_model(root / "models" / f"{c}.cnmhe", net,
                       {"kind": "fixed", "context": c, "net": net_spec("fixed")})

    def evaluate(self, root, contexts):
        self.evaluated += list(contexts)
        return np.stack([self.V[NAMES.index(c)] for c in contexts])

    def recognizer(self):
        return RecognizerRecord.of(np.arange(15.0).reshape(5, 3), NAMES)

    def extras(self):
        return {"hand": True}


@pytest.fixture()
def V():
    rng = np.random.default_rng(3)
    table = 0.05 + 0.1 * rng.random((5, 5))
    np.fill_diagonal(table, 0.02)  # each model is best on its own context
    return table


def test_sequential_bank_trains_only_the_picks_in_the_selectors_order(tmp_path, V):
    src = TableSource(V)
    cfg = SelectionConfig.from_selector("fitted")
    res = build_bank(src, tmp_path, 3, selection=cfg, command="test")
    expected = select_contexts(src.space, 3, lambda i: V[i], cfg)
    assert list(res.models) == [NAMES[i] for i in expected.order]
    assert src.trained == src.evaluated == list(res.models)  # K calls each, no context twice
    assert np.array_equal(res.table.values, V[list(expected.order)])
    bank = load_bank(tmp_path)
    m = bank.manifest
    assert m.source == "sim" and m.budget == 3 and not m.full and m.command == "test"
    assert m.picks() == list(res.models) and m.space_contexts == tuple(NAMES)
    assert m.selector == cfg.as_dict() and m.extras == {"hand": True}
    assert np.array_equal(m.recognizer.array, np.arange(15.0).reshape(5, 3))
    raw = json.loads((tmp_path / "manifest.json").read_text())
    assert raw["selection"]["gp"]["acquisition"][0] == [None] * 5  # NaN at the first pick
    assert (tmp_path / "V.png").is_file() and (tmp_path / "V.csv").is_file()


def test_full_bank_trains_everything_and_records_the_three_rules(tmp_path, V):
    src = TableSource(V)
    res = build_bank(src, tmp_path, 2, full=True)
    assert src.trained == NAMES and res.trace is None
    assert np.array_equal(res.table.values, V)
    m = load_bank(tmp_path).manifest
    assert set(m.selection) == {"gp", "random", "kmedian"} and m.full
    # the paper's rule by default; the full table gives the same picks as the sequential run
    seq = select_contexts(src.space, 2, lambda i: V[i], SelectionConfig())
    assert m.picks("gp") == [NAMES[i] for i in seq.order]
    assert len(m.picks("random")) == len(m.picks("kmedian")) == 2


def test_a_budget_outside_the_space_is_refused_before_any_training(tmp_path, V):
    src = TableSource(V)
    with pytest.raises(ValueError, match=r"--budget 6 must lie in 1..5"):
        build_bank(src, tmp_path, 6)
    assert src.trained == []


def test_a_manifest_written_before_the_source_was_recorded_loads_as_a_simulator_bank(tmp_path):
    (tmp_path / "models").mkdir()
    src = TableSource(np.eye(5))
    src.train(tmp_path, ["no_wind"])
    old = {"format": 1, "models": [{"context": "no_wind", "file": "models/no_wind.cnmhe",
                                    "sha256": file_sha256(tmp_path / "models/no_wind.cnmhe")}],
           "selection": {"gp": {"names": ["no_wind"]}}, "selector": {}, "notes": {},
           "has_table": False, "budget": 1, "full": False,
           "recognizer": {"prototypes": np.zeros((13, 3)).tolist()}, "metrics": {"x": 1}}
    (tmp_path / "manifest.json").write_text(json.dumps(old))
    m = load_bank(tmp_path).manifest
    assert m.source == "sim" and m.recognizer.contexts == CONTEXT_NAMES
    assert m.extras == {"metrics": {"x": 1}} and m.picks() == ["no_wind"]


@pytest.mark.parametrize("change, match", [
    ({"source": "wind-tunnel"}, "manifest source 'wind-tunnel'"),
    ({"recognizer": {"prototypes": [[0, 0, 0]], "contexts": ["a", "b"]}},
     "prototypes for 2 contexts"),
])
def test_a_manifest_that_is_not_one_is_refused_with_the_reason(tmp_path, V, change, match):
    build_bank(TableSource(V), tmp_path, 1)
    raw = json.loads((tmp_path / "manifest.json").read_text()) | change
    (tmp_path / "manifest.json").write_text(json.dumps(raw))
    with pytest.raises(ValueError, match=match):
        load_bank(tmp_path)


def test_source_extras_may_not_shadow_the_common_keys():
    with pytest.raises(ValueError, match="common keys"):
        BankManifest(source="logs", models=("a",), space_contexts=("a",), budget=1, full=False,
                     recognizer=None, extras={"budget": 2})
