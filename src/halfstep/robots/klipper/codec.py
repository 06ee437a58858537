"""Klipper's wire format: blocks, CRC, VLQ integers, messages, the data dictionary.

Written from Klipper's published protocol description (docs/Protocol.md in
the Klipper repository); no Klipper code is used. Pure functions and data:
no I/O, no clock, so the driver and the tests' fake MCU share it.

A block on the wire::

    <len> <0x10 | seq> <payload, 0..59 bytes> <crc16 hi> <crc16 lo> <0x7e>

``len`` counts the whole block (5..64 bytes); ``seq`` is 4 bits; the CRC is
CRC-16/MCRF4XX (the reflected CCITT polynomial 0x8408, initial value 0xffff,
no final xor) over ``len``, ``seq`` and the payload. The payload is a string
of messages; each is a VLQ message id followed by its parameters, VLQ
integers or length-prefixed byte strings, as the message's format string in
the data dictionary says. Only two ids are fixed: ``identify_response`` = 0
and ``identify`` = 1; every other id comes from the MCU's data dictionary
(zlib-compressed JSON, downloaded with ``identify``).

Integers are Klipper's signed VLQ: 7 bits a byte, most significant first,
0x80 on every byte but the last; the first byte's bits 0x60 both set mean a
negative number (sign-extend from bit 5). -32..95 fit in one byte,
-2**31..2**32-1 in five.
"""

from __future__ import annotations

import json
import re
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from halfstep.errors import HalfstepError

BLOCK_MIN = 5
BLOCK_MAX = 64
PAYLOAD_MAX = BLOCK_MAX - BLOCK_MIN  # 59
SEQ_MASK = 0x0F
SEQ_DEST = 0x10
SYNC = 0x7E

IDENTIFY_RESPONSE_ID = 0
IDENTIFY_ID = 1
IDENTIFY_FORMAT = "identify offset=%u count=%c"
IDENTIFY_RESPONSE_FORMAT = "identify_response offset=%u data=%.*s"


class CodecError(HalfstepError):
    """Bytes or values that do not follow the protocol; the message says which."""


# -- CRC ---------------------------------------------------------------------


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/MCRF4XX of ``data`` (check value: ``b"123456789"`` gives 0x6f91)."""
    crc = 0xFFFF
    table = _CRC_TABLE
    for byte in data:
        crc = (crc >> 8) ^ table[(crc ^ byte) & 0xFF]
    return crc


# -- integers ------------------------------------------------------------------

VLQ_MIN = -(1 << 31)
VLQ_MAX = (1 << 32) - 1


def encode_vlq(out: bytearray, value: int) -> None:
    """Append ``value`` (-2**31 .. 2**32-1) in Klipper's signed VLQ."""
    if not VLQ_MIN <= value <= VLQ_MAX:
        raise CodecError(f"{value} does not fit in a 32-bit parameter")
    if value >= 1 << 31:
        value -= 1 << 32  # the MCU sees the same 32 bits either way
    if not -(1 << 26) <= value < 3 << 26:
        out.append(((value >> 28) & 0x7F) | 0x80)
    if not -(1 << 19) <= value < 3 << 19:
        out.append(((value >> 21) & 0x7F) | 0x80)
    if not -(1 << 12) <= value < 3 << 12:
        out.append(((value >> 14) & 0x7F) | 0x80)
    if not -(1 << 5) <= value < 3 << 5:
        out.append(((value >> 7) & 0x7F) | 0x80)
    out.append(value & 0x7F)


def decode_vlq(data: bytes | bytearray | memoryview, pos: int) -> tuple[int, int]:
    """The VLQ integer at ``pos`` and the position after it."""
    try:
        byte = data[pos]
        pos += 1
        value = byte & 0x7F
        if byte & 0x60 == 0x60:
            value |= -0x20
        for _ in range(4):
            if not byte & 0x80:
                return value, pos
            byte = data[pos]
            pos += 1
            value = (value << 7) | (byte & 0x7F)
    except IndexError:
        raise CodecError("a message ends inside an integer") from None
    if byte & 0x80:
        raise CodecError("an integer longer than five bytes")
    return value, pos


