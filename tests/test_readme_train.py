"""The README's train chain (TRAIN_CHAIN of tests/test_readme_commands.py), run as a user types
it, in README order, in its own scratch folder: its own file, so that a worker runs it beside
the other chains."""

import pytest

from test_readme_commands import CHAINS, check_runs, scratch  # noqa: F401 (the fixture)


@pytest.mark.slow
@pytest.mark.parametrize("line", CHAINS["train"], ids=lambda c: c[:60])
def test_readme_command_runs(line, scratch):  # noqa: F811
    check_runs(line, scratch)
