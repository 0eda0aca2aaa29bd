"""Output folders as a contract: checked before any work, one writer at a time, never two runs
mixed in one folder.

Two kinds of folder:
- **replace** (`fly`, `evaluate`, `recognition`, `replay`): a run's files are one snapshot. The run
  writes into a fresh staging folder beside OUT and, when it succeeds, that folder takes OUT's
  place; a killed or failed run leaves OUT exactly as it was. An OUT that already holds files is
  replaced only with `--force`.
- **update** (`train`, `select`, `reproduce`): a bank folder that later runs add to (models,
  checkpoints, V). Each of its files is written atomically and the bank's manifest lists the
  files of its run, so the folder is updated in place, but still by one writer at a time.

The lock is a file beside OUT (`.OUT.lock`, so that it survives OUT being swapped) holding the
owner's pid, host, command and start time. A second run refuses while the owner lives; a lock
whose process is gone (a killed run) is taken over, with a note.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Literal

from cnmhe.cli._app import _fail
from cnmhe.io import process_alive

Mode = Literal["replace", "update"]


class OutputFolderError(ValueError):
    """OUT cannot be used as asked (a file, not writable, taken by another run, not empty)."""


def _lock_path(out: Path) -> Path:
    return out.parent / f".{out.name}.lock"


def check_output_folder(out: Path, mode: Mode, *, force: bool = False) -> None:
    """Refuse an OUT that this run cannot write, before any work (no side effects).

    Raises OutputFolderError naming the folder and the fix.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputFolderError(f"--out {str(out)!r} is a file, not a folder; give a folder "
                                "name (it is created if missing)")
    parent = out.parent
    while not parent.exists():  # the first folder up that exists must be writable
        parent = parent.parent
    if not parent.is_dir():
        raise OutputFolderError(f"--out {str(out)!r}: {str(parent)!r} is a file, so the folder "
                                "cannot be created; choose another --out")
    if not os.access(parent, os.W_OK | os.X_OK) or (out.is_dir() and not os.access(out, os.W_OK)):
        raise OutputFolderError(f"--out {str(out)!r} is not writable by this user; choose "
                                "another --out")
    owner = lock_owner(out)
    if owner is not None:
        raise OutputFolderError(
            f"--out {str(out)!r} is being written by another cnmhe run (pid {owner['pid']}, "
            f"`{owner.get('command', '?')}`, since {owner.get('started', '?')}); wait for it "
            "to finish or choose another --out")
    if mode == "replace" and out.is_dir() and any(out.iterdir()) and not force:
        raise OutputFolderError(f"--out {str(out)!r} already holds a run's files; pass --force "
                                "to replace them, or choose another --out")


def lock_owner(out: Path) -> dict | None:
    """The live run that holds OUT's lock, or None (no lock, or its process is gone)."""
    path = _lock_path(Path(out))
    try:
        owner = json.loads(path.read_text())
        pid = int(owner["pid"])
    except FileNotFoundError:
        return None
    except (ValueError, KeyError, TypeError, OSError):
        return None  # a lock cut short by a kill while it was written: nobody owns it
    same_host = owner.get("host") in (None, socket.gethostname())
    return owner if (pid == os.getpid() or not same_host or process_alive(pid)) else None


def _acquire(out: Path, command: str) -> Path:
    path = _lock_path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    body = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "command": command,
                       "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            owner = lock_owner(out)
            if owner is not None and owner["pid"] != os.getpid():
                raise OutputFolderError(
                    f"--out {str(out)!r} is being written by another cnmhe run (pid "
                    f"{owner['pid']}, `{owner.get('command', '?')}`); wait for it to finish or "
                    "choose another --out") from None
            print(f"note: taking over the lock of {str(out)!r} left by a run that no longer "
                  "runs", file=sys.stderr)
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
            continue
        with os.fdopen(fd, "w") as f:
            f.write(body)
        return path
    raise OutputFolderError(f"--out {str(out)!r}: could not take its lock {str(path)!r}; "
                            "another run may be starting, try again")


@contextlib.contextmanager
def output_folder(out: str | os.PathLike, mode: Mode, *, force: bool = False,
                  command: str | None = None) -> Iterator[Path]:
    """Hold OUT for one run and yield the folder to write into.

    In "replace" mode the yielded folder is a staging folder beside OUT that replaces OUT when
    the block ends without an exception (and is removed otherwise); in "update" mode it is OUT.
    """
    out = Path(out)
    check_output_folder(out, mode, force=force)
    command = command or " ".join(["cnmhe", *sys.argv[1:]])
    lock = _acquire(out, command)
    staging = None
    try:
        if mode == "update":  # the command makes OUT when it first writes there
            yield out
            return
        staging = out.parent / f".{out.name}.staging-{os.getpid()}"
        if staging.exists():
            shutil.rmtree(staging)
        staging.mkdir()
        yield staging
        _swap_into_place(staging, out)
        staging = None
    finally:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
        with contextlib.suppress(FileNotFoundError):
            lock.unlink()


def _swap_into_place(staging: Path, out: Path) -> None:
    # Two renames: OUT aside, staging in. A kill between them leaves no OUT but both complete
    # folders (the old one as .OUT.old-PID), never a mix.
    if not out.exists():
        os.replace(staging, out)
        return
    old = out.parent / f".{out.name}.old-{os.getpid()}"
    os.replace(out, old)
    os.replace(staging, out)
    shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def claim(out: str | os.PathLike, mode: Mode, force: bool = False) -> Iterator[Path]:
    """`output_folder` for a CLI command: a folder that cannot be held is a clean error (exit
    2, message on standard error), not a traceback."""
    cm = output_folder(out, mode, force=force)
    try:
        dest = cm.__enter__()
    except OutputFolderError as exc:
        _fail(str(exc))
    ok = False
    try:
        yield dest
        ok = True
    finally:
        if ok:
            cm.__exit__(None, None, None)
        else:
            cm.__exit__(*sys.exc_info())