# -- messages ------------------------------------------------------------------

# How each printf-style conversion maps the received 32 bits to a value.
_INT_TYPES: dict[str, tuple[int, bool]] = {  # bits, signed
    "%u": (32, False),
    "%i": (32, True),
    "%hu": (16, False),
    "%hi": (16, True),
    "%c": (8, False),
}
_BYTES_TYPES = ("%.*s", "%*s")
_PARAM = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)=(%[a-z.*]+)")


def _narrow(value: int, bits: int, signed: bool) -> int:
    value &= (1 << bits) - 1
    if signed and value >= 1 << (bits - 1):
        value -= 1 << bits
    return value


@dataclass(frozen=True, slots=True)
class MessageFormat:
    """One command or response: its id, name and typed parameters."""

    msgid: int
    format: str
    name: str
    params: tuple[tuple[str, str], ...]  # (name, conversion)

    @classmethod
    def parse(cls, msgid: int, text: str) -> MessageFormat:
        parts = text.split()
        if not parts:
            raise CodecError("an empty message format")
        params = []
        for part in parts[1:]:
            match = _PARAM.fullmatch(part)
            if match is None or (
                match.group(2) not in _INT_TYPES and match.group(2) not in _BYTES_TYPES
            ):
                raise CodecError(f"message format {text!r}: cannot read {part!r}")
            params.append((match.group(1), match.group(2)))
        return cls(msgid, text, parts[0], tuple(params))

    def encode(self, out: bytearray, values: Mapping[str, int | bytes]) -> None:
        """Append this message with ``values`` (by parameter name)."""
        encode_vlq(out, self.msgid)
        for name, kind in self.params:
            try:
                value = values[name]
            except KeyError:
                raise CodecError(f"{self.name}: no value for {name}") from None
            if kind in _BYTES_TYPES:
                if not isinstance(value, bytes | bytearray):
                    raise CodecError(f"{self.name}: {name} must be bytes")
                encode_vlq(out, len(value))
                out += value
            else:
                if isinstance(value, bytes | bytearray | bool):
                    raise CodecError(f"{self.name}: {name} must be an integer")
                encode_vlq(out, value)
        if len(values) != len(self.params):
            extra = sorted(set(values) - {name for name, _ in self.params})
            raise CodecError(f"{self.name}: no parameter {', '.join(extra)}")

    def decode(
        self, data: bytes | bytearray | memoryview, pos: int
    ) -> tuple[dict[str, int | bytes], int]:
        """The parameters after this message's id at ``pos``, and the position after."""
        values: dict[str, int | bytes] = {}
        for name, kind in self.params:
            if kind in _BYTES_TYPES:
                length, pos = decode_vlq(data, pos)
                if length < 0 or pos + length > len(data):
                    raise CodecError(f"{self.name}: {name} runs past the block")
                values[name] = bytes(data[pos : pos + length])
                pos += length
            else:
                raw, pos = decode_vlq(data, pos)
                bits, signed = _INT_TYPES[kind]
                values[name] = _narrow(raw, bits, signed)
        return values, pos


IDENTIFY = MessageFormat.parse(IDENTIFY_ID, IDENTIFY_FORMAT)
IDENTIFY_RESPONSE = MessageFormat.parse(IDENTIFY_RESPONSE_ID, IDENTIFY_RESPONSE_FORMAT)


@dataclass(frozen=True, slots=True)
class Message:
    """A decoded message: its name and parameters."""

    name: str
    params: dict[str, int | bytes]

    def int(self, key: str) -> int:
        value = self.params[key]
        if not isinstance(value, int):
            raise CodecError(f"{self.name}: {key} is not an integer")
        return value

    def bytes(self, key: str) -> bytes:
        value = self.params[key]
        if not isinstance(value, bytes):
            raise CodecError(f"{self.name}: {key} is not a byte string")
        return value


