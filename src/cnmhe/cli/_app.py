"""The Typer application, its console and the helpers every command uses."""

from __future__ import annotations

import typer
from rich.console import Console
from rich.markup import escape

from cnmhe.runtime import configure

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Contextual NeuroMHE: wind estimation and control for quadrotors.")
console = Console()
err_console = Console(stderr=True)  # errors, warnings and progress: stdout keeps the results


@app.callback()
def _set_up() -> None:
    """Contextual NeuroMHE: wind estimation and control for quadrotors."""
    configure()  # before any command builds an array: float64, CPU devices, compile cache


def _fail(msg: str) -> None:
    # soft_wrap: a path in the message stays on one line (copyable); escape: "[...]" is text
    err_console.print(f"[bold red]error:[/] {escape(msg)}", soft_wrap=True)
    raise typer.Exit(2)


def _warn(msg: str) -> None:
    err_console.print(f"[yellow]warning:[/] {escape(msg)}", soft_wrap=True)


def _progress():
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), TimeRemainingColumn(), console=err_console)
