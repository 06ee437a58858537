"""Reply lines (docs/protocol.md section 1): ``OK``, ``OK 0:<n> ... 5:<n>``, ``ERR <message>``."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.errors import ProtocolError
from halfstep.protocol import (
    OK,
    Counters,
    Error,
    Ok,
    Reply,
    format_reply,
    parse_reply,
)

FORMATTED: list[tuple[str, Reply, str]] = [
    ("ok", OK, "OK"),
    ("ok-fresh-instance", Ok(), "OK"),
    ("counters-zero", Counters((0, 0, 0, 0, 0, 0)), "OK 0:0 1:0 2:0 3:0 4:0 5:0"),
    ("counters-example", Counters((-200, 0, 0, 0, 0, 0)), "OK 0:-200 1:0 2:0 3:0 4:0 5:0"),
    (
        "counters-each",
        Counters((1, -2, 30, -400, 5000, -60000)),
        "OK 0:1 1:-2 2:30 3:-400 4:5000 5:-60000",
    ),
    (
        "counters-int64",
        Counters((2**63 - 1, -(2**63), 0, 0, 0, 0)),
        "OK 0:9223372036854775807 1:-9223372036854775808 2:0 3:0 4:0 5:0",
    ),
    (
        "err-example",
        Error("column 9: unit must be one of H, D, S, U, got 'T'"),
        "ERR column 9: unit must be one of H, D, S, U, got 'T'",
    ),
    ("err-no-column", Error("robot did not answer"), "ERR robot did not answer"),
]


@pytest.mark.parametrize(
    ("reply", "line"), [(r, line) for _, r, line in FORMATTED], ids=[i for i, _, _ in FORMATTED]
)
def test_format_reply(reply: Reply, line: str) -> None:
    assert format_reply(reply) == line


@pytest.mark.parametrize(
    ("reply", "line"), [(r, line) for _, r, line in FORMATTED], ids=[i for i, _, _ in FORMATTED]
)
def test_parse_reply(reply: Reply, line: str) -> None:
    assert parse_reply(line) == reply


def test_counters_need_six_values() -> None:
    with pytest.raises(ValueError, match="6 counters needed, got 5"):
        format_reply(Counters((0, 0, 0, 0, 0)))
    with pytest.raises(ValueError, match="6 counters needed, got 7"):
        format_reply(Counters((0, 0, 0, 0, 0, 0, 0)))


NOT_REPLIES: list[tuple[str, str]] = [
    ("empty", ""),
    ("lower-ok", "ok"),
    ("ok-space", "OK "),
    ("space-ok", " OK"),
    ("ok-newline", "OK\n"),
    ("ok-crlf", "OK\r"),
    ("err-alone", "ERR"),
    ("err-no-space", "ERRx"),
    ("lower-err", "err column 1: x"),
    ("five-counters", "OK 0:0 1:0 2:0 3:0 4:0"),
    ("seven-counters", "OK 0:0 1:0 2:0 3:0 4:0 5:0 6:0"),
    ("wrong-order", "OK 1:0 0:0 2:0 3:0 4:0 5:0"),
    ("plus-sign", "OK 0:+1 1:0 2:0 3:0 4:0 5:0"),
    ("fraction", "OK 0:1.5 1:0 2:0 3:0 4:0 5:0"),
    ("missing-number", "OK 0: 1:0 2:0 3:0 4:0 5:0"),
    ("space-in-pair", "OK 0: 1 1:0 2:0 3:0 4:0 5:0"),
    ("double-space", "OK  0:0 1:0 2:0 3:0 4:0 5:0"),
    ("trailing-space", "OK 0:0 1:0 2:0 3:0 4:0 5:0 "),
    ("tab", "OK\t0:0 1:0 2:0 3:0 4:0 5:0"),
    ("non-ascii-digit", "OK 0:\u0663 1:0 2:0 3:0 4:0 5:0"),
    ("fullwidth-digit", "OK 0:\uff11 1:0 2:0 3:0 4:0 5:0"),
    ("twenty-digits", "OK 0:" + "1" * 20 + " 1:0 2:0 3:0 4:0 5:0"),
    ("command", "C!W!0,L,H,1,1"),
]


@pytest.mark.parametrize("line", [line for _, line in NOT_REPLIES], ids=[i for i, _ in NOT_REPLIES])
def test_parse_reply_rejects_non_replies(line: str) -> None:
    with pytest.raises(ProtocolError) as info:
        parse_reply(line)
    assert info.value.column is None
    assert str(info.value) == f"not a reply line: {line!r}"


def test_parse_reply_quotes_a_long_non_reply_short() -> None:
    with pytest.raises(ProtocolError) as info:
        parse_reply("x" * 500)
    assert str(info.value) == f"not a reply line: {'x' * 80!r}"


def test_parse_reply_rejects_a_counter_with_thousands_of_digits() -> None:
    # No counter gets near this; a broken peer must still give a ProtocolError.
    line = "OK 0:" + "9" * 5000 + " 1:0 2:0 3:0 4:0 5:0"
    with pytest.raises(ProtocolError) as info:
        parse_reply(line)
    assert str(info.value) == f"not a reply line: {line[:80]!r}"


counters = st.builds(
    lambda values: Counters(tuple(values)),
    st.lists(st.integers(-(2**63), 2**63 - 1), min_size=6, max_size=6),
)
replies = st.one_of(st.just(OK), counters, st.text().map(Error))


@settings(max_examples=300, deadline=None)
@given(replies)
def test_reply_round_trip(reply: Reply) -> None:
    assert parse_reply(format_reply(reply)) == reply


@settings(max_examples=300, deadline=None)
@given(st.text())
def test_parse_reply_gives_a_reply_or_a_protocol_error(line: str) -> None:
    try:
        reply = parse_reply(line)
    except ProtocolError as error:
        assert str(error).startswith("not a reply line: ")
    else:
        assert parse_reply(format_reply(reply)) == reply
