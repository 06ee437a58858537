"""Messages between the server and its step process: framed pickles.

Each message is a 4-byte big-endian length and a pickle. ``FrameReader`` is
sans-I/O: bytes in, messages out, so both ends can read without ever
blocking (the server from its event loop, the child between steps).
"""

from __future__ import annotations

import pickle
import struct
from typing import Any

_HEADER = struct.Struct("!I")
# No message comes near this (a turn of plan changes is a few kB): a larger
# length means the stream is corrupt.
MAX_FRAME_BYTES = 64 * 1024 * 1024


class WireError(Exception):
    """The stream does not hold messages as this module writes them."""


def frame(message: Any) -> bytes:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    return _HEADER.pack(len(data)) + data


class FrameReader:
    """Bytes in, whole messages out."""

    def __init__(self) -> None:
        self._buffer = bytearray()

    def feed(self, data: bytes) -> list[Any]:
        buffer = self._buffer
        buffer += data
        messages: list[Any] = []
        start = 0
        while len(buffer) - start >= _HEADER.size:
            (length,) = _HEADER.unpack_from(buffer, start)
            if length > MAX_FRAME_BYTES:
                raise WireError(f"a frame of {length} bytes")
            end = start + _HEADER.size + length
            if len(buffer) < end:
                break
            messages.append(pickle.loads(bytes(buffer[start + _HEADER.size : end])))
            start = end
        del buffer[:start]
        return messages
