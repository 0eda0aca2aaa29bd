"""Labs described in a file: the shipped paper lab equals the definitions it replaced, it
round-trips through TOML, malformed files are refused by key and value (and the command line
writes nothing), and a modified lab flies with its own wind."""

import json
import pickle
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest
from typer.testing import CliRunner

from cnmhe.cli import app
from cnmhe.world import (
    CONTEXT_NAMES,
    CONTEXTS,
    ENVIRONMENTS,
    Lab,
    LabError,
    SensingSettings,
    builtin_lab,
    default_lab,
    derive_quadrant_contexts,
    lab_as_toml,
    lab_from_toml,
    load_lab,
    mean_wind,
    training_field,
    write_lab,
)

runner = CliRunner()
# the malformed cases edit the first releases' lab (its numbers are the ones spelled below)
PAPER_TEXT = lab_as_toml(builtin_lab("paper_direct"))
LEAVES = ("position_w", "direction_w", "diameter", "outlet_speed", "turbulence_intensity",
          "core_diameters", "decay_B", "spread_S", "shear_gain")

# The definitions the paper lab replaced, recorded from src/cnmhe/world/_environments.py and
# _contexts.py before they were read from the file: fan leaves (strong fan first), per field.
JET = {"core_diameters": 5.5, "decay_B": 5.9, "spread_S": 0.094, "shear_gain": 1.0}
STRONG = {"diameter": 0.3, "outlet_speed": 4.0, "turbulence_intensity": 0.15, **JET}
WEAK = {"diameter": 0.2, "outlet_speed": 2.0, "turbulence_intensity": 0.1, **JET}
S45 = 0.7071067811865476
TODAY_ENVS = {
    1: ([(-0.1, 0.375, 0.65), (0.375, 1.6, 0.6)], [(1.0, 0.0, 0.0), (0.0, -1.0, 0.0)],
        (8, 8, 0, 1)),
    2: ([(1.125, -0.1, 0.65), (1.6, 1.125, 0.6)], [(0.0, 1.0, 0.0), (-1.0, 0.0, 0.0)],
        (0, 4, 4, 5)),
    3: ([(0.0, 1.5, 0.9500000000000001), (1.5, 0.0, 0.15)],
        [(0.5, -0.5, -S45), (-0.5, 0.5, S45)], (0, 9, 0, 12)),
}
HEAD = (-0.9135454576426011, -0.4067366430758003, 0.0)  # after Fan's normalisation
TODAY_CONTEXT_FANS = {  # direction -> (outlet centre, unit direction) of its training fan
    "left_crosswind": ((0.75, 1.55, 0.5), (0.0, -1.0, 0.0)),
    "right_crosswind": ((0.75, -0.050000000000000044, 0.5), (0.0, 1.0, 0.0)),
    "headwind": ((1.4808363661140809, 1.0753893144606401, 0.5), HEAD),
    "tailwind": ((0.01916363388591924, 0.4246106855393598, 0.5), tuple(-x for x in HEAD)),
    "updraft": ((0.75, 0.75, 0.1), (0.0, 0.0, 1.0)),
    "downdraft": ((0.75, 0.75, 1.3), (0.0, 0.0, -1.0)),
}
CALM = {"position_w": [(0.0, 0.0, 0.0)], "direction_w": [(1.0, 0.0, 0.0)], "diameter": 1.0,
        "outlet_speed": 0.0, "turbulence_intensity": 0.0, **JET}


def _leaves(field) -> dict:
    return {k: np.asarray(getattr(field.fans, k)) for k in LEAVES}


def _same_fields(a, b) -> None:
    assert float(a.turbulence_time_constant) == float(b.turbulence_time_constant)
    for k, v in _leaves(a).items():
        np.testing.assert_array_equal(v, _leaves(b)[k], err_msg=k)


