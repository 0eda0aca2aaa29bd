"""A key that lands the vehicle: the terminal's keys read once per frame without blocking.

`TerminalKeys` reads a terminal (standard input by default). For the flight it puts the
terminal in cbreak mode (each key arrives as it is pressed, unechoed; Ctrl-C still interrupts)
and restores the mode on every way out. Without cbreak (``cbreak=False``, or a terminal whose
mode cannot be set) input arrives a line at a time, so Enter lands. Standard input that is no
terminal (a pipe, a file, a test runner), a process in the terminal's background, or a system
without POSIX terminals reads nothing: only Ctrl-C lands then. `ScriptedKeys` presses keys at
chosen frames, for tests and the simulated Crazyflie.

Both are context managers that the off-board loop enters at take-off and polls once per frame,
like its other safety checks: `poll(frame)` returns the first landing key pressed since the last
poll, or None.
"""

from __future__ import annotations

import errno
import os
import select
import sys
from collections.abc import Mapping
from typing import Literal, Protocol, runtime_checkable

# l, space, and Enter (carriage return or line feed: a terminal's newline either way)
LAND_KEYS = "l \r\n"
KEYS_HELP = "l, space or Enter"

KeyMode = Literal["cbreak", "line", "off"]


def landing_key(text: str, keys: str = LAND_KEYS) -> str | None:
    """The first of `keys` in `text` (keys typed since the last poll), or None."""
    return next((c for c in text if c in keys), None)


@runtime_checkable
class KeySource(Protocol):
    """What the off-board loop polls: entered at take-off, left on every way out."""

    def __enter__(self) -> KeySource: ...

    def __exit__(self, *exc: object) -> None: ...

    def poll(self, frame: int) -> str | None:
        """The first landing key pressed since the last poll (frame: the loop's frame index),
        or None. Never blocks."""
        ...


class ScriptedKeys:
    """Keys pressed at chosen frames: `ScriptedKeys({120: "l"})` presses l in frame 120 (keys
    that do not land are ignored, as on a terminal)."""

    def __init__(self, script: Mapping[int, str], keys: str = LAND_KEYS):
        self.script, self.keys = dict(script), keys
        self.entered = self.left = 0  # how often the loop entered and left it

    def __enter__(self) -> ScriptedKeys:
        self.entered += 1
        return self

    def __exit__(self, *exc: object) -> None:
        self.left += 1

    def poll(self, frame: int) -> str | None:
        return landing_key(self.script.pop(frame, ""), self.keys)


def _foreground_tty(fd: int) -> bool:
    """A terminal this process may read and set: POSIX, a tty, and when it is the process's
    controlling terminal, this process in its foreground (a background job that reads or sets
    its terminal is stopped by SIGTTIN or SIGTTOU)."""
    if os.name != "posix" or not os.isatty(fd):
        return False
    try:
        return os.tcgetpgrp(fd) == os.getpgrp()
    except OSError as exc:  # ENOTTY: a terminal, but not this process's controlling one
        return exc.errno == errno.ENOTTY


class TerminalKeys:
    """The keys of a terminal (`fd`, default standard input) that land the vehicle.

    Args:
        fd: the terminal's file descriptor (None: standard input's, or nothing when there is
            none).
        keys: the landing keys (default l, space, carriage return and line feed).
        cbreak: put the terminal in cbreak mode while entered; False reads whole lines (Enter).
    Attributes:
        mode: while entered, "cbreak", "line" or "off" (reads nothing: no foreground terminal).
    """

    def __init__(self, fd: int | None = None, keys: str = LAND_KEYS, *, cbreak: bool = True):
        if fd is None:
            try:
                fd = sys.stdin.fileno() if sys.stdin is not None else None
            except (AttributeError, OSError, ValueError):  # replaced by an object without one
                fd = None
        self.fd, self.keys, self.cbreak = fd, keys, cbreak
        self.mode: KeyMode = "off"
        self._saved: list | None = None

    def usable(self) -> bool:
        """Whether a key can land: the fd is a terminal in this process's foreground."""
        return self.fd is not None and _foreground_tty(self.fd)

    def __enter__(self) -> TerminalKeys:
        self.mode = "off"
        if not self.usable():
            return self
        assert self.fd is not None
        self.mode = "line"
        if self.cbreak:
            import termios  # POSIX only: usable() said this is one

            try:
                saved = termios.tcgetattr(self.fd)
                mode = termios.tcgetattr(self.fd)
                mode[3] &= ~(termios.ECHO | termios.ICANON)  # lflag; ISIG stays: Ctrl-C works
                mode[6][termios.VMIN], mode[6][termios.VTIME] = 1, 0
                # TCSAFLUSH drops what was typed before take-off: a stray key lands nothing
                termios.tcsetattr(self.fd, termios.TCSAFLUSH, mode)
            except termios.error:
                return self  # the mode cannot be set: lines, so Enter still lands
            self._saved, self.mode = saved, "cbreak"
        return self

    def __exit__(self, *exc: object) -> None:
        saved, self._saved, self.mode = self._saved, None, "off"
        if saved is not None and self.fd is not None:
            import termios

            try:
                termios.tcsetattr(self.fd, termios.TCSADRAIN, saved)
            except termios.error:  # the terminal went away (a closed ssh session)
                pass

    def poll(self, frame: int) -> str | None:
        if self.mode == "off" or self.fd is None:
            return None
        try:
            ready, _, _ = select.select([self.fd], [], [], 0.0)
            if not ready:
                return None
            data = os.read(self.fd, 1024)
        except OSError:
            return None
        return landing_key(data.decode(errors="replace"), self.keys)
