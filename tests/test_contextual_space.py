"""Context space: the paper's 13 contexts embedded in [0, 1]^d, and user config files."""

import json
from types import SimpleNamespace

import numpy as np
import pytest

from cnmhe.contextual import ContextSpace, pairwise_distances

# Stand-ins with the documented attributes of cnmhe.world.Context (index, name, direction, level,
# speed, wind_dir_w): a training line along the world axis `fwd`, headwind blowing against it.
LOW, HIGH = 1.5, 3.0


def stand_in_contexts(fwd=(1.0, 0.0, 0.0)):
    fwd = np.asarray(fwd, float)
    up = np.array([0.0, 0.0, 1.0])
    left = np.cross(up, fwd)
    dirs = {"left_crosswind": -left, "right_crosswind": left, "headwind": -fwd,
            "tailwind": fwd, "updraft": up, "downdraft": -up}
    out = [SimpleNamespace(index=0, name="no_wind", direction="none", level="none", speed=0.0,
                           wind_dir_w=np.zeros(3))]
    for d, v in dirs.items():
        for level, speed in (("low", LOW), ("high", HIGH)):
            out.append(SimpleNamespace(index=len(out), name=f"{d}_{level}", direction=d,
                                       level=level, speed=speed, wind_dir_w=v))
    return out


@pytest.fixture(scope="module")
def paper3d():
    return ContextSpace.paper("wind3d", stand_in_contexts())


def test_wind3d_embedding_known_points(paper3d):
    sp = paper3d
    assert sp.n == 13 and sp.d == 3 and sp.dims == ("wind_fwd", "wind_left", "wind_up")
    assert np.all((sp.embedding >= 0) & (sp.embedding <= 1))
    np.testing.assert_array_equal(sp.embedding[sp.index("no_wind")], [0.5, 0.5, 0.5])
    assert sp.centre_index() == sp.index("no_wind")
    # headwind at 1.5 m/s of s_max = 3 m/s: air moves backwards at half the range -> 0.25
    np.testing.assert_allclose(sp.embedding[sp.index("headwind_low")], [0.25, 0.5, 0.5])
    np.testing.assert_allclose(sp.embedding[sp.index("tailwind_high")], [1.0, 0.5, 0.5])
    np.testing.assert_allclose(sp.embedding[sp.index("updraft_high")], [0.5, 0.5, 1.0])
    # left crosswind blows from the left: air moves to the right (-left)
    np.testing.assert_allclose(sp.embedding[sp.index("left_crosswind_high")], [0.5, 0.0, 0.5])
    D = sp.distances()
    assert D[sp.index("headwind_high"), sp.index("tailwind_high")] == pytest.approx(1.0)
    assert D[sp.index("no_wind"), sp.index("downdraft_low")] == pytest.approx(0.25)
    np.testing.assert_allclose(D, D.T)
    np.testing.assert_allclose(np.diag(D), 0.0)
    assert sp.params[sp.index("updraft_low")]["wind_z_w"] == pytest.approx(LOW)
    assert sp.params[sp.index("headwind_low")]["direction_code"] == 3.0


def test_default_space_from_the_world():
    from cnmhe.world import CONTEXTS

    sp = ContextSpace.paper()  # default: wind3d over cnmhe.world.CONTEXTS
    assert sp.names == tuple(c.name for c in CONTEXTS) and sp.names[0] == "no_wind"
    assert sp.dims == ("wind_fwd", "wind_left", "wind_up")
    assert np.all((sp.embedding >= 0) & (sp.embedding <= 1))
    assert sp.centre_index() == 0
    np.testing.assert_array_equal(sp.embedding[0], [0.5, 0.5, 0.5])
    ratio = CONTEXTS[sp.index("headwind_low")].speed / max(c.speed for c in CONTEXTS)
    np.testing.assert_allclose(sp.embedding[sp.index("headwind_low")], [0.5 - ratio / 2, 0.5, 0.5])
    np.testing.assert_allclose(sp.embedding[sp.index("downdraft_high")], [0.5, 0.5, 0.0])


