"""Klipper's wire format (src/halfstep/robots/klipper/codec.py), against published vectors."""

from __future__ import annotations

import zlib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from halfstep.robots.klipper.codec import (
    IDENTIFY,
    Block,
    CodecError,
    Deframer,
    Dictionary,
    MessageFormat,
    build_dictionary_json,
    crc16,
    decode_vlq,
    encode_block,
    encode_vlq,
    pack_messages,
)


def test_crc_check_value_of_crc16_mcrf4xx() -> None:
    # The catalogue's check value for CRC-16/MCRF4XX.
    assert crc16(b"123456789") == 0x6F91
    assert crc16(b"") == 0xFFFF


@pytest.mark.parametrize(
    ("low", "high", "size"),
    [
        (-32, 95, 1),
        (-4096, 12287, 2),
        (-524288, 1572863, 3),
        (-67108864, 201326591, 4),
        (-2147483648, 4294967295, 5),
    ],
)
def test_vlq_sizes_follow_the_protocol_table(low: int, high: int, size: int) -> None:
    # Values of 2**31 and above go out as the negative number with the same
    # 32 bits (the MCU reads 32 bits either way), which is never longer.
    for value in (low, min(high, 2**31 - 1)):
        out = bytearray()
        encode_vlq(out, value)
        assert len(out) == size, value
    for value in (low - 1, high + 1):
        if -(2**31) <= value <= 2**31 - 1:
            out = bytearray()
            encode_vlq(out, value)
            assert len(out) == size + 1, value


def test_vlq_known_bytes() -> None:
    cases = {0: b"\x00", 1: b"\x01", 95: b"\x5f", -1: b"\x7f", -32: b"\x60", 96: b"\x80\x60"}
    for value, expected in cases.items():
        out = bytearray()
        encode_vlq(out, value)
        assert bytes(out) == expected, value
        assert decode_vlq(expected, 0) == (value, len(expected))


@given(st.integers(min_value=-(2**31), max_value=2**31 - 1))
def test_vlq_round_trip_signed(value: int) -> None:
    out = bytearray()
    encode_vlq(out, value)
    assert decode_vlq(out, 0) == (value, len(out))


@given(st.integers(min_value=0, max_value=2**32 - 1))
def test_vlq_unsigned_keeps_its_32_bits(value: int) -> None:
    message = MessageFormat.parse(5, "clock clock=%u")
    out = bytearray()
    message.encode(out, {"clock": value})
    msgid, pos = decode_vlq(out, 0)
    assert msgid == 5
    assert message.decode(out, pos)[0] == {"clock": value}


def test_vlq_refuses_what_does_not_fit() -> None:
    with pytest.raises(CodecError):
        encode_vlq(bytearray(), 2**32)
    with pytest.raises(CodecError):
        encode_vlq(bytearray(), -(2**31) - 1)
    with pytest.raises(CodecError):
        decode_vlq(b"\x81", 0)  # ends inside an integer


def test_narrow_types_wrap_as_the_mcu_reads_them() -> None:
    message = MessageFormat.parse(9, "queue_step oid=%c interval=%u count=%hu add=%hi")
    out = bytearray()
    message.encode(out, {"oid": 3, "interval": 1000, "count": 70000, "add": -2})
    _, pos = decode_vlq(out, 0)
    values, _ = message.decode(out, pos)
    # 70000 in 16 bits: the firmware makes 4464 steps (the host must split).
    assert values == {"oid": 3, "interval": 1000, "count": 4464, "add": -2}


def test_identify_message_bytes() -> None:
    out = bytearray()
    IDENTIFY.encode(out, {"offset": 0, "count": 40})
    assert bytes(out) == b"\x01\x00\x28"


def test_block_layout() -> None:
    block = encode_block(3, b"\x01\x00\x28")
    assert block[0] == 8  # whole block
    assert block[1] == 0x13
    assert block[-1] == 0x7E
    crc = crc16(block[:-3])
    assert block[-3:-1] == bytes((crc >> 8, crc & 0xFF))
    assert Deframer().feed(block) == [Block(3, b"\x01\x00\x28")]


def test_empty_block_is_an_ack() -> None:
    assert len(encode_block(5, b"")) == 5
    assert Deframer().feed(encode_block(5, b"")) == [Block(5, b"")]


def test_deframer_skips_corruption_and_finds_the_next_block() -> None:
    good = encode_block(1, b"\x10\x20")
    bad = bytearray(encode_block(2, b"\x30\x40"))
    bad[2] ^= 0xFF
    deframer = Deframer()
    blocks = deframer.feed(b"\x00\xff" + bytes(bad) + good)
    assert blocks == [Block(1, b"\x10\x20")]
    assert deframer.errors >= 1


def test_deframer_takes_blocks_split_anywhere() -> None:
    stream = encode_block(1, b"abc") + encode_block(2, b"") + encode_block(3, b"x" * 59)
    deframer = Deframer()
    blocks = []
    for index in range(len(stream)):
        blocks += deframer.feed(stream[index : index + 1])
    assert [b.seq for b in blocks] == [1, 2, 3]
    assert blocks[2].payload == b"x" * 59
    assert deframer.errors == 0


def test_payload_limit() -> None:
    with pytest.raises(CodecError):
        encode_block(0, b"x" * 60)
    payloads = pack_messages([b"a" * 30, b"b" * 30, b"c" * 29])
    assert payloads == [b"a" * 30, b"b" * 30 + b"c" * 29]


def test_dictionary_from_identify_data() -> None:
    data = build_dictionary_json(
        {"identify offset=%u count=%c": 1, "get_clock": 7, "queue_step oid=%c count=%hu": -3},
        {"identify_response offset=%u data=%.*s": 0, "clock clock=%u": 8},
        enumerations={"pin": {"PA0": [0, 3], "led": 17}, "static_string_id": {"Boom": 2}},
        constants={"CLOCK_FREQ": 16000000, "MCU": "fake"},
        version="v1",
    )
    dictionary = Dictionary.from_json(data)
    assert dictionary.command("get_clock").msgid == 7
    assert dictionary.command("queue_step").msgid == -3  # ids may be negative
    assert dictionary.pins() == {"PA0": 0, "PA1": 1, "PA2": 2, "led": 17}
    assert dictionary.constant("CLOCK_FREQ") == 16000000
    assert dictionary.static_string(2) == "Boom"
    out = bytearray()
    encode_vlq(out, 8)
    encode_vlq(out, 123456)
    (message,) = dictionary.decode(out)
    assert message.name == "clock"
    assert message.int("clock") == 123456
    with pytest.raises(CodecError):
        dictionary.command("nope")


def test_dictionary_refuses_garbage() -> None:
    with pytest.raises(CodecError):
        Dictionary.from_json(zlib.compress(b"not json"))
    with pytest.raises(CodecError):
        Dictionary.from_json(zlib.compress(b"[1, 2]"))


def test_bytes_parameters() -> None:
    message = MessageFormat.parse(0, "identify_response offset=%u data=%.*s")
    out = bytearray()
    message.encode(out, {"offset": 40, "data": b"\x00\x7e\xff"})
    _, pos = decode_vlq(out, 0)
    assert message.decode(out, pos) == ({"offset": 40, "data": b"\x00\x7e\xff"}, len(out))
    with pytest.raises(CodecError):
        message.decode(out[:-1], pos)
