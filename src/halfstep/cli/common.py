"""What every subcommand shares: exit statuses, the ``--config`` option, notes on stderr."""

from __future__ import annotations

import argparse
import sys
from typing import TextIO

from halfstep.errors import HalfstepError

EXIT_OK = 0
EXIT_INVALID = 1  # check found an invalid line; send got an ERR
EXIT_USAGE = 2  # bad options, unreadable or malformed files
EXIT_INTERRUPTED = 130  # the shell's convention for a process ended by SIGINT (Ctrl-C)

# Every subcommand, in the order ``halfstep --help`` lists them, and its line
# of help there and in its own ``--help`` (``subparser``).
COMMANDS = {
    "serve": "run the real-time backend: TCP clients in, half-steps out",
    "send": "send commands to a running backend and print each reply",
    "shell": "type commands to a running backend and see each reply; Ctrl-C stops all",
    "home": "home motors on their switches on a running backend (HOME)",
    "simulate": "run a script of timed commands in virtual time",
    "play": "play a timed script on a running backend, each line at its time",
    "pose": "list, save and go to named poses (the six counters under a name)",
    "check": "validate command lines offline, one verdict per line",
    "token": "make, list or remove the tokens a server accepts",
    "cert": "make a self-signed TLS certificate for serve",
    "fleet": "list the arms on an MQTT broker, send a line to one or all of them",
    "firmware": "build or flash halfstep's AVR firmware (Arduino Mega + ULN2003 boards)",
    "docs": "print a page of the documentation (installed with halfstep)",
}


def note(text: str) -> None:
    """One line on stderr, ``halfstep: <text>``."""
    print(f"halfstep: {text}", file=sys.stderr, flush=True)


def say_reading_stdin(what: str, stdin: TextIO | None = None) -> None:
    """At a terminal, say that ``what`` is read from it and how to end.

    Waiting in silence at a terminal looks like a hang. Piped input gets no
    note: the output of a pipe stays exactly what it was.
    """
    stream = sys.stdin if stdin is None else stdin
    try:
        at_terminal = stream.isatty()
    except (AttributeError, ValueError):  # closed or replaced by something odd
        at_terminal = False
    if at_terminal:
        note(f"reading {what} from standard input (the terminal); Ctrl-D ends, Ctrl-C leaves")


def checked_port(option: str, port: int, *, low: int = 0) -> int:
    """``port`` given as ``option``, if it is one (``low`` to 65535; 0: any free one)."""
    if not low <= port <= 65535:
        raise HalfstepError(f"{option} must be between {low} and 65535, got {port}")
    return port


_CONFIG_HELP = "TOML configuration (motors' speed and degree scale): 'halfstep docs configuration'"


def add_config_option(parser: argparse.ArgumentParser, help: str = _CONFIG_HELP) -> None:
    parser.add_argument("--config", metavar="FILE", help=help)


def subparser(
    commands: argparse._SubParsersAction[argparse.ArgumentParser],
    name: str,
    description: str,
    epilog: str,
    *,
    help: str | None = None,
) -> argparse.ArgumentParser:
    """A subcommand whose description and epilog keep their line breaks;
    its line of help is ``COMMANDS``' unless given."""
    return commands.add_parser(
        name,
        help=COMMANDS[name] if help is None else help,
        description=description,
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
