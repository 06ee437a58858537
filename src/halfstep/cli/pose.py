"""``halfstep pose list|save|go|delete``: named poses from the command line (docs/teach.md).

The poses are the web panel's, in the same file (``halfstep.poses``). ``go``
reads the counters (``I!!``), then sends the one set that brings every motor
to the pose (``poses.move_to``).
"""

from __future__ import annotations

import argparse
import enum
import time
from pathlib import Path

from halfstep.cli.common import EXIT_INVALID, EXIT_OK, add_config_option, subparser
from halfstep.cli.send import add_connection_options, connection_options
from halfstep.cli.stopping import stop_after_ctrl_c
from halfstep.client import Client
from halfstep.config import load_config
from halfstep.config.table import values
from halfstep.errors import HalfstepError
from halfstep.poses import PoseFile, move_ns, move_to, poses_path
from halfstep.protocol.arm import NS_PER_S, ArmSpec
from halfstep.protocol.replies import Error, format_reply

# How often ``go --wait`` reads the counters, and how long past the move's
# own time it waits at most (a busy machine, a slow robot).
_POLL_S = 0.05
_WAIT_MARGIN_S = 5.0


class PoseAction(enum.StrEnum):
    LIST = "list"
    SAVE = "save"
    GO = "go"
    DELETE = "delete"


_DESCRIPTION = (
    "Named poses: the six counters under a name, in a file beside the "
    "configuration, shared with the web panel."
)


_EPILOG = """\
examples:
  halfstep pose list
  halfstep pose save home                 the arm's counters now, as 'home'
  halfstep pose go home                   every motor there, all arriving together
  halfstep pose go home --full-speed --wait
  halfstep pose delete home

Poses live in a file beside the configuration: arm.toml's are in
arm.poses.toml; with no --config, in $XDG_CONFIG_HOME/halfstep/poses.toml
(~/.config/halfstep/poses.toml). $HALFSTEP_POSES or --poses name another.
The web panel's poses are the same file ('halfstep docs teach').

'go' reads the counters (I!!) and sends one set, C!W!, moving each motor the
half-steps to the pose: each at its own period so that all arrive together,
or with --full-speed all at period 1.

Ctrl-C during 'go' (with --wait or not) stops every motor, the chain left
empty, as play does.

exit status: 0 done, 1 the server refused the move (ERR), 2 no such pose, a
bad file or name, or the server cannot be reached, 130 on Ctrl-C.
"""


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparser(commands, "pose", _DESCRIPTION, _EPILOG)
    parser.add_argument("action", choices=values(PoseAction), help="what to do")
    parser.add_argument("name", nargs="?", metavar="NAME", help="the pose (all but list)")
    add_connection_options(parser)
    add_config_option(parser)
    parser.add_argument(
        "--poses", metavar="FILE", help="the poses file (default: beside the configuration)"
    )
    parser.add_argument(
        "--full-speed",
        action="store_true",
        help="go: every motor at period 1 (default: each at its own period, all arriving together)",
    )
    parser.add_argument(
        "--wait", action="store_true", help="go: return once every motor is at the pose"
    )
    parser.set_defaults(handler=run_command)


def run_command(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    path = Path(args.poses) if args.poses else poses_path(config.source)
    poses = PoseFile(path)
    action = PoseAction(args.action)
    if action is PoseAction.LIST:
        return _list(poses)
    if args.name is None:
        raise HalfstepError(f"pose {action}: which pose? give its NAME")
    if action is PoseAction.DELETE:
        if not poses.delete(args.name):
            raise HalfstepError(f"no pose {args.name!r} in {path}")
        print(f"deleted {args.name}")
        return EXIT_OK
    with Client(
        args.host, args.port, args.timeout, arm=config.arm, **connection_options(args)
    ) as client:
        if action is PoseAction.SAVE:
            counters = client.counters()
            poses.save(args.name, counters)
            print(f"saved {args.name} = {_show(counters)} in {path}")
            return EXIT_OK
        try:
            return _go(args, client, poses, config.arm)
        except KeyboardInterrupt:
            # Ctrl-C means stop (cli/stopping.py): the move may be under way.
            return stop_after_ctrl_c(client, f" going to {args.name}")


def _go(args: argparse.Namespace, client: Client, poses: PoseFile, arm: ArmSpec) -> int:
    target = poses.get(args.name)
    counters = client.counters()
    command = move_to(counters, target, arm, together=not args.full_speed)
    if command is None:
        print(f"already at {args.name}")
        return EXIT_OK
    reply = client.send(command)
    print(f"{command} {format_reply(reply)}", flush=True)
    if isinstance(reply, Error):
        return EXIT_INVALID
    if args.wait:
        _wait(client, target, move_ns(counters, target, arm))
    return EXIT_OK


def _list(poses: PoseFile) -> int:
    found = poses.load()
    print(f"# {poses.path}")
    if not found:
        print("# no poses yet: 'halfstep pose save NAME', or Save pose in the web panel")
    width = max((len(name) for name in found), default=0)
    for name, counters in sorted(found.items()):
        print(f"{name:<{width}}  {_show(counters)}")
    return EXIT_OK


def _show(counters: tuple[int, ...]) -> str:
    return " ".join(f"{m}:{n}" for m, n in enumerate(counters))


def _wait(client: Client, target: tuple[int, ...], longest_ns: int) -> None:
    limit_s = longest_ns / NS_PER_S + _WAIT_MARGIN_S
    deadline = time.monotonic() + limit_s
    while (counters := client.counters()) != target:
        if time.monotonic() > deadline:
            raise HalfstepError(f"not at the pose after {limit_s:.1f} s: {_show(counters)}")
        time.sleep(_POLL_S)
    print(f"at {_show(counters)}")
