"""``halfstep simulate``: a script run in virtual time (docs/simulate.md).

The script has one ``<seconds> <command>`` per line, times non-decreasing; blank
lines are skipped and ``#`` starts a comment. The whole script is read and
checked first, so a malformed line stops the run before any reply is printed.
Then each command is applied at its instant, as fast as the machine allows, and
each reply printed as ``<seconds with 6 decimals> <reply>``.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from decimal import Decimal

from halfstep.cli.trace import tracer
from halfstep.engine.engine import Engine
from halfstep.engine.session import respond
from halfstep.errors import HalfstepError
from halfstep.protocol.arm import ArmSpec, format_seconds, seconds_to_ns
from halfstep.protocol.replies import format_reply

_SECONDS = re.compile(r"[0-9]+(?:\.[0-9]*)?|\.[0-9]+")


class ScriptError(HalfstepError):
    """A script line that is not ``<seconds> <command>``; names its line number."""


@dataclass(frozen=True, slots=True)
class ScriptLine:
    number: int
    t_ns: int
    command: str


def parse_seconds(text: str) -> int | None:
    """A plain decimal number of seconds as nanoseconds, or ``None``."""
    if not _SECONDS.fullmatch(text):
        return None
    return seconds_to_ns(Decimal(text))


def read_script(lines: Iterable[str], name: str = "<stdin>") -> list[ScriptLine]:
    """Check every line of a script; raise ``ScriptError`` at the first bad one."""
    script: list[ScriptLine] = []
    last_ns = 0
    for number, raw in enumerate(lines, start=1):
        text = raw.split("#", 1)[0].strip()
        if not text:
            continue
        parts = text.split(None, 1)
        if len(parts) < 2:
            raise ScriptError(f"{name}:{number}: expected '<seconds> <command>', got {text!r}")
        t_ns = parse_seconds(parts[0])
        if t_ns is None:
            raise ScriptError(
                f"{name}:{number}: time must be plain decimal seconds (like 0.25), got {parts[0]!r}"
            )
        if t_ns < last_ns:
            raise ScriptError(
                f"{name}:{number}: time {parts[0]} is earlier than the line before "
                f"({format_seconds(last_ns)}); times must not decrease"
            )
        last_ns = t_ns
        script.append(ScriptLine(number, t_ns, parts[1]))
    return script


def run_script(
    script: list[ScriptLine],
    arm: ArmSpec,
    write: Callable[[str], object],
    *,
    trace: bool = False,
    until_ns: int | None = None,
) -> Engine:
    """Apply each line at its instant and write the replies; return the engine."""
    engine = Engine(arm, listener=tracer(arm, write) if trace else None)
    for line in script:
        reply = respond(engine, line.command, line.t_ns)
        write(f"{format_seconds(line.t_ns)} {format_reply(reply)}\n")
    if until_ns is not None and until_ns > engine.now_ns:
        engine.advance(until_ns)
    return engine