def test_wind3d_is_relative_to_the_flight_direction(paper3d):
    # the same contexts flown along world +y (and along a diagonal) embed identically
    for fwd in ((0.0, 1.0, 0.0), (np.sqrt(0.5), -np.sqrt(0.5), 0.0)):
        other = ContextSpace.paper("wind3d", stand_in_contexts(fwd))
        np.testing.assert_allclose(other.embedding, paper3d.embedding, atol=1e-12)


def test_paper2d_embedding():
    sp = ContextSpace.paper("paper2d", stand_in_contexts())
    assert sp.dims == ("direction_code", "speed")
    assert np.all((sp.embedding >= 0) & (sp.embedding <= 1))
    np.testing.assert_array_equal(sp.embedding[sp.index("no_wind")], [0.0, 0.0])
    np.testing.assert_allclose(sp.embedding[sp.index("headwind_high")], [0.5, 1.0])
    np.testing.assert_allclose(sp.embedding[sp.index("downdraft_low")], [1.0, 0.5])
    # the box centre (0.5, 0.5) is exactly headwind_low in this embedding
    assert sp.names[sp.centre_index()] == "headwind_low"


def test_paper_space_rejects_bad_input():
    with pytest.raises(ValueError, match="embedding must be one of"):
        ContextSpace.paper("polar", stand_in_contexts())
    bad = stand_in_contexts()
    bad[3].direction = "sideways"
    with pytest.raises(ValueError, match="sideways"):
        ContextSpace.paper("wind3d", bad)


def test_space_is_immutable_and_validated(paper3d):
    with pytest.raises(ValueError):
        paper3d.embedding[0, 0] = 0.1
    with pytest.raises(ValueError, match="unknown context 'gale'"):
        paper3d.index("gale")
    with pytest.raises(ValueError, match="single context"):
        ContextSpace.from_features(["a"], [[1.0]], ["x"])
    with pytest.raises(ValueError, match="duplicate context names"):
        ContextSpace.from_features(["a", "a"], [[1.0], [2.0]], ["x"])
    with pytest.raises(ValueError, match="non-finite"):
        ContextSpace.from_features(["a", "b"], [[1.0], [np.nan]], ["x"])


def test_from_features_normalisation():
    sp = ContextSpace.from_features(["a", "b", "c"], [[0.0, 5.0], [2.0, 5.0], [4.0, 5.0]],
                                    ["speed", "mass"])
    np.testing.assert_allclose(sp.embedding, [[0, 0.5], [0.5, 0.5], [1, 0.5]])
    sp = ContextSpace.from_features(["a", "b"], [[1.0], [2.0]], ["speed"],
                                    bounds={"speed": (0.0, 4.0)})
    np.testing.assert_allclose(sp.embedding[:, 0], [0.25, 0.5])
    np.testing.assert_allclose(sp.lo, [0.0])
    np.testing.assert_allclose(sp.hi, [4.0])
    with pytest.raises(ValueError, match=r"bounds.speed .*\['b'\] lie outside"):
        ContextSpace.from_features(["a", "b"], [[1.0], [5.0]], ["speed"],
                                   bounds={"speed": (0.0, 4.0)})
    np.testing.assert_allclose(pairwise_distances([[0, 0]], [[3, 4], [0, 1]]), [[5.0, 1.0]])


TOML_SPACE = """
description = "wind and payload"
embed = ["wind_speed", "payload_mass"]

[[contexts]]
name = "calm"
params = { wind_speed = 0.0, payload_mass = 0.0, sensor_noise = 0.01 }

[grid]
ranges.wind_speed = { lo = 1.0, hi = 3.0, num = 3 }
ranges.payload_mass = { lo = 0.0, hi = 0.01, num = 2 }
fixed = { sensor_noise = 0.02 }

[bounds]
wind_speed = { lo = 0.0, hi = 4.0 }
"""


def test_config_toml_loads(tmp_path):
    path = tmp_path / "space.toml"
    path.write_text(TOML_SPACE)
    sp = ContextSpace.from_config(path)
    assert sp.n == 1 + 3 * 2 and sp.dims == ("wind_speed", "payload_mass")
    assert sp.names[0] == "calm" and sp.names[1] == "wind_speed=1,payload_mass=0"
    assert sp.names[-1] == "wind_speed=3,payload_mass=0.01"
    assert sp.params[-1] == {"wind_speed": 3.0, "payload_mass": 0.01, "sensor_noise": 0.02}
    np.testing.assert_allclose(sp.embedding[-1], [0.75, 1.0])  # speed bounds (0, 4)
    np.testing.assert_allclose(sp.embedding[0], [0.0, 0.0])
    assert sp.description == "wind and payload"


