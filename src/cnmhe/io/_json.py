"""JSON for artifacts: the `default=` hook that writes NumPy values as plain numbers and lists."""

from __future__ import annotations

from typing import Any

import numpy as np


def json_default(x: Any) -> Any:
    """`json.dumps(..., default=json_default)`: arrays as nested lists, NumPy scalars as Python
    numbers; anything else is refused by name (TypeError), as json itself would."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")
