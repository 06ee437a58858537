"""The line reader (docs/protocol.md section 1), fed three ways.

As in h11's tests, every case is fed whole, one byte at a time, and with an
unfinished line left behind it, and must give the same lines each way.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest

from halfstep.errors import ProtocolError
from halfstep.protocol import MAX_LINE_BYTES, LineReader, Overlong, parse

Out = list[bytes | Overlong]

TAIL = b"C!W!0,L,H"  # an unfinished line: no newline yet


def feed_whole(reader: LineReader, data: bytes) -> Out:
    return reader.feed(data)


def feed_bytewise(reader: LineReader, data: bytes) -> Out:
    out: Out = []
    for i in range(len(data)):
        out += reader.feed(data[i : i + 1])
    return out


def feed_with_tail(reader: LineReader, data: bytes) -> Out:
    out = reader.feed(data + TAIL)
    assert reader.buffered == len(TAIL)
    return out


FEEDERS: dict[str, Callable[[LineReader, bytes], Out]] = {
    "whole": feed_whole,
    "bytewise": feed_bytewise,
    "trailing": feed_with_tail,
}


@pytest.fixture(params=list(FEEDERS), ids=list(FEEDERS))
def feed(request: pytest.FixtureRequest) -> Callable[[LineReader, bytes], Out]:
    feeder: Callable[[LineReader, bytes], Out] = FEEDERS[request.param]
    return feeder


X4096 = b"x" * 4096
LONG = Overlong()

CASES: list[tuple[str, bytes, Out]] = [
    ("one-line", b"I!!\n", [b"I!!"]),
    ("crlf", b"I!!\r\n", [b"I!!"]),
    ("lf-then-crlf", b"I!!\nC!!\r\n", [b"I!!", b"C!!"]),
    ("lone-cr-in-middle-is-kept", b"0,L,H,1\r,1\n", [b"0,L,H,1\r,1"]),
    ("lone-cr-at-start-is-kept", b"\rI!!\n", [b"\rI!!"]),
    ("only-the-last-cr-goes", b"C!!\r\r\n", [b"C!!\r"]),
    ("blank-line", b"\n", []),
    ("blank-crlf-line", b"\r\n", []),
    ("blank-lines-vanish", b"\n\n\r\n\nI!!\n\n\r\n", [b"I!!"]),
    ("content-is-not-judged", b"\x00\xff \t\x7f\n", [b"\x00\xff \t\x7f"]),
    ("exactly-4096", X4096 + b"\n", [X4096]),
    ("exactly-4096-crlf", X4096 + b"\r\n", [X4096]),
    ("4096-then-next", X4096 + b"\nI!!\n", [X4096, b"I!!"]),
    ("4097-is-overlong", X4096 + b"y\nI!!\n", [LONG, b"I!!"]),
    ("4097-crlf-is-overlong", X4096 + b"y\r\nI!!\n", [LONG, b"I!!"]),
    ("4096-cr-cr-is-overlong", X4096 + b"\r\r\nI!!\n", [LONG, b"I!!"]),
    ("4098-is-overlong", X4096 + b"yy\nI!!\n", [LONG, b"I!!"]),
    ("long-line-once", b"z" * 20_000 + b"\nI!!\n", [LONG, b"I!!"]),
    ("long-line-discards-what-looks-like-commands", b"z" * 5000 + b"I!!\nC!!\n", [LONG, b"C!!"]),
    ("long-line-with-newline-lookalikes", b"z" * 5000 + b"\r\rI!!\r\nR!!\n", [LONG, b"R!!"]),
    ("two-long-lines", b"a" * 5000 + b"\n" + b"b" * 4097 + b"\n", [LONG, LONG]),
    (
        "long-between-good",
        b"I!!\n" + b"z" * 5000 + b"\r\nC!!\n",
        [b"I!!", LONG, b"C!!"],
    ),
    ("many-lines", b"I!!\n" * 1000, [b"I!!"] * 1000),
    (
        "many-mixed-lines",
        b"".join(b"%d,L,H,%d,1\r\n\n" % (i % 6, i) for i in range(300)),
        [b"%d,L,H,%d,1" % (i % 6, i) for i in range(300)],
    ),
]


@pytest.mark.parametrize(
    ("data", "expected"), [(d, e) for _, d, e in CASES], ids=[i for i, _, _ in CASES]
)
def test_lines(feed: Callable[[LineReader, bytes], Out], data: bytes, expected: Out) -> None:
    reader = LineReader()
    out = feed(reader, data)
    assert out == expected
    assert all(type(line) is bytes for line in out if not isinstance(line, Overlong))
    if feed is not feed_with_tail:
        assert reader.buffered == 0
    else:
        # The unfinished line is still whole and finishes normally.
        assert reader.feed(b"\n") == [TAIL]
    assert reader.feed(b"R!!\n") == [b"R!!"]  # the reader stays usable


def test_overlong_message() -> None:
    assert LONG.limit == MAX_LINE_BYTES == 4096
    assert LONG.message == ("line is longer than 4096 bytes; it was discarded up to its newline")
    assert Overlong(8).message == "line is longer than 8 bytes; it was discarded up to its newline"


def test_buffered_counts_the_unfinished_line() -> None:
    reader = LineReader()
    assert reader.buffered == 0
    assert reader.feed(b"C!W!0") == []
    assert reader.buffered == 5
    assert reader.feed(b",L,H,1,1\r") == []
    assert reader.buffered == 14
    assert reader.feed(b"\nI!") == [b"C!W!0,L,H,1,1"]
    assert reader.buffered == 2
    assert reader.feed(b"!\n") == [b"I!!"]
    assert reader.buffered == 0


def test_4096_bytes_plus_cr_waits_for_its_newline() -> None:
    reader = LineReader()
    assert reader.feed(X4096 + b"\r") == []
    assert reader.buffered == 4097
    assert reader.feed(b"\n") == [X4096]


def test_4097_bytes_without_cr_is_overlong_at_its_newline() -> None:
    reader = LineReader()
    assert reader.feed(X4096 + b"y") == []
    assert reader.buffered == 4097  # could still be 4096 bytes and a CR
    assert reader.feed(b"\n") == [LONG]
    assert reader.buffered == 0


def test_overlong_is_reported_once_as_soon_as_known() -> None:
    reader = LineReader()
    assert reader.feed(X4096 + b"yz") == [LONG]
    assert reader.buffered == 0
    assert reader.feed(b"more of the same line") == []
    assert reader.buffered == 0
    assert reader.feed(b"still\r") == []
    assert reader.feed(b"\n") == []  # the end of the long line: no second report
    assert reader.feed(b"I!!\n") == [b"I!!"]


@pytest.mark.parametrize("chunk", [1 << 16, 4097, 4098, 1000, 10 * 1024 * 1024], ids=str)
def test_flood_without_newline_keeps_memory_bounded(chunk: int) -> None:
    flood = b"f" * (10 * 1024 * 1024)
    reader = LineReader()
    out: Out = []
    most = 0
    for start in range(0, len(flood), chunk):
        out += reader.feed(flood[start : start + chunk])
        most = max(most, reader.buffered)
    assert most <= MAX_LINE_BYTES + 1
    assert out == [LONG]
    assert reader.feed(b"\nI!!\n") == [b"I!!"]
    assert reader.buffered == 0


def test_flood_of_crs_without_newline_is_one_overlong() -> None:
    reader = LineReader()
    out: Out = []
    for _ in range(100):
        out += reader.feed(b"\r" * 1000)
        assert reader.buffered <= MAX_LINE_BYTES + 1
    assert out == [LONG]
    assert reader.feed(b"\nC!!\r\n") == [b"C!!"]


def test_many_lines_in_one_chunk_keep_their_order() -> None:
    lines = [b"%d,R,S,%d,1" % (i % 6, i) for i in range(5000)]
    reader = LineReader()
    assert reader.feed(b"\n".join(lines) + b"\n") == lines
    assert reader.buffered == 0


def test_a_small_limit() -> None:
    reader = LineReader(max_line_bytes=8)
    assert reader.feed(b"12345678\n123456789\n12345678\r\nabc") == [
        b"12345678",
        Overlong(8),
        b"12345678",
    ]
    assert reader.buffered == 3
    assert reader.feed(b"defghi") == []  # 9 bytes: could be 8 and a CR
    assert reader.feed(b"j") == [Overlong(8)]  # 10 bytes: too long whatever follows
    assert reader.feed(b"\nok\n") == [b"ok"]


def test_a_kept_lone_cr_makes_the_line_invalid_later() -> None:
    (line,) = LineReader().feed(b"C!W!0,L,H,1\r,1\r\n")
    assert line == b"C!W!0,L,H,1\r,1"
    assert isinstance(line, bytes)
    with pytest.raises(ProtocolError) as info:
        parse(line.decode("latin-1"))
    assert str(info.value) == (
        "column 12: byte 0x0D is not allowed: commands are printable ASCII only"
    )


@pytest.mark.parametrize("piece", [1, 3, 5, 4096, 10_000])
@pytest.mark.parametrize("size", [4097, 4098, 9000], ids=["at-newline", "mid-line", "flood"])
def test_an_overlong_line_keeps_its_first_bytes_however_it_arrives(piece: int, size: int) -> None:
    # What the AUTH gate reads an over-long line's first word from.
    reader = LineReader()
    data = b"AUTH " + b"t" * (size - 5) + b"\nI!!\n"
    out: Out = []
    for start in range(0, len(data), piece):
        out += reader.feed(data[start : start + piece])
    assert out == [LONG, b"I!!"]
    first = out[0]
    assert isinstance(first, Overlong) and first.head == b"AUTH ttt"
    assert reader.buffered == 0


def test_an_overlong_lines_head_is_its_own_after_blank_and_short_lines() -> None:
    reader = LineReader(max_line_bytes=8)
    out = reader.feed(b"\r\n\nI!!\nabcdefghij")
    assert out == [b"I!!", Overlong(8)]
    assert isinstance(out[1], Overlong) and out[1].head == b"abcdefgh"