def test_config_json_loads(tmp_path):
    path = tmp_path / "space.json"
    path.write_text(json.dumps({"contexts": [
        {"name": "a", "params": {"speed": 0.0, "noise": 0.1}},
        {"name": "b", "params": {"speed": 2.0, "noise": 0.3}},
        {"name": "c", "params": {"speed": 4, "noise": 0.2}}]}))
    sp = ContextSpace.from_config(path)
    assert sp.names == ("a", "b", "c") and sp.dims == ("speed", "noise")
    np.testing.assert_allclose(sp.embedding, [[0, 0], [0.5, 1], [1, 0.5]])


BAD_CONFIGS = [
    ({}, "contexts: the space is empty"),
    ({"contexts": [{"name": "a", "params": {"s": 1.0}}]}, "single context"),
    ({"grid": {"ranges": {"s": {"lo": 1.0, "hi": 1.0, "num": 1}}}}, "single context"),
    ({"contexts": [], "colour": "red"}, "field colour: Extra inputs"),
    ({"contexts": [{"name": "a", "params": {"s": 1.0}, "weight": 2}]}, "field contexts.0.weight"),
    ({"grid": {"ranges": {"s": {"lo": 3.0, "hi": 1.0, "num": 2}}}}, "field grid.ranges.s"),
    ({"grid": {"ranges": {"s": {"lo": 0.0, "hi": 1.0, "num": 0}}}}, "field grid.ranges.s.num"),
    ({"contexts": [{"name": "a", "params": {"s": float("nan")}},
                   {"name": "b", "params": {"s": 1.0}}]}, "field contexts.0.params.s: .*finite"),
    ({"contexts": [{"name": "a", "params": {"s": "fast"}},
                   {"name": "b", "params": {"s": 1.0}}]}, "field contexts.0.params.s"),
    ({"contexts": [{"name": "a", "params": {"s": 0.0}}, {"name": "a", "params": {"s": 1.0}}]},
     "duplicate context names \\['a'\\]"),
    ({"contexts": [{"name": "a", "params": {"s": 0.0}}, {"name": "b", "params": {"t": 1.0}}]},
     "contexts.b.params: every context must define the same parameters"),
    ({"contexts": [{"name": "a", "params": {"s": 0.0}}, {"name": "b", "params": {"s": 1.0}}],
      "embed": ["t"]}, "embed: unknown parameters \\['t'\\]"),
    ({"contexts": [{"name": "a", "params": {"s": 0.0}}, {"name": "b", "params": {"s": 9.0}}],
      "bounds": {"s": {"lo": 0.0, "hi": 4.0}}}, "bounds.s .*outside"),
    ({"grid": {"ranges": {"s": {"lo": 0.0, "hi": 1.0, "num": 100000}}}}, "grid.ranges.s.num"),
    ({"grid": {"ranges": {"s": {"lo": 0.0, "hi": 1.0, "num": 3}}, "fixed": {"s": 2.0}}},
     "field grid.fixed: \\['s'\\] are also grid ranges"),
    ({"grid": {"ranges": {k: {"lo": 0.0, "hi": 1.0, "num": 100} for k in "abc"}}},
     "field grid: 1000000 contexts exceed the limit"),
]


@pytest.mark.parametrize("cfg,match", BAD_CONFIGS)
def test_bad_configs_name_the_field(tmp_path, cfg, match):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match=match):
        ContextSpace.from_config(path)


def test_bad_files(tmp_path):
    path = tmp_path / "space.toml"
    path.write_text(TOML_SPACE.replace("hi = 3.0", "hi = inf"))
    with pytest.raises(ValueError, match="field grid.ranges.wind_speed.hi: .*finite"):
        ContextSpace.from_config(path)
    path.write_text("contexts = [")
    with pytest.raises(ValueError, match="not valid toml"):
        ContextSpace.from_config(path)
    other = tmp_path / "space.yaml"
    other.write_text("contexts: []")
    with pytest.raises(ValueError, match="suffix must be .json or .toml"):
        ContextSpace.from_config(other)
