"""Every command of the README, run as a user types it, in README order, in one scratch folder.

Each command is its own process, as in a shell (`cnmhe` is the installed command). The commands
of one test run share a fresh compilation cache, as a user's second command reuses the loops the
first compiled; nothing from an earlier run is read.

Each README line is run with its own words plus a few options appended that make it small (one
training episode of one flight, two or three contexts, one seed); an option given twice takes
its last value, so the README's words are all exercised. A README command without an entry
here fails `test_every_readme_command_is_covered`, so a new command cannot go untested.

The commands fall into three chains that share no files (CHAINS), each in README order in its
own scratch folder: this file runs the first, tests/test_readme_train.py and
tests/test_readme_select.py the others, so that `make test`'s two workers can run them side by
side (the cores are the limit; the shared cache keeps what either compiled).
"""

import glob
import os
import re
import shlex
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
TRAIN = ["--episodes", "1", "--samples", "1", "--windows", "2"]
SMALL_BANK = [*TRAIN, "--seeds", "1", "--executor", "serial"]

# README line (as written, comment dropped) -> options appended to make it small
SMALL = {
    "cnmhe contexts": [],
    "cnmhe envs": [],
    "cnmhe fly --env 3 --trajectory figure8 --method base --seed 0 --out runs/f8": [],
    "cnmhe fly --trajectory line --context headwind_high": [],
    "cnmhe evaluate --method base --seeds 5": ["--seeds", "1", "--envs", "3"],
    "cnmhe envs --lab paper_direct": [],
    "cnmhe envs --write-lab runs/my_lab.toml": [],
    "cnmhe fly --env 1 --trajectory square --lab runs/my_lab.toml --out runs/my_lab_fly": [],
    "python scripts/calibrate_lab.py --out runs/calibration": ["--quick", "--seeds", "1"],
    "cnmhe train --context headwind_high --out runs/bank": TRAIN,
    "cnmhe train --context all --episodes 8 --out runs/bank": TRAIN,
    "cnmhe select --budget 3 --out runs/bank3":
        ["--budget", "2", "--contexts", "no_wind,headwind_high,tailwind_high", *SMALL_BANK],
    "cnmhe select --budget 3 --full --out runs/bank13":
        ["--budget", "2", "--contexts", "no_wind,headwind_high", *SMALL_BANK],
    "cnmhe table runs/bank13": [],
    "cnmhe recognition runs/bank13": ["--seeds", "1"],
    "cnmhe fly --env 1 --trajectory square --method k --bank runs/bank13": [],
    "cnmhe fly --env 1 --trajectory square --method neuromhe "
    "--model runs/bank/models/headwind_high.cnmhe": [],
    "cnmhe reproduce --out runs/reproduce":
        ["--quick", "--contexts", "no_wind,headwind_high", "--envs", "3", "--trajectories",
         "square", "--budget", "2", "--seeds", "2", "--executor", "serial", *TRAIN],
    "cnmhe replay --example --out runs/replay": [],
    "python benchmarks/bench_flight.py --json runs/bench_flight.json":
        ["--batch", "4", "--batch-frames", "20", "--repeats", "1"],
    "python benchmarks/bench_mhe.py --json runs/bench_mhe.json": ["--quick", "--repeats", "3"],
    "python benchmarks/bench_replay.py --json runs/bench_replay.json":
        ["--batch", "2", "--batches", "2", "--seconds", "2", "--repeats", "1"],
    "cnmhe replay --example --out runs/replay-example": [],
    "mkdir -p runs/logs && cp src/cnmhe/data/example_logs/line_*.parquet runs/logs/": [],
    "cnmhe tune --logs runs/logs --out runs/tune": ["--contexts", "updraft_high", "--sweeps", "1"],
    "cnmhe train --logs runs/logs --context updraft_high --out runs/logbank": ["--episodes", "1"],
    "cnmhe select --logs runs/logs --budget 2 --out runs/logbank": ["--episodes", "1"],
    "cnmhe replay runs/logs/*.parquet --bank runs/logbank --out runs/replay-bank": [],
    "cnmhe hw check --uri sim://": [],
    "cnmhe hw fly --uri sim:// --trajectory hover --method base --out runs/hw-sim": [],
    "cnmhe hw fly --uri sim:// --trajectory hover --method base --setpoint attitude "
    "--latency 0.06 --packet-loss 0.2 --out runs/hw-sim-radio": [],
}