# -- the data dictionary --------------------------------------------------------


def _enum_values(raw: Mapping[str, Any]) -> dict[str, int]:
    """Expand one enumeration: plain names, and ranges ``"PA0": [start, count]``."""
    values: dict[str, int] = {}
    for name, value in raw.items():
        if isinstance(value, int):
            values[str(name)] = value
            continue
        start, count = int(value[0]), int(value[1])
        root = str(name).rstrip("0123456789")
        first = int(str(name)[len(root) :] or 0)
        for index in range(count):
            values[f"{root}{first + index}"] = start + index
    return values


@dataclass(slots=True)
class Dictionary:
    """What an MCU says it understands: messages, enumerations, constants."""

    commands: dict[str, MessageFormat] = field(default_factory=dict)  # by name
    responses: dict[int, MessageFormat] = field(default_factory=dict)  # by id
    enumerations: dict[str, dict[str, int]] = field(default_factory=dict)
    constants: dict[str, int | str] = field(default_factory=dict)
    version: str = ""
    raw: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_json(cls, data: bytes) -> Dictionary:
        """Read the dictionary from ``identify``'s data (zlib JSON, or plain JSON)."""
        try:
            text = zlib.decompress(data)
        except zlib.error:
            text = data
        try:
            raw = json.loads(text)
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise CodecError(f"the data dictionary is not JSON: {error}") from None
        if not isinstance(raw, dict):
            raise CodecError("the data dictionary is not a JSON object")
        result = cls(raw=raw, version=str(raw.get("version", "")))
        try:
            for text_format, msgid in raw.get("commands", {}).items():
                message = MessageFormat.parse(int(msgid), text_format)
                result.commands[message.name] = message
            for text_format, msgid in raw.get("responses", {}).items():
                result.responses[int(msgid)] = MessageFormat.parse(int(msgid), text_format)
            for text_format, msgid in raw.get("output", {}).items():
                # printf-style debug output: decoded by parameter types in order
                result.responses[int(msgid)] = _output_format(int(msgid), text_format)
            for name, values in raw.get("enumerations", {}).items():
                result.enumerations[name] = _enum_values(values)
            for name, value in raw.get("config", {}).items():
                result.constants[name] = value if isinstance(value, int) else str(value)
        except (AttributeError, TypeError, ValueError, IndexError) as error:
            raise CodecError(f"the data dictionary is malformed: {error}") from None
        result.responses.setdefault(IDENTIFY_RESPONSE_ID, IDENTIFY_RESPONSE)
        return result

    def command(self, name: str) -> MessageFormat:
        try:
            return self.commands[name]
        except KeyError:
            raise CodecError(f"the MCU has no command {name!r}") from None

    def has(self, name: str) -> bool:
        return name in self.commands

    def constant(self, name: str) -> int | str | None:
        return self.constants.get(name)

    def enum(self, kind: str, name: str) -> int | None:
        return self.enumerations.get(kind, {}).get(name)

    def pins(self) -> dict[str, int]:
        return self.enumerations.get("pin", {})

    def static_string(self, number: int) -> str:
        for text, value in self.enumerations.get("static_string_id", {}).items():
            if value == number:
                return text
        return f"static string {number}"

    def decode(self, payload: bytes | bytearray | memoryview) -> list[Message]:
        """Every message in a block's payload."""
        messages = []
        pos = 0
        while pos < len(payload):
            msgid, pos = decode_vlq(payload, pos)
            message_format = self.responses.get(msgid)
            if message_format is None:
                raise CodecError(f"unknown message id {msgid}")
            params, pos = message_format.decode(payload, pos)
            messages.append(Message(message_format.name, params))
        return messages


