"""``halfstep shell``: type commands, see each reply (docs/client.md).

Each line typed is sent as it is, surrounding spaces aside, and its reply is
shown, except the shell's own words (``LOCAL_WORDS``, any case), which never
reach the server: ``help`` or ``?`` prints a summary; ``quit``, ``q``,
``exit`` or end of input leaves. No command of the protocol is one of them.

Ctrl-C is the emergency brake: whatever the shell was doing (waiting at the
prompt or for a reply), the first thing it does next is send stop-all,
``C!W!A,N,H,0,1`` (every motor still, the chain empty), and only then does it
say so. After a Ctrl-C in the middle of an exchange the stop goes behind every
line already sent, on the same connection, so nothing sent earlier runs after
it (see halfstep.client.sync).

A lost connection is reported, not retried on its own: the command it cut
short may or may not have been applied, so it is not sent again. The next
command reconnects.

Interactive use (stdin a terminal) has a prompt and readline line editing
with a bounded history file; without a terminal, or without readline, lines
are read plainly and only replies go to stdout (notes go to stderr), so the
shell also works at the end of a pipe.
"""

from __future__ import annotations

import argparse
import contextlib
import enum
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

from halfstep.cli.common import EXIT_OK, subparser
from halfstep.cli.send import add_connection_options, connection_options
from halfstep.client import STOP_ALL, Client, ClientError, ConnectError
from halfstep.protocol.parser import MAX_LINE_BYTES
from halfstep.protocol.replies import format_reply

HISTORY_FILE = Path("~/.halfstep_history")
# Lines of history kept, in memory and in the file: weeks of typing, a small file.
HISTORY_LENGTH = 1000

PROMPT = "halfstep> "

# Characters read per line without a terminal: a longer line is read through
# to its newline but only this much of it is kept (the server refuses it).
_LINE_LIMIT = MAX_LINE_BYTES + 2

HELP = f"""\
Type command lines of the halfstep protocol ('halfstep docs protocol'); each reply is shown.
  C!W!0,L,D,40,1     cancel everything, then base motor left 40 degrees
  A!W!1,R,S,5.2,3    then shoulder right for 5.2 s at a third of full speed
  M!D!0,L,H,600,2    add a base move to the running set, at half speed
  C!W!0,I,U,0,4      base back to its initial position at a quarter speed
  I!!                the six half-step counters
  C!!                reset the counters        R!!   re-initialise the robot
  {STOP_ALL}      stop every motor
  STATUS             where each motor is, whether homed, moving
  HOME  or  HOME 1,2 home on switches (the reply comes once homed; Ctrl-C cancels)
  HOME HERE 1        motor 1 is homed where it stands
Motors: 0 base, 1 shoulder, 2 elbow, 3 wrist, 4 hand, 5 plier, A all.
Ctrl-C sends {STOP_ALL} at once. help or ?: this text. quit, q, exit or Ctrl-D: leave.
The shell's own words (any case) are never sent to the server.
"""


class Local(enum.Enum):
    """What a word of the shell's own does."""

    HELP = "help"
    LEAVE = "leave"


# The shell's own words, read in any case. None is a protocol command (those
# hold '!'), so none is ever sent: 'Quit' leaves rather than reach the server
# as a line it would refuse.
LOCAL_WORDS: dict[str, Local] = {
    "help": Local.HELP,
    "?": Local.HELP,
    "quit": Local.LEAVE,
    "q": Local.LEAVE,
    "exit": Local.LEAVE,
}


def local_word(line: str) -> Local | None:
    """What the typed ``line`` (stripped) means to the shell itself, if anything."""
    return LOCAL_WORDS.get(line.lower())


class Shell:
    """What the shell does with a line, and with a Ctrl-C."""

    def __init__(
        self, client: Client, out: TextIO, notes: TextIO, *, at_terminal: bool = False
    ) -> None:
        self.client = client
        self.out = out
        self.notes = notes
        # At a terminal a Ctrl-C leaves the cursor after the prompt, a half-typed
        # line or the echoed ^C: the note about it starts a line of its own.
        self.at_terminal = at_terminal

    def execute(self, text: str) -> bool:
        """Act on one typed line; ``False`` means leave."""
        line = text.strip()
        if not line:
            return True
        local = local_word(line)
        if local is Local.LEAVE:
            return False
        if local is Local.HELP:
            self._print(HELP)
            return True
        try:
            reply = self.client.send(line)
        except ConnectError as error:
            self.note(f"{error} {line!r} was not sent.")
        except ClientError as error:
            self.note(
                f"{error}; {line!r} may or may not have been applied. The next command reconnects."
            )
        else:
            self._print(format_reply(reply) + "\n")
        return True

    def interrupt(self) -> None:
        """Ctrl-C: send stop-all before anything else, then say so."""
        try:
            reply = self.client.emergency_stop()
        except ClientError as error:
            said = f"Ctrl-C: stop-all {STOP_ALL} could not be sent: {error}"
        else:
            said = f"Ctrl-C: sent stop-all {STOP_ALL}: {format_reply(reply)}"
        if self.at_terminal:
            self.notes.write("\n")
        self.note(said)

    def _print(self, text: str) -> None:
        self.out.write(text)
        self.out.flush()

    def note(self, text: str) -> None:
        self.notes.write(f"halfstep: {text}\n")
        self.notes.flush()


