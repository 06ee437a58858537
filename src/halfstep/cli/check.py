"""``halfstep check``: a lint for command files (docs/check.md).

One verdict per non-blank line, with its line number: ``3: OK C!W!0,L,D,40,1``
(the canonical form the backend reads) or ``4: ERR column 9: ...``. The same
framing as the wire applies: ``\\r\\n`` endings are fine, blank lines are
skipped, a line over the limit is an error.

With ``--script`` the file is a timed script, simulate's and play's
``<seconds> <command>`` lines (comments and blank lines skipped): each line's
time and command are checked, times must not decrease, and a verdict reads
``2: OK 0.100000 I!!``; a column counts from the start of the line. Without
it, a line that looks timed gets a hint on stderr, once.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterable
from typing import TextIO

from halfstep.cli.common import (
    EXIT_INVALID,
    EXIT_OK,
    add_config_option,
    say_reading_stdin,
    subparser,
)
from halfstep.config import load_config
from halfstep.errors import HalfstepError, ProtocolError
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.formatter import format_command
from halfstep.protocol.parser import parse

TIMED_HINT = (
    "line {number} looks like a line of a timed script ('<seconds> <command>'): "
    "'halfstep check --script' checks those, 'halfstep simulate' runs them"
)


def check_lines(
    lines: Iterable[bytes],
    arm: ArmSpec,
    write: Callable[[str], object],
    *,
    errors_only: bool,
    notes: TextIO | None = None,
) -> int:
    """Write a verdict per line; return how many lines are invalid.

    The first invalid line that looks timed gets ``TIMED_HINT`` on ``notes``.
    """
    invalid = 0
    hinted = notes is None
    for number, raw in enumerate(lines, start=1):
        line = raw[:-1] if raw.endswith(b"\n") else raw
        if line.endswith(b"\r"):
            line = line[:-1]
        if not line:
            continue
        text = line.decode("latin-1")
        valid, said = _verdict(text, arm)
        if valid:
            if not errors_only:
                write(f"{number}: OK {said}\n")
            continue
        invalid += 1
        write(f"{number}: {said}\n")
        if not hinted and notes is not None:
            from halfstep.cli.simulate import looks_timed  # only now: check starts light

            if looks_timed(text):
                hinted = True
                print(f"halfstep: {TIMED_HINT.format(number=number)}", file=notes)
    return invalid


def _verdict(text: str, arm: ArmSpec, offset: int = 0) -> tuple[bool, str]:
    """Whether a line is valid, and what check says of it: its canonical form,
    or ``ERR ...`` (a column counted ``offset`` characters further, as the
    line was written)."""
    word = _word(text)
    if word is not None:  # STATUS or HOME: a word of the server (protocol.md 1.4)
        return not word.startswith("ERR "), word
    try:
        command = parse(text, arm)
    except ProtocolError as error:
        if error.column is not None and offset:
            error = ProtocolError(error.message, error.column + offset)
        return False, f"ERR {error}"
    return True, format_command(command)


def _word(text: str) -> str | None:
    """A server word's canonical form, or ``ERR ...`` for a malformed one;
    ``None`` for a line of the seed's language."""
    from halfstep.protocol.replies import Error
    from halfstep.protocol.words import format_word, word_of

    word = word_of(text)
    if word is None:
        return None
    if isinstance(word, Error):
        return f"ERR {word.message}"
    return format_word(word)


def check_script(
    lines: Iterable[bytes], arm: ArmSpec, write: Callable[[str], object], *, errors_only: bool
) -> int:
    """``--script``: a verdict per timed line (see the module); return how many are invalid."""
    from halfstep.cli.simulate import split_script_line
    from halfstep.protocol.arm import format_seconds

    invalid = 0
    last_ns = 0
    for number, raw in enumerate(lines, start=1):
        try:
            timed = split_script_line(raw.decode("latin-1"), last_ns)
        except ValueError as error:
            invalid += 1
            write(f"{number}: ERR {error}\n")
            continue
        if timed is None:
            continue
        last_ns = timed.t_ns
        valid, said = _verdict(timed.command, arm, timed.offset)
        if not valid:
            invalid += 1
            write(f"{number}: {said}\n")
        elif not errors_only:
            write(f"{number}: OK {format_seconds(timed.t_ns)} {said}\n")
    return invalid


_EPILOG = """\
prints one verdict per non-blank line, for example:

  1: OK C!W!0,L,D,40,1
  2: ERR column 9: unit must be one of H, D, S, U, got 'T'

OK lines show the canonical form the backend reads. Degree moves are judged
with the configured degree scales, so pass --config if yours differ.

with --script, FILE is a timed script (simulate's and play's format): each
line's time and command are checked, times must not decrease:

  $ halfstep check --script examples/timeline.script
  3: OK 0.000000 C!W!0,R,H,100,1|1,L,D,10,2
  ...

exit status: 0 when every line is valid, 1 when any is not, 2 when the file
or the configuration cannot be read, 130 on Ctrl-C.
"""


_DESCRIPTION = "Validate command lines without running them: a lint for frontend authors."


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparser(commands, "check", _DESCRIPTION, _EPILOG)
    add_config_option(parser)
    parser.add_argument(
        "-q", "--errors-only", action="store_true", help="print only the invalid lines"
    )
    parser.add_argument(
        "--script",
        action="store_true",
        help="FILE is a timed script, '<seconds> <command>' per line (simulate's format)",
    )
    parser.add_argument("file", nargs="?", metavar="FILE", help="file of commands (default: stdin)")
    parser.set_defaults(handler=run_command)


def run_command(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    out = sys.stdout

    def verdicts(lines: Iterable[bytes]) -> int:
        if args.script:
            return check_script(lines, config.arm, out.write, errors_only=args.errors_only)
        return check_lines(
            lines, config.arm, out.write, errors_only=args.errors_only, notes=sys.stderr
        )

    if args.file is None:
        say_reading_stdin(
            "a script, one '<seconds> <command>' per line,"
            if args.script
            else "commands, one per line,"
        )
        invalid = verdicts(sys.stdin.buffer)
    else:
        try:
            file = open(args.file, "rb")  # noqa: SIM115 (closed below; only open's error is its)
        except OSError as error:
            raise HalfstepError(f"{args.file}: cannot read it: {error.strerror or error}") from None
        with file:  # a broken stdout is main's, not "cannot read"
            invalid = verdicts(file)
    out.flush()
    return EXIT_INVALID if invalid else EXIT_OK
