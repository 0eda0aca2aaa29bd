"""A key lands the vehicle as Ctrl-C does: keys pressed at chosen frames on the simulated
Crazyflie, a real terminal (a pseudo-terminal) put in cbreak mode for the flight and given its
mode back however the flight ends, and standard input that is no terminal, which reads
nothing."""

import io
import os
import select
import sys

import pytest
from typer.testing import CliRunner

from cnmhe.cli import app
from cnmhe.experiments import loop_config, resolve_method
from cnmhe.hardware import LAND_KEYS, ScriptedKeys, SimCrazyflie, TerminalKeys, fly_over_link
from cnmhe.hardware._keys import landing_key
from cnmhe.sim import environment_scenario
from cnmhe.world import default_lab

pytestmark = pytest.mark.slow  # whole flights: `make test-fast` skips this file

try:
    import termios
except ImportError:  # no POSIX terminals here: the pty tests skip
    termios = None

posix = pytest.mark.skipif(os.name != "posix", reason="POSIX terminals only")

FRAMES = 250  # the safety tests' hover (the vehicle's compiled frame is shared with them)
DT = 0.02


@pytest.fixture(scope="module")
def setup():
    lab = default_lab()
    m = resolve_method("base", lab=lab)
    cfg = loop_config(m, lab)
    sc = environment_scenario(3, "hover", n_frames=FRAMES, lab=lab)
    return m, cfg, sc


def _fly(setup, keys, progress=None):
    m, cfg, sc = setup
    link = SimCrazyflie(cfg, sc, seed=3)
    link.connect()
    return link, fly_over_link(link, cfg, m.estimator, sc, keys=keys, progress=progress)


@pytest.fixture
def pty():
    """A pseudo-terminal: (the keyboard's end, the terminal the loop reads)."""
    master, slave = os.openpty()
    yield master, slave
    os.close(master)
    os.close(slave)


def _type(master: int, slave: int, data: bytes) -> None:
    """Type `data` and wait until the terminal hands it on (the pty's line discipline runs
    apart from the writer)."""
    os.write(master, data)
    select.select([slave], [], [], 2.0)


def test_landing_keys():
    assert set(LAND_KEYS) == {"l", " ", "\r", "\n"}
    assert landing_key("") is None and landing_key("xyz") is None
    assert landing_key("x l") == " " and landing_key("ab\n") == "\n"
    assert landing_key("q", keys="q") == "q"


def test_a_key_lands_at_its_frame(setup):
    k_key = 100  # 2 s: in the hover's rise
    keys = ScriptedKeys({60: "x", k_key: "l"})  # x lands nothing
    statuses = []
    link, flight = _fly(setup, keys, progress=statuses.append)
    truth = link.truth()
    assert flight.outcome == "landed: key"
    (ev,) = flight.events
    assert (ev.kind, ev.action) == ("key", "land") and ev.detail == "key l pressed: landing"
    assert ev.t == pytest.approx(k_key * DT)
    # the key is seen before frame k's setpoint: the vehicle's own landing begins in frame k
    assert [w for w, _ in link.calls] == ["land", "stop"]  # landed, then the motors stopped
    assert dict(link.calls)["land"] == pytest.approx(k_key * DT, abs=DT / 2)
    assert (flight.phase[:k_key] == "fly").all() and (flight.phase[k_key:] == "land").all()
    assert flight.sent[:k_key].all() and not flight.sent[k_key:].any()
    assert truth.p_w[k_key, 2] > 0.2  # it was in the air
    assert truth.p_w[-1, 2] < 0.02 and not truth.crashed.any()  # on the floor
    # the progress line says why it lands
    assert {s.reason for s in statuses if s.phase == "land"} == {"key"}
    assert {s.reason for s in statuses if s.phase == "fly"} == {""}
    assert len(flight.t) == len(truth.p_w)  # one record per frame the vehicle flew
    assert (keys.entered, keys.left) == (1, 1)


