"""``halfstep token``: the tokens a server accepts (docs/server.md, "Security").

``new NAME`` makes a random token, prints it once on standard output and
stores only its hash: in the tokens file (``--file``, or the configuration's
``[auth] tokens_file``), created readable by its owner only. With neither it
prints the ``[auth.tokens]`` entry to paste into the configuration instead.
``list`` prints the names, ``remove NAME`` drops one.
"""

from __future__ import annotations

import argparse
import sys

from halfstep.cli.common import EXIT_OK, add_config_option, subparser
from halfstep.config import load_config
from halfstep.errors import HalfstepError

_DESCRIPTION = (
    "Make, list or remove the named tokens 'halfstep serve' accepts from clients off loopback."
)


_EPILOG = """\
examples:
  halfstep token new laptop --file /etc/halfstep/tokens
  halfstep token new phone --config arm.toml   into the file [auth] tokens_file names
  halfstep token list --config arm.toml
  halfstep token remove phone --config arm.toml

The token is printed once, on standard output: keep it where the client
reads it (HALFSTEP_TOKEN, or a file for --token-file). Only its hash is
stored; a lost token cannot be shown again: remove it and make a new one.
A server reads its tokens when it starts.
"""


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparser(commands, "token", _DESCRIPTION, _EPILOG)
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    new = actions.add_parser("new", help="make a token, print it once, store its hash")
    new.add_argument("name", metavar="NAME", help="what the token is called in logs and panel")
    listing = actions.add_parser("list", help="the names of the stored tokens")
    remove = actions.add_parser("remove", help="drop a token: its clients are refused")
    remove.add_argument("name", metavar="NAME")
    for sub in (new, listing, remove):
        sub.add_argument("--file", metavar="FILE", help="the tokens file (NAME HASH lines)")
        add_config_option(sub)
    parser.set_defaults(handler=run_command)


def _tokens_file(args: argparse.Namespace, required: bool) -> str | None:
    if args.file is not None:
        return str(args.file)
    path = load_config(args.config).auth.tokens_file if args.config else None
    if path is None and required:
        raise HalfstepError(
            "no tokens file: pass --file FILE, or --config with an [auth] tokens_file"
        )
    return path


def run_command(args: argparse.Namespace) -> int:
    from halfstep.server import auth

    if args.action == "new":
        path = _tokens_file(args, required=False)
        token = auth.new_token()
        stored = auth.hash_token(token)
        if path is not None:
            auth.add_token_to_file(path, args.name, stored)
            where = f"its hash is in {path}"
        else:
            auth.StoredToken.parse(args.name, stored, "NAME")  # the name's check
            where = (
                "no tokens file, so add its hash to the configuration:\n"
                f'[auth.tokens]\n{args.name} = "{stored}"'
            )
        print(token)
        print(
            f"halfstep: token {args.name!r} made; this is the only time it is shown; {where}",
            file=sys.stderr,
        )
        return EXIT_OK
    path = _tokens_file(args, required=True)
    assert path is not None
    if args.action == "list":
        for token_entry in auth.read_tokens_file(path):
            print(token_entry.name)
        return EXIT_OK
    auth.remove_token_from_file(path, args.name)
    print(f"halfstep: token {args.name!r} removed from {path}", file=sys.stderr)
    return EXIT_OK