def piped_reader(stream: TextIO) -> Callable[[], str | None]:
    """Lines of ``stream`` without a prompt; ``None`` at the end. Memory stays bounded."""

    def read() -> str | None:
        line = stream.readline(_LINE_LIMIT)
        if not line:
            return None
        if len(line) == _LINE_LIMIT and not line.endswith("\n"):
            while True:  # skip the rest of an over-long line; what is kept is refused
                more = stream.readline(_LINE_LIMIT)
                if not more or more.endswith("\n"):
                    break
        return line

    return read


def prompt_reader(prompt: str = PROMPT) -> Callable[[], str | None]:
    """Lines typed at a terminal (readline editing if loaded); ``None`` at Ctrl-D."""

    def read() -> str | None:
        try:
            line = input(prompt)
        except EOFError:
            print()
            return None
        remember(line)
        return line

    return read


def remember(line: str) -> None:
    """Keep a typed line in readline's history, unless blank, a word that leaves, or a repeat."""
    readline = sys.modules.get("readline")
    text = line.strip()
    if readline is None or not text or local_word(text) is Local.LEAVE:
        return
    last = readline.get_current_history_length()
    if last and readline.get_history_item(last) == text:
        return
    readline.add_history(text)


def load_history(path: Path = HISTORY_FILE, length: int = HISTORY_LENGTH) -> Callable[[], None]:
    """Load readline with the history at ``path``; return what saves its last ``length`` lines.

    Without readline (or with an unreadable file) the shell still works; the
    returned function then does what it can, silently.
    """
    try:
        import readline
    except ImportError:
        return lambda: None
    file = path.expanduser()
    readline.set_history_length(length)
    readline.set_auto_history(False)  # ``remember`` chooses what is kept
    with contextlib.suppress(OSError):  # no history yet, or unreadable: start afresh
        readline.read_history_file(file)

    def save() -> None:
        with contextlib.suppress(OSError):
            readline.write_history_file(file)  # keeps the last ``length`` lines

    return save


def run_shell(shell: Shell, read: Callable[[], str | None]) -> int:
    """The loop: read, execute; a Ctrl-C anywhere is handled first thing after."""
    interrupted = False
    while True:
        try:
            if interrupted:
                interrupted = False
                shell.interrupt()
                continue
            line = read()
            if line is None or not shell.execute(line):
                return EXIT_OK
        except KeyboardInterrupt:
            interrupted = True


_DESCRIPTION = (
    "An interactive prompt for a running 'halfstep serve': each line is sent, "
    "each reply shown, and Ctrl-C stops every motor."
)


_EPILOG = f"""\
an example session:

  $ halfstep shell
  halfstep: connected to 127.0.0.1:7600; type help for examples, Ctrl-C stops every motor
  halfstep> C!W!0,L,D,40,1
  OK
  halfstep> I!!
  OK 0:-455 1:0 2:0 3:0 4:0 5:0
  halfstep> C!W!0,L,T,40,1
  ERR column 9: unit must be one of H, D, S, U, got 'T'
  halfstep> ^C
  halfstep: Ctrl-C: sent stop-all {STOP_ALL}: OK
  halfstep> quit

The shell's own words, in any case, are never sent: help or ? (a summary),
quit, q or exit (leave; Ctrl-D too).

History is kept in {HISTORY_FILE} (the last {HISTORY_LENGTH} commands; blank lines,
the words that leave, and a line repeated right after itself are not kept). Without a
terminal the shell reads stdin plainly and prints only the replies.

exit status: 0 on quit or end of input, 2 when the backend cannot be reached
at start.
"""


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparser(commands, "shell", _DESCRIPTION, _EPILOG)
    add_connection_options(parser)
    parser.set_defaults(handler=run_command)


def run_command(args: argparse.Namespace) -> int:
    client = Client(args.host, args.port, args.timeout, **connection_options(args))
    client.connect()  # a ConnectError reaches main: one line, exit status 2
    shell = Shell(client, sys.stdout, sys.stderr, at_terminal=sys.stdin.isatty())
    try:
        if not shell.at_terminal:
            return run_shell(shell, piped_reader(sys.stdin))
        save_history = load_history(HISTORY_FILE)
        shell.note(
            f"connected to {client.address}; type help for examples, Ctrl-C stops every motor"
        )
        try:
            return run_shell(shell, prompt_reader())
        finally:
            save_history()
    finally:
        client.close()
