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
from halfstep.config import load_config
from halfstep.errors import HalfstepError

EXIT_OK = 0
EXIT_INVALID = 1  # check found an invalid line; send got an ERR
EXIT_USAGE = 2  # bad options, unreadable or malformed files

_DESCRIPTION = """\
halfstep drives a six-motor stepper robot arm (0 base, 1 shoulder, 2 elbow,
3 wrist, 4 hand, 5 plier) from one-line text commands such as C!W!0,L,D,40,1.
"""

_EPILOG = """\
examples:
  halfstep simulate script.txt          run a script in virtual time
  echo '0 C!W!0,L,H,200,1' | halfstep simulate --trace
  halfstep check commands.txt           lint a file of commands

docs: README.md, docs/protocol.md (the language), docs/simulate.md
"""

_SIMULATE_EPILOG = """\
script format: one '<seconds> <command>' per line, times not decreasing;
blank lines are skipped and '#' starts a comment. For example:

  0      C!W!0,L,H,200,1     # base: 200 half-steps left
  0.1    I!!
  0.2005 I!!

prints one '<seconds> <reply>' per command:

  0.000000 OK
  0.100000 OK 0:-100 1:0 2:0 3:0 4:0 5:0
  0.200500 OK 0:-200 1:0 2:0 3:0 4:0 5:0

exit status: 0 when the script ran (ERR replies included), 2 when the script
or the configuration is malformed (nothing is run then).
"""

_CHECK_EPILOG = """\
prints one verdict per non-blank line, for example:

  1: OK C!W!0,L,D,40,1
  2: ERR column 9: unit must be one of H, D, S, U, got 'T'

exit status: 0 when every line is valid, 1 when any is not, 2 when the file
or the configuration cannot be read.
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

    simulate = commands.add_parser(
        "simulate",
        help="run a script of timed commands in virtual time",
        description="Run a script in virtual time, as fast as the machine allows.",
        epilog=_SIMULATE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_config(simulate)
    simulate.add_argument(
        "--trace",
        action="store_true",
        help="also print what happens between replies, as '<seconds> # <event>' lines",
    )
    simulate.add_argument(
        "--until",
        metavar="SECONDS",
        help="after the last line, let time run on to SECONDS (useful with --trace)",
    )
    simulate.add_argument(
        "script", nargs="?", metavar="SCRIPT", help="script file (default: stdin)"
    )
    simulate.set_defaults(handler=_simulate)

    check = commands.add_parser(
        "check",
        help="validate command lines offline, one verdict per line",
        description="Validate command lines without running them.",
        epilog=_CHECK_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_config(check)
    check.add_argument(
        "-q", "--errors-only", action="store_true", help="print only the invalid lines"
    )
    check.add_argument("file", nargs="?", metavar="FILE", help="file of commands (default: stdin)")
    check.set_defaults(handler=_check)
    return parser


def _add_config(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="TOML configuration (motors' speed and degree scale); see docs/configuration.md",
    )


def _simulate(args: argparse.Namespace) -> int:
    from halfstep.cli.simulate import parse_seconds, read_script, run_script

    config = load_config(args.config)
    until_ns = None
    if args.until is not None:
        until_ns = parse_seconds(args.until)
        if until_ns is None:
            raise HalfstepError(f"--until must be plain decimal seconds, got {args.until!r}")
    name = args.script or "<stdin>"
    if args.script is None:
        script = read_script(sys.stdin, name)
    else:
        try:
            with open(args.script, encoding="utf-8", errors="surrogateescape") as file:
                script = read_script(file, name)
        except OSError as error:
            raise HalfstepError(f"{name}: cannot read it: {error.strerror or error}") from None
    out = sys.stdout
    run_script(script, config.arm, out.write, trace=args.trace, until_ns=until_ns)
    out.flush()
    return EXIT_OK


def _check(args: argparse.Namespace) -> int:
    from halfstep.cli.check import check_lines

    config = load_config(args.config)
    out = sys.stdout
    if args.file is None:
        invalid = check_lines(sys.stdin.buffer, config.arm, out.write, errors_only=args.errors_only)
    else:
        try:
            with open(args.file, "rb") as file:
                invalid = check_lines(file, config.arm, out.write, errors_only=args.errors_only)
        except OSError as error:
            raise HalfstepError(f"{args.file}: cannot read it: {error.strerror or error}") from None
    out.flush()
    return EXIT_INVALID if invalid else EXIT_OK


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
