"""The Typer application, its console and the helpers every command uses."""

from __future__ import annotations

from typing import NoReturn

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from cnmhe.runtime import configure

# The command line sets JAX up as its first act, before any command module imports the numerical
# packages (every cli module imports this one first): float64, CPU devices, compile cache.
configure()

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Contextual NeuroMHE: wind estimation and control for quadrotors.")
console = Console()
err_console = Console(stderr=True)  # errors, warnings and progress: stdout keeps the results


def _fail(msg: str) -> NoReturn:
    # soft_wrap: a path in the message stays on one line (copyable); escape: "[...]" is text
    err_console.print(f"[bold red]error:[/] {escape(msg)}", soft_wrap=True)
    raise typer.Exit(2)


def _warn(msg: str) -> None:
    err_console.print(f"[yellow]warning:[/] {escape(msg)}", soft_wrap=True)


def _progress() -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), TimeRemainingColumn(), console=err_console)