def test_ctrl_c_while_a_key_lands_stops_the_motors(setup):
    def progress(status):
        if status.phase == "land" and status.t >= 2.5:
            raise KeyboardInterrupt

    link, flight = _fly(setup, ScriptedKeys({100: "l"}), progress)
    assert flight.outcome == "stopped: interrupt"
    assert [(ev.kind, ev.action) for ev in flight.events] == [("key", "land"),
                                                               ("interrupt", "stop")]
    assert [w for w, _ in link.calls] == ["land", "stop"]
    assert dict(link.calls)["stop"] == pytest.approx(2.5, abs=DT / 2)


@posix
def test_cbreak_for_the_flight_and_restored_when_it_raises(setup, pty):
    master, slave = pty
    before = termios.tcgetattr(slave)
    assert before[3] & termios.ICANON and before[3] & termios.ECHO
    seen = []

    def progress(status):
        lflag = termios.tcgetattr(slave)[3]
        seen.append((lflag & termios.ICANON, lflag & termios.ECHO, lflag & termios.ISIG))
        if len(seen) == 20:
            raise RuntimeError("the off-board side failed")

    keys = TerminalKeys(slave)
    with pytest.raises(RuntimeError, match="off-board side failed"):
        _fly(setup, keys, progress)
    # every frame flew in cbreak mode (no line editing, no echo; Ctrl-C still a signal)
    assert seen == [(0, 0, termios.ISIG)] * 20
    assert termios.tcgetattr(slave) == before and keys.mode == "off"


@posix
def test_a_key_typed_on_the_terminal_lands(setup, pty):
    master, slave = pty
    before = termios.tcgetattr(slave)
    k_typed = 80

    def progress(status):
        if status.phase == "fly" and round(status.t / DT) == k_typed:
            _type(master, slave, b" ")

    link, flight = _fly(setup, TerminalKeys(slave), progress)
    assert flight.outcome == "landed: key"
    (ev,) = flight.events
    assert ev.detail == "key space pressed: landing"
    assert ev.t == pytest.approx((k_typed + 1) * DT)  # typed in frame k, read in the next
    assert (flight.phase[k_typed + 1:] == "land").all()
    assert link.truth().p_w[-1, 2] < 0.02 and [w for w, _ in link.calls] == ["land", "stop"]
    assert termios.tcgetattr(slave) == before


@posix
def test_cbreak_reads_single_keys_and_drops_what_was_typed_before(pty):
    master, slave = pty
    _type(master, slave, b"l\n")  # typed before take-off: flushed, lands nothing
    with TerminalKeys(slave) as keys:
        assert keys.mode == "cbreak"
        assert keys.poll(0) is None
        _type(master, slave, b"x")
        assert keys.poll(1) is None  # read, and not a landing key
        _type(master, slave, b"l")
        assert keys.poll(2) == "l"
        assert keys.poll(3) is None  # read once
        _type(master, slave, b"\r")  # Enter: the terminal maps it to a line feed
        assert keys.poll(4) == "\n"


@posix
def test_without_cbreak_enter_lands(pty):
    master, slave = pty
    before = termios.tcgetattr(slave)
    with TerminalKeys(slave, cbreak=False) as keys:
        assert keys.mode == "line" and termios.tcgetattr(slave) == before
        _type(master, slave, b"x")
        assert keys.poll(0) is None  # no line yet
        os.write(master, b"\n")
        select.select([slave], [], [], 2.0)
        assert keys.poll(1) == "\n"  # "x\n": the line's first landing key is Enter


def test_stdin_that_is_no_terminal_reads_nothing(monkeypatch):
    r, w = os.pipe()
    try:
        os.write(w, b"l\n")
        keys = TerminalKeys(r)
        assert not keys.usable()
        with keys:
            assert keys.mode == "off"
            assert keys.poll(0) is None
        assert os.read(r, 16) == b"l\n"  # left unread
    finally:
        os.close(r)
        os.close(w)
    monkeypatch.setattr(sys, "stdin", io.StringIO("l\n"))  # no file descriptor at all
    keys = TerminalKeys()
    assert keys.fd is None and not keys.usable()
    with keys:
        assert keys.poll(0) is None


def test_hw_fly_help_says_which_keys_land():
    res = CliRunner().invoke(app, ["hw", "fly", "--help"], env={"COLUMNS": "200"})
    assert res.exit_code == 0
    text = " ".join(res.output.split())
    assert "l, space or Enter lands the vehicle" in text and "--no-key-land" in text
