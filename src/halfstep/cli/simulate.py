"""``halfstep simulate``: a script run in virtual time (docs/simulate.md).

The script has one ``<seconds> <command>`` per line, times non-decreasing; blank
lines are skipped and ``#`` starts a comment. The whole script is read and
checked first, so a malformed line stops the run before any reply is printed.
Then each command is applied at its instant, as fast as the machine allows, and
each reply printed as ``<seconds with 6 decimals> <reply>``.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from decimal import Decimal
from pathlib import Path

from halfstep.cli.common import EXIT_OK, add_config_option, say_reading_stdin, subparser
from halfstep.cli.trace import tracer
from halfstep.config import load_config
from halfstep.config.sim import SimSettings, SimSwitch
from halfstep.engine.engine import Engine, Listener
from halfstep.engine.outcomes import Accepted, Answered, Held, Rejected, Waiting
from halfstep.engine.session import Session
from halfstep.errors import HalfstepError
from halfstep.protocol.arm import NS_PER_S, ArmSpec, format_seconds, seconds_to_ns
from halfstep.protocol.replies import format_reply

_SECONDS = re.compile(r"[0-9]+(?:\.[0-9]*)?|\.[0-9]+")
# Only ASCII blanks separate and surround the fields: any other byte belongs to
# the command, so the parser rejects it just as the wire does (section 1).
_BLANKS = " \t\r\n\f\v"
_SEPARATOR = re.compile(r"[ \t\f\v]+")


class ScriptError(HalfstepError):
    """A script line that is not ``<seconds> <command>``; names its line number."""


# What ``simulate`` and ``play -`` say they read, at a terminal.
SCRIPT_ON_STDIN = "a script, one '<seconds> <command>' per line,"


@dataclass(frozen=True, slots=True)
class ScriptLine:
    """A script's ``command``, applied at ``t_ns``, from line ``number`` (0: none).

    ``play`` keeps the line it read but re-times it to the instant it was sent.
    """

    number: int
    t_ns: int
    command: str


def parse_seconds(text: str) -> int | None:
    """A plain decimal number of seconds as nanoseconds, or ``None``."""
    if not _SECONDS.fullmatch(text):
        return None
    whole, _, fraction = text.partition(".")
    if len(fraction) <= 9 and len(whole) <= 18:
        # Whole nanoseconds, so nothing to round: the same as the exact path, in ints.
        return int(whole or "0") * NS_PER_S + int(fraction.ljust(9, "0"))
    return seconds_to_ns(Decimal(text))


@dataclass(frozen=True, slots=True)
class TimedText:
    """One script line split: its time, its command, where the command starts (0-based)."""

    t_ns: int
    time_text: str
    command: str
    offset: int


def split_script_line(raw: str, last_ns: int) -> TimedText | None:
    """``raw`` as ``<seconds> <command>``, ``None`` if blank; ``ValueError`` saying why not.

    ``last_ns`` is the time of the line before: a time must not be earlier.
    """
    uncommented = raw.split("#", 1)[0]
    text = uncommented.strip(_BLANKS)
    if not text:
        return None
    parts = _SEPARATOR.split(text, maxsplit=1)
    if len(parts) < 2:
        raise ValueError(f"expected '<seconds> <command>', got {text!r}")
    t_ns = parse_seconds(parts[0])
    if t_ns is None:
        raise ValueError(f"time must be plain decimal seconds (like 0.25), got {parts[0]!r}")
    if t_ns < last_ns:
        raise ValueError(
            f"time {parts[0]} is earlier than the line before "
            f"({format_seconds(last_ns)}); times must not decrease"
        )
    lead = len(uncommented) - len(uncommented.lstrip(_BLANKS))
    offset = lead + text.index(parts[1], len(parts[0]))
    return TimedText(t_ns, parts[0], parts[1], offset)


def looks_timed(line: str) -> bool:
    """Whether ``line`` reads as a timed script line: a plain decimal, a blank, more."""
    parts = _SEPARATOR.split(line.strip(_BLANKS), maxsplit=1)
    return len(parts) == 2 and parse_seconds(parts[0]) is not None


def read_script(lines: Iterable[str], name: str = "<stdin>") -> list[ScriptLine]:
    """Check every line of a script; raise ``ScriptError`` at the first bad one."""
    script: list[ScriptLine] = []
    last_ns = 0
    for number, raw in enumerate(lines, start=1):
        try:
            timed = split_script_line(raw, last_ns)
        except ValueError as error:
            raise ScriptError(f"{name}:{number}: {error}") from None
        if timed is None:
            continue
        last_ns = timed.t_ns
        script.append(ScriptLine(number, timed.t_ns, timed.command))
    return script


def _lines(stream: Iterable[bytes]) -> Iterator[str]:
    """Each byte one character (Latin-1), as the ``Session`` reads the wire.

    So a byte outside printable ASCII is reported as that byte at its column,
    the same as by ``halfstep check`` and ``halfstep serve``.
    """
    return (line.decode("latin-1") for line in stream)


def run_script(
    script: list[ScriptLine],
    arm: ArmSpec,
    write: Callable[[str], object],
    *,
    trace: bool = False,
    until_ns: int | None = None,
    max_step_rate: int | None = None,
    switches: Sequence[SimSwitch | None] = (),
) -> Engine:
    """Apply each line at its instant and write the replies; return the engine.

    The lines go through the ``Session`` that ``serve`` runs, with the
    robot's step-rate limit, so each reply is the one ``serve`` gives.
    With ``switches`` (the configuration's ``endstop`` positions for
    ``sim``), see ``_run_with_switches``.
    """
    listener = tracer(arm, write) if trace else None
    if any(switches):
        session = _run_with_switches(
            script, arm, write, switches, listener=listener, until_ns=until_ns, rate=max_step_rate
        )
    else:
        session = Session(arm, max_step_rate=max_step_rate, robot=False, listener=listener)
        for line in script:
            reply = session.answer(line.command, line.t_ns)
            write(f"{format_seconds(line.t_ns)} {format_reply(reply)}\n")
    engine = session.engine
    if until_ns is not None and until_ns > engine.now_ns:
        engine.advance(until_ns)
    return engine


# How long, in virtual time after the script's last line, a HOME still
# under way is waited for before simulate gives up on it (an endless seek).
HOME_WAIT_NS = 120 * 1_000_000_000


def _run_with_switches(
    script: list[ScriptLine],
    arm: ArmSpec,
    write: Callable[[str], object],
    switches: Sequence[SimSwitch | None],
    *,
    listener: Listener | None,
    until_ns: int | None,
    rate: int | None,
) -> Session:
    """The script with the simulated robot's switches, so ``HOME`` homes.

    A switch is found by the motor's steps, so this runs the simulated
    robot itself, in virtual time and with no lead: the ``Session`` with a
    ``StepTimer`` on a ``SimRobot`` that has the switches, every plan change
    handed over at once and every report back. Each line is applied at its
    instant, as from a connection of its own (the way a stop from the panel
    reaches a ``HOME`` under way), and the ``HOME``'s reply is written when
    it comes, at its own instant; one still under way
    ``HOME_WAIT_NS`` after the last line is given up on.
    """
    from halfstep.robots.sim import SimRobot
    from halfstep.robots.steps import StepTimer

    clock = [0]
    session = Session(arm, 0, lead_ns=0, max_step_rate=rate, listener=listener)
    timer = StepTimer(SimRobot(lambda: clock[0], switches=switches), work_clock_ns=lambda: 0)
    timer.open()
    homing: set[int] = set()

    def deliver() -> None:
        session.driver_done(timer.execute(session.take_changes(), clock[0]))
        for ticket, outcome in session.take_answers():
            homing.discard(ticket)
            assert isinstance(outcome, Accepted | Rejected | Answered), outcome
            write(f"{format_seconds(clock[0])} {format_reply(outcome.reply)}\n")

    def run_to(end_ns: int, *, until_answered: bool = False) -> None:
        while True:
            if until_answered and not homing:
                return
            wakes = [w for w in (session.next_timer_ns(), timer.next_wake_ns()) if w is not None]
            if not wakes or min(wakes) > end_ns:
                break
            clock[0] = max(clock[0], min(wakes))
            session.handle_timer(clock[0])
            deliver()
            session.driver_done(timer.poll(clock[0]))
            deliver()
        clock[0] = max(clock[0], end_ns)

    for line in script:
        run_to(line.t_ns)
        outcome = session.line(line.command, line.t_ns)
        deliver()  # a stop that cancelled a HOME: its ERR first
        if isinstance(outcome, Held):
            homing.add(outcome.ticket)
            continue
        if isinstance(outcome, Waiting):  # R!!: the simulated robot re-initialises at once
            deliver()
            reply = session.reinit_done(None)
        else:
            reply = outcome.reply
        write(f"{format_seconds(line.t_ns)} {format_reply(reply)}\n")
    if homing:
        last = script[-1].t_ns if script else 0
        run_to(last + HOME_WAIT_NS, until_answered=True)
        if homing:
            write(f"{format_seconds(clock[0])} # HOME still under way: given up\n")
    if until_ns is not None:
        run_to(until_ns)
    return session


_DESCRIPTION = (
    "Run a script of timed commands in virtual time, as fast as the machine "
    "allows, and print each reply with its time."
)


_EPILOG = """\
script format: one '<seconds> <command>' per line, times not decreasing;
blank lines are skipped and '#' starts a comment. For example:

  0      C!W!0,L,H,200,1     # base: 200 half-steps left
  0.1    I!!
  0.2005 I!!

