"""The command line's choices as Enums (Typer shows and checks them), each built from the
library's own tuple of allowed values, so that the two cannot drift apart (a test compares
them), and the defaults shared by the CLI and the configurations they fill."""

from __future__ import annotations

from enum import Enum, StrEnum
from pathlib import Path

import typer

from cnmhe.world import BUILTIN_LABS, Lab, builtin_lab, default_lab, load_lab


class Loss(StrEnum):
    """Training loss (`cnmhe.learning.LOSS_KINDS`)."""

    closed_loop = "closed_loop"
    paper = "paper"
    blend = "blend"
    supervised = "supervised"
    force = "force"


class Features(StrEnum):
    """A weight network's inputs (`cnmhe.estimation.FEATURE_SETS`)."""

    heading_free = "heading_free"
    paper = "paper"


class Start(StrEnum):
    """Where a closed-loop weight network starts (`cnmhe.learning.STARTS`)."""

    fixed = "fixed"
    hand = "hand"


class Net(StrEnum):
    """Weight network: NeuroMHE's WeightNet, or one state-independent theta."""

    weightnet = "weightnet"
    fixed = "fixed"


class Executor(StrEnum):
    """Where independent jobs run (`cnmhe.runtime.EXECUTORS`)."""

    serial = "serial"
    local = "local"
    ray = "ray"


class Selector(StrEnum):
    """Algorithm 1's selector (`cnmhe.contextual.SELECTORS`)."""

    paper = "paper"
    fitted = "fitted"
    transfer = "transfer"


class AlphaMode(StrEnum):
    """The older spelling of --selector paper|fitted (`cnmhe.contextual.ALPHA_MODES`)."""

    paper = "paper"
    fitted = "fitted"


class TrajectoryChoice(StrEnum):
    """Reference paths (`cnmhe.trajectories.TRAJECTORIES`)."""

    hover = "hover"
    square = "square"
    figure8 = "figure8"
    line = "line"


class MethodChoice(StrEnum):
    """Flight methods (`cnmhe.experiments.METHODS`)."""

    base = "base"
    mhe = "mhe"
    neuromhe = "neuromhe"
    one = "one"
    k = "k"
    full = "full"
    random_k = "random-k"
    kmedian_k = "kmedian-k"


class Layout(StrEnum):
    """Rotor layout (`cnmhe.dynamics.LAYOUTS`)."""

    x = "x"
    plus = "plus"


class Vehicle(StrEnum):
    """Vehicle parameter sets (`cnmhe.dynamics.VEHICLES`)."""

    crazyflie21 = "crazyflie21"
    crazyflie21_rotorpy = "crazyflie21_rotorpy"


class PrecisionChoice(StrEnum):
    """Float type of the vehicle's side of a simulated flight (`cnmhe.sim.PRECISIONS`)."""

    float64 = "float64"
    float32 = "float32"


def precision_option():
    """The --precision option of the simulator's flight commands."""
    return typer.Option(PrecisionChoice.float64, "--precision",
                        help="float type of the simulated vehicle (plant, sensors, EKF, "
                             "control): float32 is the Crazyflie's own and faster in large "
                             "batches; the estimator runs in float64 either way")


class RecogniseFrom(StrEnum):
    """The force the bank's recogniser reads in a replay (`BankEstimator.recognise_from`)."""

    window = "window"
    estimate = "estimate"


# Each Enum and the library tuple it mirrors (tests/test_cli_options.py checks them).
MIRRORS: dict[type[Enum], str] = {
    Loss: "cnmhe.learning:LOSS_KINDS", Executor: "cnmhe.runtime:EXECUTORS",
    Selector: "cnmhe.contextual:SELECTORS", AlphaMode: "cnmhe.contextual:ALPHA_MODES",
    TrajectoryChoice: "cnmhe.trajectories:TRAJECTORIES",
    MethodChoice: "cnmhe.experiments:METHODS",
    Layout: "cnmhe.dynamics:LAYOUTS", Vehicle: "cnmhe.dynamics:VEHICLES",
    RecogniseFrom: "cnmhe.contextual._switching:SOURCES",
    PrecisionChoice: "cnmhe.sim:PRECISIONS",
}


def lab_option():
    """The --lab option of the simulator's commands (None: the paper's lab)."""
    return typer.Option(None, "--lab", help="lab file (TOML, see docs/labs.md), or a shipped "
                                            f"lab's name ({', '.join(BUILTIN_LABS)}); default "
                                            "the paper's lab (`cnmhe envs --write-lab FILE` "
                                            "writes it)")


def read_lab(path: Path | None) -> Lab:
    """The lab of --lab FILE (or a shipped lab's name), the paper's lab without one; a bad file
    raises LabError (a ValueError naming the file, the key, the value and the fix), before any
    work."""
    if path is None:
        return default_lab()
    if str(path) in BUILTIN_LABS and not Path(path).exists():
        return builtin_lab(str(path))
    return load_lab(path)
