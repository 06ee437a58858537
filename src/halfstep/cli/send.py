"""``halfstep send``: commands to a running backend, each reply printed (docs/client.md).

Commands come from the arguments, and from stdin where an argument is ``-``
or there is none. Both are framed as the wire frames them (docs/protocol.md,
section 1): one command per line, ``\\r\\n`` is fine, blank lines are skipped,
and a line over the limit is sent cut short so the server rejects it with its
own ``ERR``; memory stays bounded whatever the input.

Commands are pipelined in batches: stdin is sent as soon as no more input is
ready at once, so a live pipe (a frontend script, a terminal) gets each reply
straight away while a file goes at full speed.
"""

from __future__ import annotations

import argparse
import io
import os
import select
import sys
from collections.abc import Iterable, Iterator
from typing import Any, Protocol, TextIO, cast

from halfstep.cli.common import EXIT_INTERRUPTED, EXIT_INVALID, EXIT_OK, note, subparser
from halfstep.cli.stopping import stop_after_ctrl_c
from halfstep.client import DEFAULT_HOST, DEFAULT_PORT, DEFAULT_TIMEOUT, Client, ClientError
from halfstep.client.wire import auth_line
from halfstep.errors import HalfstepError
from halfstep.protocol.lines import LineReader, Overlong
from halfstep.protocol.parser import MAX_LINE_BYTES
from halfstep.protocol.replies import Error, Reply, format_reply

# The lines that never move a motor: a send of only these needs no stop after
# a Ctrl-C (R!! stops everything itself). Any other line may change the chain.
_STILL_LINES = frozenset({b"I!!", b"C!!", b"R!!"})

# Commands written before their replies are read: large enough that a file
# goes at full speed, small enough that the replies printed never lag far.
BATCH = 1000

# Stands for a line over the limit: the first bytes past it, so the server
# rejects the line with its own message, as it would the whole line.
_OVERLONG = b"?" * (MAX_LINE_BYTES + 1)

_READ_SIZE = 64 * 1024


class _ChunkReader(Protocol):
    def read1(self, size: int = ..., /) -> bytes: ...


# -- options shared with ``halfstep shell`` ----------------------------------


def port_number(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"a port is 1 to 65535, got {port}")
    return port


def seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"a timeout is a positive number of seconds, got {text}")
    return value


def add_connection_options(
    parser: argparse.ArgumentParser, *, timeout: float = DEFAULT_TIMEOUT
) -> None:
    parser.add_argument(
        "--host", default=DEFAULT_HOST, help=f"backend address (default {DEFAULT_HOST})"
    )
    parser.add_argument(
        "--port",
        type=port_number,
        default=DEFAULT_PORT,
        help=f"backend TCP port (default {DEFAULT_PORT})",
    )
    parser.add_argument(
        "--timeout",
        type=seconds,
        default=timeout,
        metavar="S",
        help=f"seconds to wait to connect and for each reply (default {timeout:g})",
    )
    parser.add_argument(
        "--tls",
        action="store_true",
        help="speak TLS, trusting the system's certificate authorities",
    )
    parser.add_argument(
        "--ca",
        metavar="FILE",
        help="speak TLS, trusting only this PEM certificate (a self-signed server's own)",
    )
    parser.add_argument(
        "--token-file",
        metavar="FILE",
        help=f"read the token from FILE (default: ${TOKEN_VARIABLE}, if set); never on the "
        "command line, where other users see it",
    )


TOKEN_VARIABLE = "HALFSTEP_TOKEN"


def read_token(args: argparse.Namespace) -> str | None:
    """The token of ``--token-file``, else of ``$HALFSTEP_TOKEN``, else ``None``."""
    if args.token_file is not None:
        try:
            with open(args.token_file, encoding="utf-8") as file:
                token = file.readline().strip()
        except (OSError, UnicodeDecodeError) as error:
            reason = error.strerror if isinstance(error, OSError) else "not UTF-8 text"
            raise HalfstepError(f"--token-file: cannot read {args.token_file}: {reason}") from None
        if not token:
            raise HalfstepError(f"--token-file: {args.token_file} is empty")
        return token
    token = os.environ.get(TOKEN_VARIABLE, "").strip()
    return token or None


def connection_options(args: argparse.Namespace) -> dict[str, Any]:
    """``Client`` keyword arguments from the connection options: token and TLS."""
    token = read_token(args)
    if token is not None:
        try:
            auth_line(token)
        except ValueError as error:
            raise HalfstepError(f"the token: {error}") from None
    return {"token": token, "tls": bool(args.tls), "ca_file": args.ca}


# -- input ------------------------------------------------------------------


def _framed(reader: LineReader, data: bytes) -> list[bytes]:
    return [_OVERLONG if isinstance(line, Overlong) else line for line in reader.feed(data)]


def argument_lines(argument: str) -> list[bytes]:
    """The command lines of one argument (usually one; blank ones skipped)."""
    reader = LineReader()
    return _framed(reader, os.fsencode(argument) + b"\n")


def _more_ready(stream: object) -> bool:
    """Whether reading ``stream`` now would return at once (true if unknown)."""
    try:
        fd = cast(io.IOBase, stream).fileno()
        ready, _, _ = select.select([fd], [], [], 0)
    except (AttributeError, OSError, ValueError):
        return True
    return bool(ready)