def readme_commands() -> list[str]:
    """The commands of the README's bash blocks, in order, continuation lines joined."""
    blocks = re.findall(r"```bash\n(.*?)```", README.read_text(), flags=re.S)
    text = "\n".join(blocks).replace("\\\n", " ")
    out = []
    for line in text.splitlines():
        line = line.split("  #")[0].strip()
        if not line or line.startswith(("make ", "#")):
            continue
        line = re.sub(r"^\.venv/bin/", "", line)
        out.append(re.sub(r"\s+", " ", line))
    return out


# run, as typed, by the first run of tests/test_reproduce_tiny.py (whose checks need it)
REPRODUCE = "cnmhe reproduce --out runs/reproduce"


# run, as typed, by the first run of tests/test_reproduce_tiny.py (whose checks need it)
REPRODUCE = "cnmhe reproduce --out runs/reproduce"

# The chains other than "basics" (commands that read what an earlier one wrote stay together);
# every other command but REPRODUCE is in "basics".
TRAIN_CHAIN = [
    "cnmhe train --context headwind_high --out runs/bank",
    "cnmhe train --context all --episodes 8 --out runs/bank",
    "cnmhe fly --env 1 --trajectory square --method neuromhe "
    "--model runs/bank/models/headwind_high.cnmhe",
]
SELECT_CHAIN = [
    "cnmhe select --budget 3 --out runs/bank3",
    "cnmhe select --budget 3 --full --out runs/bank13",
    "cnmhe table runs/bank13",
    "cnmhe recognition runs/bank13",
    "cnmhe fly --env 1 --trajectory square --method k --bank runs/bank13",
]
CHAINS = {"train": TRAIN_CHAIN, "select": SELECT_CHAIN,
          "basics": [c for c in SMALL if c not in {REPRODUCE, *TRAIN_CHAIN, *SELECT_CHAIN}]}


def test_every_readme_command_is_covered():
    assert readme_commands() == [c for c in SMALL if c in readme_commands()]
    assert set(readme_commands()) == set(SMALL)
    # every command in exactly one chain (or the reproduction's test), each chain in README order
    chained = [c for chain in CHAINS.values() for c in chain]
    assert sorted([*chained, REPRODUCE]) == sorted(SMALL)
    for chain in CHAINS.values():
        assert chain == [c for c in SMALL if c in chain]


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    """A folder that looks like the checkout (src/, benchmarks/ and scripts/ beside runs/)."""
    root = tmp_path_factory.mktemp("user")
    (root / "src").symlink_to(ROOT / "src")
    (root / "benchmarks").symlink_to(ROOT / "benchmarks")
    (root / "scripts").symlink_to(ROOT / "scripts")
    return root


def user_env(cwd: Path) -> dict[str, str]:
    """The environment of a user's shell in `cwd`, with a compilation cache of this test run
    only: CNMHE_TEST_COMMAND_CACHE (set by `make test` for all its workers) or one in `cwd`."""
    cache = os.environ.get("CNMHE_TEST_COMMAND_CACHE") or str(cwd / ".jax-cache")
    return {**os.environ, "CNMHE_JAX_CACHE": cache}


def installed(command: str) -> str:
    """The path of an installed console script (`cnmhe`) beside this Python."""
    return str(Path(sys.executable).with_name(command))


def run_as_typed(line: str, extra: list[str], cwd: Path):
    if line.startswith("mkdir"):
        (cwd / "runs" / "logs").mkdir(parents=True, exist_ok=True)
        for f in glob.glob(str(cwd / "src/cnmhe/data/example_logs/line_*.parquet")):
            shutil.copy(f, cwd / "runs" / "logs")
        return 0, ""
    words = shlex.split(line)
    expanded = []
    for w in words:  # the shell's glob
        hits = sorted(glob.glob(str(cwd / w))) if "*" in w else []
        expanded += [str(Path(h).relative_to(cwd)) for h in hits] or [w]
    program = sys.executable if words[0] == "python" else installed(words[0])
    for _ in range(2):
        r = subprocess.run([program, *expanded[1:], *extra], cwd=cwd, env=user_env(cwd),
                           capture_output=True, text=True)
        if r.returncode >= 0:
            break
        # killed by a signal inside XLA (seen rarely), not a failure of the command: once more
        warnings.warn(f"`{line}` died by signal {-r.returncode}; running it once more",
                      stacklevel=1)
    return r.returncode, r.stdout + r.stderr


def check_runs(line: str, cwd: Path):
    code, output = run_as_typed(line, SMALL[line], cwd)
    assert code == 0, f"`{line}` exited {code}:\n{output[-3000:]}"
    assert "Traceback" not in output


@pytest.mark.slow
@pytest.mark.parametrize("line", CHAINS["basics"], ids=lambda c: c[:60])
def test_readme_command_runs(line, scratch):
    check_runs(line, scratch)
