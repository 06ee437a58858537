"""``halfstep check``: a lint for command files (docs/check.md).

One verdict per non-blank line, with its line number: ``3: OK C!W!0,L,D,40,1``
(the canonical form the backend reads) or ``4: ERR column 9: ...``. The same
framing as the wire applies: ``\\r\\n`` endings are fine, blank lines are
skipped, a line over the limit is an error.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from halfstep.errors import ProtocolError
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.formatter import format_command
from halfstep.protocol.parser import MAX_LINE_BYTES, parse


def check_lines(
    lines: Iterable[bytes], arm: ArmSpec, write: Callable[[str], object], *, errors_only: bool
) -> int:
    """Write a verdict per line; return how many lines are invalid."""
    invalid = 0
    for number, raw in enumerate(lines, start=1):
        line = raw[:-1] if raw.endswith(b"\n") else raw
        if line.endswith(b"\r"):
            line = line[:-1]
        if not line:
            continue
        try:
            if len(line) > MAX_LINE_BYTES:
                raise ProtocolError(f"line is longer than {MAX_LINE_BYTES} bytes")
            command = parse(line.decode("latin-1"), arm)
        except ProtocolError as error:
            invalid += 1
            write(f"{number}: ERR {error}\n")
            continue
        if not errors_only:
            write(f"{number}: OK {format_command(command)}\n")
    return invalid