def stream_batches(stream: _ChunkReader, batch: int = BATCH) -> Iterator[list[bytes]]:
    """Lines of ``stream`` in batches, each sent as soon as no more input is ready."""
    reader = LineReader()
    pending: list[bytes] = []
    while True:
        data = stream.read1(_READ_SIZE)
        if not data:
            pending.extend(_framed(reader, b"\n"))  # a last line with no newline
            if pending:
                yield pending
            return
        pending.extend(_framed(reader, data))
        while len(pending) >= batch:
            yield pending[:batch]
            del pending[:batch]
        if pending and not _more_ready(stream):
            yield pending
            pending = []


def command_batches(arguments: Iterable[str], stdin: _ChunkReader) -> Iterator[list[bytes]]:
    """Batches of lines from the arguments in order, ``-`` standing for stdin."""
    pending: list[bytes] = []
    for argument in arguments:
        if argument == "-":
            if pending:
                yield pending
                pending = []
            yield from stream_batches(stdin)
        else:
            pending.extend(argument_lines(argument))
            if len(pending) >= BATCH:
                yield pending
                pending = []
    if pending:
        yield pending


# -- sending ----------------------------------------------------------------


def send_all(client: Client, batches: Iterable[list[bytes]], out: TextIO) -> bool:
    """Send every batch, printing each reply line; return whether any was ``ERR``.

    Output is flushed after each batch. If the connection fails, the replies
    that came are printed first.
    """
    rejected = False

    def show(replies: Iterable[Reply]) -> None:
        nonlocal rejected
        for reply in replies:
            rejected = rejected or isinstance(reply, Error)
            out.write(format_reply(reply) + "\n")
        out.flush()

    for batch in batches:
        try:
            replies = client.send_many(batch)
        except ClientError as error:
            show(error.replies)
            raise
        show(replies)
    return rejected


_EPILOG = f"""\
examples:
  halfstep send 'C!W!0,L,D,40,1' 'I!!'
  printf 'C!W!0,L,D,40,1\\nI!!\\n' | halfstep send
  halfstep send --port 7700 - < moves.txt
  HALFSTEP_TOKEN=hs_... halfstep send --host arm.local --ca cert.pem 'I!!'
  halfstep send 'C!W!A,N,H,0,1'            stop every motor, leave the chain empty

Each reply is printed on its own line, in the order of the commands:

  OK
  OK 0:-455 1:0 2:0 3:0 4:0 5:0
  ERR column 9: unit must be one of H, D, S, U, got 'T'

Commands from arguments and stdin are framed like the wire: one per line,
blank lines skipped. They are pipelined, up to {BATCH} at a time. With no CMD
at a terminal, send says so and reads what is typed until Ctrl-D.

Ctrl-C after a line other than I!!, C!! or R!! was sent stops every motor
(C!W!A,N,H,0,1, behind what was sent) and leaves the chain empty.

exit status: 0 when every reply is OK, 1 when any is ERR, 2 when the
backend cannot be reached or the connection fails (the replies that came are
printed first), 130 on Ctrl-C.
"""


_DESCRIPTION = "Send command lines to a running 'halfstep serve' and print one reply line for each."


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparser(commands, "send", _DESCRIPTION, _EPILOG)
    add_connection_options(parser)
    parser.add_argument(
        "commands",
        nargs="*",
        metavar="CMD",
        help="a command line such as 'C!W!0,L,D,40,1'; '-' (or no CMD): read stdin",
    )
    parser.set_defaults(handler=run_command)


READING_A_TERMINAL = (
    "halfstep: reading commands from the terminal, one per line, each sent as it is typed; "
    "Ctrl-D ends (give commands as arguments to send them at once)"
)


def may_move(line: bytes) -> bool:
    """Whether ``line`` may set a motor moving: anything but ``I!!``, ``C!!``, ``R!!``."""
    return line not in _STILL_LINES


def run_command(args: argparse.Namespace) -> int:
    stdin = cast(_ChunkReader, sys.stdin.buffer)
    arguments = args.commands or ["-"]
    if "-" in arguments and sys.stdin.isatty():
        # Waiting silently at a terminal looks like a hang: say what it waits for.
        print(READING_A_TERMINAL, file=sys.stderr, flush=True)
    moving = False

    def watched(batches: Iterable[list[bytes]]) -> Iterator[list[bytes]]:
        nonlocal moving
        for batch in batches:  # each is sent as soon as it is yielded
            moving = moving or any(may_move(line) for line in batch)
            yield batch

    batches = watched(command_batches(arguments, stdin))
    # A ClientError (a HalfstepError) reaches main: one line, exit status 2.
    with Client(args.host, args.port, args.timeout, **connection_options(args)) as client:
        try:
            rejected = send_all(client, batches, sys.stdout)
        except KeyboardInterrupt:
            if not moving:  # only I!!, C!!, R!! went out: nothing to stop
                note("interrupted")
                return EXIT_INTERRUPTED
            return stop_after_ctrl_c(client)
    return EXIT_INVALID if rejected else EXIT_OK