prints one '<seconds> <reply>' per command:

  0.000000 OK
  0.100000 OK 0:-100 1:0 2:0 3:0 4:0 5:0
  0.200500 OK 0:-200 1:0 2:0 3:0 4:0 5:0

with --trace, lines '<seconds> # <event>' tell what happened in between (sets
started and over, instructions started and stopped with their steps).

with --plot run.svg (or .png), also draws each moving motor's position against
time, set starts and command instants marked ('halfstep docs teach'); run.csv writes
the same samples as numbers.

exit status: 0 when the script ran (ERR replies included), 2 when the script
or the configuration is malformed (nothing is run then), 130 on Ctrl-C.
"""


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparser(commands, "simulate", _DESCRIPTION, _EPILOG)
    add_config_option(parser)
    parser.add_argument(
        "--trace",
        action="store_true",
        help="also print what happens between replies, as '<seconds> # <event>' lines",
    )
    parser.add_argument(
        "--until",
        metavar="SECONDS",
        help="after the last line, let time run on to SECONDS (useful with --trace)",
    )
    parser.add_argument(
        "--plot",
        metavar="FILE",
        help="also draw each motor's position against time: FILE.svg or FILE.png "
        "(needs matplotlib: pip install 'halfstep[plot]'), or its numbers as FILE.csv",
    )
    parser.add_argument("script", nargs="?", metavar="SCRIPT", help="script file (default: stdin)")
    parser.set_defaults(handler=run_command)


def load_script(path: str | None) -> list[ScriptLine]:
    """The script in ``path`` (stdin if ``None``), checked whole."""
    if path is None:
        say_reading_stdin(SCRIPT_ON_STDIN)
        return read_script(_lines(sys.stdin.buffer), "<stdin>")
    try:
        with open(path, "rb") as file:
            return read_script(_lines(file), path)
    except OSError as error:
        raise HalfstepError(f"{path}: cannot read it: {error.strerror or error}") from None


def run_command(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    if args.plot is not None:
        from halfstep.cli.plot import check_plot_path  # only with --plot: it starts faster

        check_plot_path(args.plot)  # before anything runs: a bad suffix or no matplotlib
    until_ns = None
    if args.until is not None:
        until_ns = parse_seconds(args.until)
        if until_ns is None:
            raise HalfstepError(f"--until must be plain decimal seconds, got {args.until!r}")
    script = load_script(args.script)
    out = sys.stdout
    rate = config.max_step_rate
    settings = config.robot_settings.get("sim")
    switches = settings.switches if isinstance(settings, SimSettings) else ()
    run_script(
        script,
        config.arm,
        out.write,
        trace=args.trace,
        until_ns=until_ns,
        max_step_rate=rate,
        switches=switches,
    )
    out.flush()
    if args.plot is not None:
        title = f"simulate {Path(args.script).name if args.script else '<stdin>'}"
        from halfstep.cli.plot import plot_data, write_plot

        data = plot_data(script, config.arm, until_ns=until_ns, title=title, max_step_rate=rate)
        write_plot(data, args.plot)
    return EXIT_OK
