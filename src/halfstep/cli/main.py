"""The ``halfstep`` command line (docs/protocol.md, section 7).

Each subcommand is a function taking parsed arguments and returning an exit
status. Errors a user can fix (a bad file, a bad option) are printed as one
line, ``halfstep: <message>``, with exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from halfstep import __version__
from halfstep.cli.common import COMMANDS, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, note
from halfstep.errors import HalfstepError

# Each command's module has ``add_parser(commands)``, which adds its subcommand
# and sets ``handler``: a function of the parsed arguments returning an exit
# status. Only the module of the command being run is imported (the others
# load the server, the client, asyncio...): ``--help``, ``check`` and
# ``simulate`` start within 0.1 s of a bare interpreter (docs/performance.md).
# Their lines of help are COMMANDS (cli/common.py), the command's own too.

_DESCRIPTION = """\
halfstep drives a six-motor stepper robot arm (0 base, 1 shoulder, 2 elbow,
3 wrist, 4 hand, 5 plier) from one-line text commands such as C!W!0,L,D,40,1.
"""

_EPILOG = """\
examples:
  halfstep serve                        the backend, simulated robot, 127.0.0.1:7600,
                                        web panel on http://127.0.0.1:7601/
  halfstep send 'C!W!0,L,D,40,1' 'I!!'  send commands, print each reply
  halfstep shell                        type commands; Ctrl-C stops every motor
  halfstep home                         home every motor on its switch (HOME)
  halfstep simulate script.txt          run a script in virtual time
  halfstep simulate --plot run.svg script.txt   ... and draw it
  halfstep play script.txt              play the script on the arm, each line at its time
  halfstep pose go home                 every motor to the pose saved as 'home'
  echo '0 C!W!0,L,H,200,1' | halfstep simulate --trace
  halfstep check commands.txt           lint a file of commands
  halfstep check --script run.script    ... or a timed script
  halfstep token new laptop --file tokens   a token for a client off loopback
  halfstep fleet send 'I!!'             every arm on the MQTT broker, each reply

'halfstep COMMAND --help' tells more about each command.
The documentation is installed with halfstep: 'halfstep docs' lists its pages,
'halfstep docs protocol' prints the language (and so for server, client, web,
hardware, klipper, simulate, teach, check, configuration, mqtt, firmware; README the overview).
"""


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser, complete for ``command`` (every one if ``None``); the others by name only."""
    parser = argparse.ArgumentParser(
        prog="halfstep",
        description=_DESCRIPTION,
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"halfstep {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    for name, help in COMMANDS.items():
        if command is None or name == command:
            importlib.import_module(f"halfstep.cli.{name}").add_parser(commands)
        else:
            commands.add_parser(name, help=help)
    return parser


def _command_of(argv: Sequence[str]) -> str:
    """The subcommand named in ``argv``, or "" for none (``--help``, a typo)."""
    # halfstep's own options take no value, so the first word that is not
    # an option is the command.
    first = next((word for word in argv if not word.startswith("-")), "")
    return first if first in COMMANDS else ""


def main(argv: Sequence[str] | None = None) -> int:
    words = sys.argv[1:] if argv is None else argv
    try:
        args = build_parser(_command_of(words)).parse_args(words)
        status: int = args.handler(args)
    except HalfstepError as error:
        print(f"halfstep: {error}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        # The reader went away (e.g. piped into head): not our error.
        sys.stderr.close()
        return EXIT_OK
    except KeyboardInterrupt:
        # A Ctrl-C where nothing was moved (reading a script, connecting):
        # the commands that move the arm stop it first (cli/stopping.py).
        note("interrupted")
        return EXIT_INTERRUPTED
    return status
