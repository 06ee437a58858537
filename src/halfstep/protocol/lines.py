"""The line reader: bytes in, command lines out (docs/protocol.md, section 1).

How this works: bytes are buffered until a newline. A ``\\r`` right before it
is dropped; blank lines vanish. A line longer than the limit is reported once,
as soon as it is known to be too long, and its bytes are thrown away up to the
next newline (all but its first few, ``Overlong.head``). The buffer never
holds more than ``max_line_bytes + 1`` bytes (the extra one is a possible
``\\r``), whatever arrives.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from halfstep.protocol.parser import MAX_LINE_BYTES, OVERLONG_MESSAGE

# How many of an over-long line's first bytes are kept (``Overlong.head``):
# enough to tell an ``AUTH`` line (the word, then a space or a tab).
HEAD_BYTES = 8


@dataclass(frozen=True, slots=True)
class Overlong:
    """Stands for a line that was longer than the limit; it gets one ``ERR``.

    ``head``: the line's first ``HEAD_BYTES`` bytes (what the TCP port's
    ``AUTH`` gate looks at); not part of its equality.
    """

    limit: int = MAX_LINE_BYTES
    head: bytes = field(default=b"", compare=False)

    @property
    def message(self) -> str:
        if self.limit == MAX_LINE_BYTES:
            return OVERLONG_MESSAGE
        return f"line is longer than {self.limit} bytes; it was discarded up to its newline"


class LineReader:
    """Splits a byte stream into lines, with bounded memory."""

    def __init__(self, max_line_bytes: int = MAX_LINE_BYTES) -> None:
        self._limit = max_line_bytes
        self._buffer = bytearray()
        self._discarding = False

    @property
    def buffered(self) -> int:
        """Bytes held for an unfinished line."""
        return len(self._buffer)

    def feed(self, data: bytes) -> list[bytes | Overlong]:
        """Take the next bytes; return the complete lines they finish, in order."""
        out: list[bytes | Overlong] = []
        start = 0
        while True:
            newline = data.find(b"\n", start)
            if newline == -1:
                self._keep(data, start, out)
                return out
            if self._discarding:
                self._discarding = False
            else:
                line = data[start:newline]
                if self._buffer:
                    line = bytes(self._buffer) + line
                    self._buffer.clear()
                if line.endswith(b"\r"):
                    line = line[:-1]
                if len(line) > self._limit:
                    out.append(Overlong(self._limit, line[:HEAD_BYTES]))
                elif line:
                    out.append(line)
            start = newline + 1

    def _keep(self, data: bytes, start: int, out: list[bytes | Overlong]) -> None:
        if self._discarding or start == len(data):
            return
        if len(self._buffer) + len(data) - start > self._limit + 1:
            head = bytes(self._buffer[:HEAD_BYTES])
            head += data[start : start + HEAD_BYTES - len(head)]
            out.append(Overlong(self._limit, head))
            self._buffer.clear()
            self._discarding = True
        else:
            self._buffer += data[start:]
