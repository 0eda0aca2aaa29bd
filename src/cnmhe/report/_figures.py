"""Shared figure plumbing: Agg figures without pyplot state, atomic PNG writes, method colours.

Every figure of the report is written atomically: a reader (or a browser refreshing the report)
never sees half a PNG.
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from cnmhe.io import atomic_path, atomic_write_bytes

DPI = 120
# Fixed colours for the paper's methods so every figure uses the same one per method.
_METHOD_COLORS = {"base": "tab:gray", "one": "tab:blue", "k": "tab:red", "full": "tab:green",
                  "mhe": "tab:purple", "neuromhe": "tab:cyan", "random-k": "tab:orange",
                  "kmedian-k": "tab:brown"}
_SPARE = ("tab:olive", "tab:pink", "black", "gold", "navy")


def new_figure(figsize: tuple[float, float]) -> Figure:
    """A Figure on its own Agg canvas (no pyplot: nothing global, nothing to close)."""
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str | os.PathLike, dpi: int = DPI) -> Path:
    """Render `fig` as PNG into memory, then write it to `path` atomically."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"figure path {path.name!r}: allowed suffix '.png'")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, buf.getvalue())
    return path


def write_atomically(path: str | os.PathLike, write: Callable[[Path], object]) -> Path:
    """Run write(tmp) for a plotting function that saves by file name, then rename tmp onto path.

    The temporary file keeps the target's name (inside a private temporary folder next to it),
    so libraries that pick the format from the suffix still see '.png'.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        write(tmp)
    return path


def method_colors(methods) -> dict[str, str]:
    """Method key -> matplotlib colour, stable across figures."""
    spare = iter(_SPARE * (1 + len(methods) // len(_SPARE)))
    return {m: _METHOD_COLORS.get(m) or next(spare) for m in methods}
