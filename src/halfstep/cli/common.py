"""What every subcommand shares: exit statuses and the ``--config`` option."""

from __future__ import annotations

import argparse

EXIT_OK = 0
EXIT_INVALID = 1  # check found an invalid line; send got an ERR
EXIT_USAGE = 2  # bad options, unreadable or malformed files


def add_config_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="TOML configuration (motors' speed and degree scale); see docs/configuration.md",
    )


def subparser(
    commands: argparse._SubParsersAction[argparse.ArgumentParser],
    name: str,
    *,
    help: str,
    description: str,
    epilog: str,
) -> argparse.ArgumentParser:
    """A subcommand whose description and epilog keep their line breaks."""
    return commands.add_parser(
        name,
        help=help,
        description=description,
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
