"""The contextual bank (`--method k`) flown at packet loss 0, 0.3, 0.5 and 0.7 and two latencies:
no crash, no NaN, the losses the link was asked for, and one compile for all eight flights.

The bank is untrained (cheap to build); the RMSE it gives is no claim about a trained bank, but
the code path is the whole of `cnmhe fly --method k`: bank folder, recognition, switching, MHE.
"""

import numpy as np
import pytest

from cnmhe.experiments._link_sweep import LOSSES, fly_link_sweep, sweep_markdown, untrained_bank
from cnmhe.experiments._resolve import resolve_method
from cnmhe.sim import environment_scenario
from cnmhe.world import environment

# eight closed-loop flights of the whole `fly --method k` path: an end-to-end run
pytestmark = pytest.mark.slow

N_FRAMES = 300  # 6 s of the figure-8 in environment 3: two chunks of `simulate`


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    root = untrained_bank(tmp_path_factory.mktemp("bank"))
    method = resolve_method("k", bank=root, env=environment(3))
    sc = environment_scenario(3, "figure8", n_frames=N_FRAMES)
    return fly_link_sweep(method, sc, losses=LOSSES, latencies_s=(0.02, 0.2), seed=1)


def test_every_loss_and_latency_flies_without_crash_or_nan(sweep):
    assert [(r["latency_s"], r["loss_prob"]) for r in sweep] == \
        [(lat, p) for lat in (0.02, 0.2) for p in (0.0, 0.3, 0.5, 0.7)]
    for r in sweep:
        assert r["all_finite"], r
        assert not r["crashed"] and np.isfinite(r["rmse_ape"]) and r["rmse_ape"] > 0, r
        # the link lost what it was asked to (300 draws: binomial std <= 0.029)
        assert r["downlink_loss"] == pytest.approx(r["loss_prob"], abs=0.1), r
        assert r["uplink_loss"] == pytest.approx(r["loss_prob"], abs=0.1), r
    # 0.2 s each way is beyond the 0.1 s design latency: flagged
    assert [r["latency_beyond_design"] for r in sweep] == [False] * 4 + [True] * 4


def test_one_compile_serves_every_loss_and_latency(sweep):
    assert [r["new_programs"] for r in sweep[1:]] == [0] * 7
    # init and chunk (not a second chunk program), unless an earlier test compiled them
    assert sweep[0]["new_programs"] <= 2


def test_the_sweep_table_shows_every_flight(sweep):
    text = sweep_markdown(sweep, "k, untrained bank")
    assert text.count("\n| 0.") == 8 and "NO" not in text and "(beyond design)" in text
