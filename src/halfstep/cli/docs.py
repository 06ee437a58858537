"""``halfstep docs [PAGE]``: the documentation, wherever halfstep is installed.

The pages (README.md and docs/*.md) ship inside the package, as
``halfstep/docs/`` (pyproject.toml, the wheel's force-include), so a user who
installed with pip can read what ``--help`` points to. From a source
checkout (an editable install) they are read from the checkout's docs/.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from halfstep.cli.common import EXIT_OK, subparser
from halfstep.errors import HalfstepError

_PACKAGE = Path(__file__).resolve().parents[1]  # src/halfstep, or site-packages/halfstep
README = "README"


def docs_folder() -> Path:
    """Where the pages are: inside the package (installed), else the source checkout."""
    shipped = _PACKAGE / "docs"
    if shipped.is_dir():
        return shipped
    checkout = _PACKAGE.parents[1] / "docs"  # src/halfstep -> the checkout's docs/
    if checkout.is_dir():
        return checkout
    raise HalfstepError(f"the documentation is not installed: no {shipped}")


def pages(folder: Path) -> dict[str, Path]:
    """Each page by name (``protocol`` for protocol.md; ``README`` for the overview)."""
    readme = folder / "README.md"
    if not readme.is_file():
        readme = folder.parent / "README.md"  # a checkout: beside docs/
    found = {README: readme} if readme.is_file() else {}
    found.update((path.stem, path) for path in sorted(folder.glob("*.md")) if path != readme)
    return found


def title(path: Path) -> str:
    """The page's first heading, without its '#'."""
    with open(path, encoding="utf-8") as file:
        for line in file:
            if line.startswith("#"):
                return line.lstrip("#").strip()
    return ""


_EPILOG = """\
examples:
  halfstep docs                     the pages, one a line, with their titles
  halfstep docs protocol            the command language, every rule and message
  halfstep docs check | less        any page, through a pager

The pages, in Markdown, are installed with halfstep: the overview (README)
and one page a subject.

exit status: 0, or 2 for a page that does not exist.
"""


_DESCRIPTION = "Print a page of halfstep's documentation, or list the pages."


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparser(commands, "docs", _DESCRIPTION, _EPILOG)
    parser.add_argument(
        "page", nargs="?", metavar="PAGE", help="a page, such as protocol (default: list them)"
    )
    parser.set_defaults(handler=run_command)


def run_command(args: argparse.Namespace) -> int:
    found = pages(docs_folder())
    out = sys.stdout
    if args.page is None:
        width = max(len(name) for name in found)
        for name, path in found.items():
            out.write(f"{name:<{width}}  {title(path)}\n")
        return EXIT_OK
    name = args.page.removesuffix(".md").removeprefix("docs/")
    page = {key.lower(): value for key, value in found.items()}.get(name.lower())
    if page is None:
        raise HalfstepError(f"no page {args.page!r}; the pages are {', '.join(found)}")
    out.write(page.read_text(encoding="utf-8"))
    return EXIT_OK
