"""``halfstep home [MOTORS]``: homing on switches, on a running backend
(docs/protocol.md 1.4.4).

It connects as ``send`` does and sends ``HOME`` (or ``HOME 1,2``; with
``--here``, ``HOME HERE``), then waits for the one reply: ``OK`` once every
motor is homed, or the ``ERR`` that names the motor and the reason. The
reply comes when the homing is over, so the wait is long by default.

Ctrl-C stops every motor, which cancels the homing. The server answers a
connection's lines in order, and the ``HOME`` is still waiting for its
reply, so the client sends the stop on a new connection
(``Client.emergency_stop``).
"""

from __future__ import annotations

import argparse

from halfstep.cli.common import EXIT_INVALID, EXIT_OK, EXIT_USAGE, note, subparser
from halfstep.cli.send import add_connection_options, connection_options
from halfstep.cli.stopping import stop_after_ctrl_c
from halfstep.client import Client
from halfstep.protocol.replies import Error, format_reply
from halfstep.protocol.words import HomeHere, HomeSwitch, format_word, word_of

# Seconds to wait for the reply: a seek across a joint's whole range at a
# slow period can take minutes.
HOME_TIMEOUT = 600.0

_DESCRIPTION = (
    "Send HOME (or HOME 1,2) to a running 'halfstep serve' and wait for its "
    "reply: OK once every motor is homed on its switch, or an ERR naming the motor."
)


_EPILOG = """\
examples:
  halfstep home                 every motor with a switch ([motor.N] endstop)
  halfstep home 1,2             motors 1 and 2, in the configured home_order
  halfstep home --here 0        no switch: motor 0 is homed where it stands
  halfstep home --timeout 60 --host arm.local --ca cert.pem

It prints the reply: OK once every motor named is homed, or an ERR such as

  ERR motor 1: switch not found within home_travel (2000 half-steps)

While it homes, other clients' moves get ERR homing in progress; a stop
(the web panel's STOP ALL, 'halfstep send C!W!A,N,H,0,1', or Ctrl-C here)
cancels it.

exit status: 0 on OK, 1 on ERR, 2 when the backend cannot be reached, 130 on
Ctrl-C (every motor stopped).
"""


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparser(commands, "home", _DESCRIPTION, _EPILOG)
    parser.add_argument(
        "motors",
        nargs="?",
        metavar="MOTORS",
        help="the motors, such as 1,2 (default: every motor with a switch; with --here, all)",
    )
    parser.add_argument(
        "--here",
        action="store_true",
        help="HOME HERE: mark the motors homed where they stand, with no switch",
    )
    add_connection_options(parser, timeout=HOME_TIMEOUT)
    parser.set_defaults(handler=run_command)


def home_line(motors: str | None, *, here: bool) -> str | None:
    """The line to send (canonical), or ``None`` if ``motors`` is malformed."""
    text = ("HOME HERE" if here else "HOME") + ("" if motors is None else f" {motors}")
    word = word_of(text)
    if not isinstance(word, HomeHere | HomeSwitch):
        if isinstance(word, Error):
            note(f"MOTORS: {word.message}")
        return None
    return format_word(word)


def run_command(args: argparse.Namespace) -> int:
    line = home_line(args.motors, here=args.here)
    if line is None:
        return EXIT_USAGE
    options = connection_options(args)
    # A ClientError (a HalfstepError) reaches main: one line, exit status 2.
    with Client(args.host, args.port, args.timeout, **options) as client:
        try:
            reply = client.send(line, check=False)
        except KeyboardInterrupt:
            # The client sends the stop on a new connection: one behind the
            # HOME would wait for the homing (Client.emergency_stop).
            return stop_after_ctrl_c(client, " while homing")
    print(format_reply(reply), flush=True)
    return EXIT_INVALID if isinstance(reply, Error) else EXIT_OK


__all__ = ["HOME_TIMEOUT", "add_parser", "home_line", "run_command"]
