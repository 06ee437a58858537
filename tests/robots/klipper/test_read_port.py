"""``read_port``: how both serial drivers read an open port without blocking.

A raw tty reads nothing when there is nothing and also once it hung up; the
two are told apart by ``select``. Fakes: a pty for the tty, a pipe for a
port whose other end is gone.
"""

from __future__ import annotations

import errno
import os
import select
import termios
import tty
from collections.abc import Iterator

import pytest

from halfstep.robots.klipper.serialport import read_port


@pytest.fixture
def raw_pty() -> Iterator[tuple[int, int]]:
    """A pty whose tty side is raw with VMIN 0: a read of nothing returns at once."""
    master, port = os.openpty()
    tty.setraw(port)
    attributes = termios.tcgetattr(port)
    attributes[6][termios.VMIN] = 0
    attributes[6][termios.VTIME] = 0
    termios.tcsetattr(port, termios.TCSANOW, attributes)
    try:
        yield master, port
    finally:
        os.close(master)
        os.close(port)


def test_nothing_to_read_is_none(raw_pty: tuple[int, int]) -> None:
    _, port = raw_pty
    assert os.read(port, 1) == b""  # the raw tty's empty read, not a hang-up
    assert read_port(port) is None


def test_what_arrived_is_read(raw_pty: tuple[int, int]) -> None:
    master, port = raw_pty
    os.write(master, b"\x05abc")
    assert select.select([port], [], [], 5.0)[0]  # the pty hands it over (generous bound)
    assert read_port(port) == b"\x05abc"
    assert read_port(port) is None


def test_a_port_that_would_block_is_none() -> None:
    read_end, write_end = os.pipe()
    os.set_blocking(read_end, False)
    try:
        assert read_port(read_end) is None
    finally:
        os.close(read_end)
        os.close(write_end)


def test_a_hung_up_port_reads_empty() -> None:
    read_end, write_end = os.pipe()
    os.close(write_end)
    try:
        assert read_port(read_end) == b""
    finally:
        os.close(read_end)


def test_other_errors_are_the_callers() -> None:
    with pytest.raises(OSError) as caught:
        read_port(-1)
    assert caught.value.errno == errno.EBADF
