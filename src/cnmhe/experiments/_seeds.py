"""Every seed of the simulated experiments, in one place, so that no two uses can overlap.

A flight's seed drives its sensor noise, turbulence and packet loss (`cnmhe.sim.sim_key`).
- training flights: sample s of context c flies seed TRAIN_SEED_BASE + 100 c + s (s < 100);
- validation flights (the rows of V, the recogniser's prototypes): VAL_SEED_BASE + 100 c + k;
- held-out flights of the recognition study and of the closed-loop study (the 13-context
  table): EVAL_SEED_BASE + 100 c + s;
- early-stop flights of closed-loop training (the held-out loss it stops on): STOP_SEED_BASE
  + 100 c + k;
- the lab's calibration flights (Base only, scripts/calibrate_lab.py): 20000 + k;
- test flights of the evaluation grid (Table I): seeds 0..N-1, on other scenarios than any of
  the above (the three environments' paths, not the training line);
- a network's initial weights: `TrainConfig.init_seed`; the random bank: `build_bank`'s
  `random_seed`.
With 13 contexts the ranges are [0, 1300), [5000, 6300), [10000, 11300) and [15000, 16300).
"""

from __future__ import annotations

TRAIN_SEED_BASE = 0
VAL_SEED_BASE = 5_000
EVAL_SEED_BASE = 10_000
STOP_SEED_BASE = 15_000
CALIBRATION_SEED_BASE = 20_000  # the lab's calibration flights (Base only)
PER_CONTEXT = 100  # seeds reserved per context in each range


def flight_seed(base: int, context_index: int, k: int) -> int:
    """base + 100 c + k: flight k of context c in the range that starts at `base`."""
    if not 0 <= k < PER_CONTEXT:
        raise ValueError(f"flight {k} of a context: at most {PER_CONTEXT} flights per context")
    return base + PER_CONTEXT * context_index + k


def train_seed(context_index: int, sample: int) -> int:
    """The seed of training sample `sample` of context `context_index`."""
    return flight_seed(TRAIN_SEED_BASE, context_index, sample)


def val_seed(context_index: int, k: int) -> int:
    """The seed of validation flight `k` of context `context_index` (V, prototypes)."""
    return flight_seed(VAL_SEED_BASE, context_index, k)


def eval_seed(context_index: int, k: int) -> int:
    """The seed of held-out flight `k` of context `context_index` (recognition study)."""
    return flight_seed(EVAL_SEED_BASE, context_index, k)


def calibration_seed(k: int) -> int:
    """The seed of calibration flight set `k` (scripts/calibrate_lab.py): 20000 + k."""
    if not 0 <= k < PER_CONTEXT:
        raise ValueError(f"calibration seed {k}: use 0..{PER_CONTEXT - 1}")
    return CALIBRATION_SEED_BASE + k


def stop_seed(context_index: int, k: int) -> int:
    """The seed of early-stop flight `k` of context `context_index` (closed-loop training)."""
    return flight_seed(STOP_SEED_BASE, context_index, k)
