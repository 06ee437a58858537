"""The wire both clients share, without a socket: lines out, replies in."""

from __future__ import annotations

import pytest

from halfstep.client import AsyncClient, Client, CommandError, cancel, move
from halfstep.client.base import ClientBase
from halfstep.client.wire import (
    ClientError,
    ReplyDecoder,
    Sendable,
    encode_line,
    raise_for_errors,
)
from halfstep.protocol import Counters, Error, Ok, Reply
from halfstep.protocol.arm import ArmSpec


@pytest.mark.parametrize(
    ("item", "expected"),
    [
        ("I!!", b"I!!\n"),
        ("I!!\n", b"I!!\n"),
        (b"C!!\r\n", b"C!!\r\n"),
        ("é", "é\n".encode()),  # sent as it is: the server judges it
        (move(0, degrees=-40), b"C!W!0,L,D,40,1\n"),  # a bare instruction goes as C!W!
        (cancel(move(1, steps=2)), b"C!W!1,R,H,2,1\n"),
    ],
)
def test_encode_line(item: Sendable, expected: bytes) -> None:
    assert encode_line(item) == expected


def test_the_decoder_pairs_replies_however_the_bytes_are_cut() -> None:
    data = b"OK\r\nERR bad\nOK 0:0 1:1 2:2 3:3 4:4 5:5\n"
    expected: list[Reply] = [Ok(), Error("bad"), Counters((0, 1, 2, 3, 4, 5))]
    assert ReplyDecoder().feed(data) == expected
    decoder = ReplyDecoder()
    one_by_one = [reply for i in range(len(data)) for reply in decoder.feed(data[i : i + 1])]
    assert one_by_one == expected
    decoder = ReplyDecoder()
    assert decoder.feed(data + b"OK") == expected  # a half reply waits for its end
    assert decoder.feed(b"\n") == [Ok()]


def test_the_decoder_refuses_a_line_that_is_no_reply() -> None:
    with pytest.raises(ClientError) as raised:
        ReplyDecoder().feed(b"OK\nHELLO\n")
    assert str(raised.value) == (
        "the server sent a line that is not a reply: 'HELLO'; is it a halfstep server?"
    )


def test_raise_for_errors_names_the_first_rejected_line() -> None:
    replies: list[Reply] = [Ok(), Error("first"), Error("second")]
    with pytest.raises(CommandError) as raised:
        raise_for_errors([b"C!!\n", b"X\n", b"Y\n"], replies)
    assert (raised.value.line, raised.value.index) == ("X", 1)
    assert raised.value.replies == tuple(replies)
    raise_for_errors([b"C!!\n"], [Ok()])  # no ERR: nothing raised


@pytest.mark.parametrize("kind", [Client, AsyncClient])
def test_both_clients_are_made_the_same_way(kind: type[ClientBase[object]]) -> None:
    arm = ArmSpec()
    client = kind("::1", 7000, None, check=True, arm=arm)
    assert (client.host, client.port, client.timeout, client.check, client.arm) == (
        "::1",
        7000,
        None,
        True,
        arm,
    )
    assert client.address == "[::1]:7000"
    assert not client.connected
    default = kind()
    assert (default.address, default.timeout, default.check) == ("127.0.0.1:7600", 5.0, False)