def _output_format(msgid: int, text: str) -> MessageFormat:
    kinds = re.findall(r"%(?:hu|hi|u|i|c|\.\*s|\*s)", text)
    params = tuple((f"arg{index}", kind) for index, kind in enumerate(kinds))
    return MessageFormat(msgid, text, "#output", params)


def encode_message(message_format: MessageFormat, **values: int | bytes) -> bytes:
    out = bytearray()
    message_format.encode(out, values)
    return bytes(out)


# -- blocks ----------------------------------------------------------------------


def encode_block(seq: int, payload: bytes | bytearray) -> bytes:
    """One block carrying ``payload`` with sequence number ``seq`` (mod 16)."""
    if len(payload) > PAYLOAD_MAX:
        raise CodecError(f"a payload of {len(payload)} bytes (at most {PAYLOAD_MAX})")
    block = bytearray((len(payload) + BLOCK_MIN, SEQ_DEST | (seq & SEQ_MASK)))
    block += payload
    crc = crc16(block)
    block += bytes((crc >> 8, crc & 0xFF, SYNC))
    return bytes(block)


@dataclass(frozen=True, slots=True)
class Block:
    seq: int  # 4 bits
    payload: bytes


class Deframer:
    """Splits a byte stream into good blocks; skips what is not one.

    A bad block (length out of range, wrong sequence bits, CRC or sync) is
    dropped up to the next sync byte, as the protocol's receivers do; the
    count of dropped stretches is kept in ``errors``.
    """

    def __init__(self) -> None:
        self._buffer = bytearray()
        self.errors = 0

    def feed(self, data: bytes | bytearray) -> list[Block]:
        buffer = self._buffer
        buffer += data
        blocks = []
        while buffer:
            if buffer[0] == SYNC:  # an optional leading sync byte
                del buffer[0]
                continue
            length = buffer[0]
            if not BLOCK_MIN <= length <= BLOCK_MAX or (
                len(buffer) >= 2 and buffer[1] & ~SEQ_MASK != SEQ_DEST
            ):
                self._skip()
                continue
            if len(buffer) < length:
                break
            crc = crc16(buffer[: length - 3])
            if (
                buffer[length - 1] != SYNC
                or buffer[length - 3] != crc >> 8
                or buffer[length - 2] != crc & 0xFF
            ):
                self._skip()
                continue
            blocks.append(Block(buffer[1] & SEQ_MASK, bytes(buffer[2 : length - 3])))
            del buffer[:length]
        return blocks

    def _skip(self) -> None:
        self.errors += 1
        index = self._buffer.find(SYNC)
        if index < 0:
            self._buffer.clear()
        else:
            del self._buffer[: index + 1]

    def clear(self) -> None:
        self._buffer.clear()


def pack_messages(messages: Iterable[bytes]) -> list[bytes]:
    """Group encoded messages into as few payloads as fit in blocks, in order."""
    payloads: list[bytes] = []
    current = bytearray()
    for message in messages:
        if len(message) > PAYLOAD_MAX:
            raise CodecError(f"a message of {len(message)} bytes does not fit in a block")
        if len(current) + len(message) > PAYLOAD_MAX:
            payloads.append(bytes(current))
            current = bytearray()
        current += message
    if current:
        payloads.append(bytes(current))
    return payloads


def build_dictionary_json(
    commands: Mapping[str, int],
    responses: Mapping[str, int],
    *,
    enumerations: Mapping[str, Mapping[str, Any]] | None = None,
    constants: Mapping[str, int | str] | None = None,
    version: str = "",
) -> bytes:
    """A compressed data dictionary, as an MCU serves it (used by the fake MCU)."""
    data = {
        "commands": dict(commands),
        "responses": dict(responses),
        "enumerations": {k: dict(v) for k, v in (enumerations or {}).items()},
        "config": dict(constants or {}),
        "version": version,
        "app": "halfstep-fake-mcu",
    }
    return zlib.compress(json.dumps(data, sort_keys=True).encode())
