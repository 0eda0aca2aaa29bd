"""Test set-up: jaxtyping's runtime shape checks, cnmhe's JAX set-up (`cnmhe.configure()`:
float64, CPU devices, compile cache) and a fixed hypothesis profile.

The import hook must be installed before the first import of cnmhe, so it comes first. It checks
every annotated function of the packages in JAXTYPED with beartype, shapes included (jaxtyping
binds the axis names of one call, so `Float[Array, "horizon 12"]` in two arguments must agree).
Inside `jit` the check runs once, while tracing, and costs nothing afterwards.
"""

import os

from hypothesis import settings
from jaxtyping import install_import_hook

# Packages whose annotations hold at run time. Not yet the others: their boundary functions take
# user values (a bare int where `float` is written, an unknown string for a `Literal`) on purpose
# and raise a ValueError that names the field, which beartype would pre-empt with a TypeCheckError;
# dynamics annotates one quaternion where its functions broadcast over batches; learning and
# contextual use Protocols that are not @runtime_checkable.
# CNMHE_TEST_JAXTYPED="cnmhe.estimation,cnmhe.sim" tries others; an empty value turns checks off.
JAXTYPED = [p for p in os.environ.get("CNMHE_TEST_JAXTYPED", "cnmhe.estimation").split(",") if p]
if JAXTYPED:
    install_import_hook(JAXTYPED, "beartype.beartype")

import cnmhe  # noqa: E402

cnmhe.configure()

os.environ.setdefault("MPLBACKEND", "Agg")
settings.register_profile("ci", max_examples=40, deadline=None)
settings.load_profile("ci")

# The longest files first (measured, cold, in one process: the README's chains 9, 8 and 5 min,
# then 3 min down to 30 s): `make test` deals whole files to two workers in this order, and a
# long file dealt last would run alone at the end. The tiny reproduction goes last: by then the
# README's commands have compiled the loops it shares with them.
LONGEST_FIRST = ["test_readme_commands.py", "test_readme_train.py", "test_readme_select.py",
                 "test_closed_loop_grad.py", "test_log_training.py", "test_closed_loop.py",
                 "test_train_init.py", "test_replay_batch.py", "test_mhe_vjp.py",
                 "test_packet_loss_bank.py", "test_link_latency.py", "test_checkpoints.py",
                 "test_plant.py", "test_hw_cli.py", "test_camera_path.py"]
LAST = ["test_reproduce_tiny.py"]


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    rank |= {name: len(LONGEST_FIRST) + 1 + i for i, name in enumerate(LAST)}
    middle = len(LONGEST_FIRST)
    items.sort(key=lambda item: rank.get(item.path.name, middle))  # stable: files keep order