def test_the_direct_lab_equals_the_definitions_it_replaced():
    """The first releases' lab, shipped as "paper_direct", is the world the Python tables
    defined before labs were files (the paper lab itself is now the calibrated one)."""
    lab = builtin_lab("paper_direct")
    assert lab.name == "paper_direct" and lab.source == "builtin:paper_direct"
    assert default_lab().name == "paper" and default_lab().source == "builtin"
    assert [e.name for e in lab.environments] == ["env1", "env2", "env3"]
    for n, (positions, directions, quadrants) in TODAY_ENVS.items():
        e = lab.environment(n)
        assert e.bounds_lo == (0.0, 0.0, 0.0) and e.bounds_hi == (1.5, 1.5, 1.0)
        got = _leaves(e.field)
        np.testing.assert_array_equal(got["position_w"], positions)
        np.testing.assert_array_equal(got["direction_w"], directions)
        for k in LEAVES[2:]:
            np.testing.assert_array_equal(got[k], [STRONG[k], WEAK[k]], err_msg=k)
        assert float(e.field.turbulence_time_constant) == 0.1
        # quadrant labels: derived on load, equal to the ones that used to be frozen
        assert e.quadrant_contexts == quadrants
        assert derive_quadrant_contexts(e.field, e.bounds_lo, e.bounds_hi) == quadrants
    assert lab.training_line.start == (0.0, 0.75, 0.5)
    assert lab.training_line.end == (1.5, 0.75, 0.5)
    assert lab.training_bounds == ((-0.5, -0.5, 0.0), (2.0, 2.0, 1.5))
    assert [c.name for c in lab.contexts] == list(CONTEXT_NAMES)
    for c in lab.contexts:
        got = _leaves(lab.training_field(c))
        if c.name == "no_wind":
            want = CALM
            assert c.speed == 0.0 and c.wind_dir_w == (0.0, 0.0, 0.0)
        else:
            position, direction = TODAY_CONTEXT_FANS[c.direction]
            want = {"position_w": [position], "direction_w": [direction],
                    **(WEAK if c.level == "low" else STRONG)}
            assert c.speed == (2.0 if c.level == "low" else 4.0), c.name
        for k in LEAVES:
            np.testing.assert_array_equal(got[k], np.reshape(want[k], got[k].shape),
                                          err_msg=f"{c.name}.{k}")
    # the module tables are the (default) paper lab's, whose training fans stand where the
    # direct lab's do
    assert CONTEXTS == default_lab().contexts and ENVIRONMENTS == default_lab().environments
    assert [c.fan.position_w for c in CONTEXTS[1:]] == [c.fan.position_w for c in lab.contexts[1:]]
    _same_fields(training_field("headwind_high"), default_lab().training_field("headwind_high"))
    p = lab.paths
    assert (p.height, p.climb_speed, p.hover_margin, p.square_margin, p.square_speed,
            p.figure8_margin, p.figure8_speed) == (0.5, 0.25, 0.2, 0.2, 0.3, 0.15, 0.3)
    assert lab.sensing == SensingSettings(path="direct", camera_rate_hz=100.0,
                                          camera_latency_s=0.01, camera_pos_std_m=0.002,
                                          link_loss=0.0)


def test_the_shipped_lab_round_trips(tmp_path):
    lab = default_lab()
    f = write_lab(lab, tmp_path / "paper.toml")
    again = load_lab(f)
    assert again == lab and again.source == str(f)
    for a, b in zip(lab.environments, again.environments, strict=True):
        _same_fields(a.field, b.field)
        assert a.quadrant_contexts == b.quadrant_contexts
    for a, b in zip(lab.contexts, again.contexts, strict=True):
        _same_fields(lab.training_field(a), again.training_field(b))
        assert a.speed == b.speed
    assert lab_as_toml(again) == f.read_text()  # writing is stable
    assert not list(tmp_path.glob("*.tmp"))  # the atomic writer left no temporary file
    assert pickle.loads(pickle.dumps(lab)) == lab  # jobs carry labs to worker processes


