"""The ``halfstep`` command line (docs/protocol.md, section 7).

Each subcommand is a function taking parsed arguments and returning an exit
status. Errors a user can fix (a bad file, a bad option) are printed as one
line, ``halfstep: <message>``, with exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from halfstep import __version__
from halfstep.cli import check, play, pose, send, serve, shell, simulate
from halfstep.cli.common import EXIT_OK, EXIT_USAGE
from halfstep.errors import HalfstepError

# Each module here has ``add_parser(commands)``, which adds its subcommand and
# sets ``handler``: a function of the parsed arguments returning an exit status.
_COMMANDS = (serve, send, shell, simulate, play, pose, check)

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
  halfstep simulate script.txt          run a script in virtual time
  halfstep simulate --plot run.svg script.txt   ... and draw it
  halfstep play script.txt              play the script on the arm, each line at its time
  halfstep pose go home                 every motor to the pose saved as 'home'
  echo '0 C!W!0,L,H,200,1' | halfstep simulate --trace
  halfstep check commands.txt           lint a file of commands

'halfstep COMMAND --help' tells more about each command.
docs: README.md, docs/protocol.md (the language), docs/server.md, docs/client.md,
docs/web.md, docs/hardware.md, docs/simulate.md, docs/teach.md, docs/check.md,
docs/configuration.md
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="halfstep",
        description=_DESCRIPTION,
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"halfstep {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    for module in _COMMANDS:
        module.add_parser(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        status: int = args.handler(args)
    except HalfstepError as error:
        print(f"halfstep: {error}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        # The reader went away (e.g. piped into head): not our error.
        sys.stderr.close()
        return EXIT_OK
    return status
