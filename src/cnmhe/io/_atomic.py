"""Atomic file writing: write to a temporary file in the target folder, then rename.

`os.replace` within one folder is atomic on POSIX and Windows, so a reader sees either the old
file or the complete new one, never a half-written file. A failure (an exception, or a crash
before the rename) leaves the target untouched and the temporary file is removed.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path


def _temp_path(target: Path) -> Path:
    # In a private hidden folder beside the target: the final rename never crosses file
    # systems, the temporary file keeps the target's name (libraries that pick a format from
    # the suffix, as matplotlib does, see ".png"), and globs like "*.csv" never see it.
    folder = tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    return Path(folder) / target.name


def _fsync(path: Path) -> None:
    with open(path, "rb") as f:
        os.fsync(f.fileno())


@contextlib.contextmanager
def atomic_paths(targets: Sequence[str | os.PathLike]) -> Iterator[list[Path]]:
    """Yield temporary paths for several files; rename them all onto `targets` on success.

    Use it for libraries that want a path to write to (pyarrow, pandas). Every temporary file is
    complete before the first rename, so a failure while writing any of them changes nothing.
    The renames themselves are atomic one by one, not as a group.

    Args:
        targets: final paths; their folders must exist.

    Yields:
        Temporary paths, one per target, in the same folders.
    """
    finals = [Path(t) for t in targets]
    for final in finals:
        if not final.parent.is_dir():
            raise FileNotFoundError(f"cannot write {str(final)!r}: folder "
                                    f"{str(final.parent)!r} does not exist; create it first")
    temps: list[Path] = []
    try:
        for final in finals:
            temps.append(_temp_path(final))
        yield list(temps)
        for temp in temps:
            _fsync(temp)
        for temp, final in zip(temps, finals, strict=True):
            os.replace(temp, final)
    finally:
        for temp in temps:
            shutil.rmtree(temp.parent, ignore_errors=True)


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike) -> Iterator[Path]:
    """One-file form of `atomic_paths`: `with atomic_path(p) as tmp: write(tmp)`."""
    with atomic_paths([target]) as (temp,):
        yield temp


def atomic_write_bytes(target: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `target` atomically."""
    with atomic_path(target) as temp:
        temp.write_bytes(data)


def atomic_write_text(target: str | os.PathLike, text: str, encoding: str = "utf-8") -> None:
    """Write `text` to `target` atomically."""
    atomic_write_bytes(target, text.encode(encoding))


def process_alive(pid: int) -> bool:
    """Whether process `pid` runs on this machine (the owner of a lock or a staging folder)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True