@pytest.mark.slow
def test_importing_builds_the_lab_without_a_jax_array():
    code = ("import cnmhe.world as w, cnmhe.experiments, cnmhe.logs, jax._src.xla_bridge as xb; "
            "w.default_lab(); assert not xb._backends, xb._backends; print('ok')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr[-2000:]


def _edit(text: str, old: str, new: str, count: int = 1) -> str:
    assert text.count(old) >= count, old
    return text.replace(old, new, count)


BAD = {
    "typo": (lambda t: _edit(t, "outlet_speed = 4.0", "outlet_sped = 4.0"),
             "fan_models.strong.outlet_sped = 4.0: is not a key of this table; did you mean "
             "'outlet_speed'?"),
    "zero direction": (lambda t: _edit(t, "position = [1.125, -0.1, 0.65], direction = "
                                          "[0.0, 1.0, 0.0]",
                                       "position = [1.125, -0.1, 0.65], direction = "
                                       "[0.0, 0.0, 0.0]"),
                       "environments[1].fans[0].direction = [0.0, 0.0, 0.0]: has zero length; "
                       "give the direction the air moves along"),
    "speed out of range": (lambda t: _edit(t, "outlet_speed = 4.0", "outlet_speed = 40.0"),
                           "fan_models.strong.outlet_speed = 40.0: is out of range (m/s); give "
                           "a value in [0, 15]"),
    "diameter not a number": (lambda t: _edit(t, "diameter = 0.2", 'diameter = "big"'),
                              "fan_models.weak.diameter = 'big': must be a number (m)"),
    "turbulence not finite": (lambda t: _edit(t, "turbulence_intensity = 0.1\n",
                                              "turbulence_intensity = nan\n"),
                              "fan_models.weak.turbulence_intensity = nan: must be a finite "
                              "number"),
    "unknown fan model": (lambda t: _edit(t, '{ model = "weak", position = [0.375',
                                          '{ model = "wek", position = [0.375'),
                          "environments[0].fans[1].model = 'wek': is not a fan model of this "
                          "lab (['strong', 'weak']); did you mean 'weak'?"),
    "bounds upside down": (lambda t: _edit(t, "hi = [1.5, 1.5, 1.0]", "hi = [1.5, -1.5, 1.0]"),
                           "environments[0].hi = [1.5, -1.5, 1.0]: is not above lo = "
                           "[0.0, 0.0, 0.0] in y"),
    "unknown context": (lambda t: _edit(t, 'name = "updraft_low"', 'name = "updraft_mid"'),
                        "training.contexts[9].name = 'updraft_mid': is not a context name "
                        "(the 13 names are fixed"),
    "context twice": (lambda t: _edit(t, 'name = "left_crosswind_low"', 'name = "no_wind"'),
                      "training.contexts[1].name = 'no_wind': is defined twice; define each of "
                      "the 13 contexts exactly once"),
    "context missing": (lambda t: t[:t.index('[[training.contexts]]\nname = "downdraft_high"')]
                        + t[t.index("[paths]"):],
                        "training.contexts lacks ['downdraft_high']; a lab defines each of the "
                        "13 contexts"),
    "path does not fit": (lambda t: _edit(t, "height = 0.5", "height = 1.2"),
                          "paths.height = 1.2: does not fit environments[0] (its lo..hi is 1 m "
                          "high); fly lower than 1 m"),
    "key missing": (lambda t: _edit(t, 'name = "env2"\ndescription', 'nam = "env2"\n'
                                                                      'description'),
                    "environments[1].nam = 'env2': is not a key of this table; did you mean "
                    "'name'?"),
    "sensing path": (lambda t: _edit(t, 'path = "direct"', 'path = "lidar"'),
                     "sensing.path = 'lidar': is not one of ['direct', 'camera']"),
    "not TOML": (lambda t: _edit(t, "[paths]", "[paths"),
                 "not valid TOML: "),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_malformed_labs_are_refused_by_key_and_value(tmp_path, case):
    make, message = BAD[case]
    f = tmp_path / "bad.toml"
    f.write_text(make(PAPER_TEXT))
    with pytest.raises(LabError) as info:
        load_lab(f)
    text = str(info.value)
    assert text.startswith(f"lab file {f}: "), text
    assert message in text, text
    assert isinstance(info.value, ValueError)


def test_a_missing_key_and_a_syntax_error_say_where():
    text = _edit(PAPER_TEXT, "turbulence_time_constant = 0.1\n", "")  # optional: default
    assert lab_from_toml(text) == builtin_lab("paper_direct")
    no_hi = PAPER_TEXT.replace("hi = [2.0, 2.0, 1.5]\n", "")
    with pytest.raises(LabError, match=r"training\.hi is missing; add it"):
        lab_from_toml(no_hi, "x.toml")
    with pytest.raises(LabError, match=r"x\.toml: not valid TOML: .*line \d+, column \d+"):
        lab_from_toml(_edit(PAPER_TEXT, "[paths]", "[paths"), "x.toml")


def test_lab_objects_check_their_own_values():
    lab = default_lab()
    with pytest.raises(LabError, match=r"sensing\.path = 'lidar'"):
        SensingSettings(path="lidar")  # type: ignore[arg-type]
    with pytest.raises(LabError, match=r"sensing\.link_loss = 1\.0: is out of range"):
        SensingSettings(link_loss=1.0)
    with pytest.raises(ValueError, match=r"allowed: \[1, 2, 3\]"):
        lab.environment(4)
    with pytest.raises(ValueError, match="unknown context 'gale'"):
        lab.training_field("gale")
    with pytest.raises(ValueError, match="has no fan model 'medium'"):
        lab.fan_model("medium")


def _moved_lab_text() -> str:
    """The paper lab with env1's strong fan moved 0.2 m along y and re-speeded to 5 m/s."""
    t = _edit(lab_as_toml(default_lab()), 'name = "paper"', 'name = "moved"')
    t = _edit(t, "[fan_models.weak]", "[fan_models.strong5]\ndiameter = 0.3\n"
                                      "outlet_speed = 5.0\nturbulence_intensity = 0.15\n\n"
                                      "[fan_models.weak]")
    return _edit(t, '{ model = "strong", position = [-0.1, 0.375, 0.65]',
                 '{ model = "strong5", position = [-0.1, 0.575, 0.65]')


def test_a_modified_lab_has_its_own_wind(tmp_path):
    lab = lab_from_toml(_moved_lab_text(), "moved.toml")
    assert isinstance(lab, Lab) and lab != default_lab()
    p = jnp.array([0.4, 0.575, 0.5])
    w_moved = np.asarray(mean_wind(lab.environment(1).field, p))
    w_paper = np.asarray(mean_wind(default_lab().environment(1).field, p))
    assert np.linalg.norm(w_moved - w_paper) > 0.5
    assert lab.environment(2) == default_lab().environment(2)
    r = runner.invoke(app, ["envs", "--lab", str(tmp_path / "nowhere.toml")])
    assert r.exit_code == 2 and "cannot be read" in r.stderr
    f = tmp_path / "moved.toml"
    f.write_text(_moved_lab_text())
    r = runner.invoke(app, ["envs", "--lab", str(f)])
    assert r.exit_code == 0 and "moved" in r.output, r.output
    r = runner.invoke(app, ["contexts", "--lab", str(f)])
    assert r.exit_code == 0 and "downdraft_high" in r.output


def test_envs_writes_the_shipped_lab_to_start_from(tmp_path):
    f = tmp_path / "mine.toml"
    r = runner.invoke(app, ["envs", "--write-lab", str(f)])
    assert r.exit_code == 0, r.output
    assert load_lab(f) == default_lab()
    r = runner.invoke(app, ["envs", "--write-lab", str(f)])
    assert r.exit_code == 2 and "--force" in r.stderr
    r = runner.invoke(app, ["envs", "--write-lab", str(f), "--force"])
    assert r.exit_code == 0


@pytest.mark.parametrize("command", [
    ["fly", "--env", "1", "--trajectory", "hover"],
    ["reproduce", "--quick", "--executor", "serial"],
    ["envs", "--write-lab", "{out}"],
    ["contexts"],
])
def test_a_bad_lab_file_stops_a_command_before_it_writes(tmp_path, command):
    bad = tmp_path / "bad.toml"
    bad.write_text(BAD["zero direction"][0](PAPER_TEXT))
    out = tmp_path / "X"
    args = [a.replace("{out}", str(out)) for a in command] + ["--lab", str(bad)]
    if command[0] in ("fly", "reproduce"):
        args += ["--out", str(out)]
    r = runner.invoke(app, args)
    assert r.exit_code == 2, r.output
    words = " ".join(r.stderr.split())
    assert "environments[1].fans[0].direction = [0.0, 0.0, 0.0]" in words, words
    assert not out.exists()


@pytest.mark.slow
def test_a_modified_lab_flies(tmp_path):
    f = tmp_path / "moved.toml"
    f.write_text(_moved_lab_text())
    out = tmp_path / "fly"
    r = runner.invoke(app, ["fly", "--env", "1", "--trajectory", "hover", "--corner", "0",
                            "--lab", str(f), "--out", str(out)])
    assert r.exit_code == 0, r.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["lab"] == "moved" and m["lab_source"] == str(f)
    assert m["crashed"] is False and 0 < m["rmse_ape"] < 0.2


def test_jobs_carry_the_lab_to_worker_processes(tmp_path, monkeypatch):
    from cnmhe.experiments import SimSource, _simsource
    from cnmhe.learning import TrainConfig

    lab = lab_from_toml(_moved_lab_text(), "moved.toml")
    sent = []

    def run_jobs(fn, jobs, **kw):  # what the executor would pickle to the workers
        sent.extend(pickle.loads(pickle.dumps(list(jobs))))
        if fn is _simsource.eval_job:
            return [{"names": ["no_wind"], "arrays": {"rmse_ape": [[0.1, 0.2]]}, "winds": [],
                     "labels": [], "true_winds": []}]
        return []

    monkeypatch.setattr(_simsource, "run_jobs", run_jobs)
    source = SimSource(["no_wind", "tailwind_high"], train=TrainConfig(), seeds=1,
                       executor="local", lab=lab)
    source.train(tmp_path, ["no_wind"])
    source.evaluate(tmp_path, ["no_wind"])
    assert len(sent) == 2 and all(job["lab"] == lab for job in sent)
