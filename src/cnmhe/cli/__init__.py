"""The `cnmhe` command: fly, list contexts and environments, train, select, table, reproduce,
recognition and replay. Each module registers its commands on the shared Typer app."""

from cnmhe.cli import _hw, _logs, _models, _sim  # noqa: F401  (they register the commands)
from cnmhe.cli._app import app


def main():  # pragma: no cover
    app()


__all__ = ["app", "main"]
