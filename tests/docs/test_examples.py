"""Every shell example in the docs runs and prints what the page shows.

A fenced block's lines that start with ``$ `` are commands (a here-document
runs to its ``EOF`` line); the lines after a command, up to the next one, are
its output. Commands run with bash, in order within a block, in a scratch
folder that sees the project's ``examples/``, with the venv's ``halfstep`` on
the PATH. Examples that need a running server or the network are left out.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# Examples that talk to a live server, build the venv, or stand for a user's program.
SKIP = re.compile(
    r"\bnc\b|halfstep (serve|send|shell)|halfstep play (?!--dry-run)|halfstep pose (go|save)"
    r"|make |sleep |your-frontend|<space>"
)


@dataclass(frozen=True)
class Example:
    page: str
    line: int
    command: str
    output: str


def _blocks(text: str) -> list[tuple[int, list[str]]]:
    blocks, inside, start, lines = [], False, 0, []
    for number, line in enumerate(text.splitlines(), start=1):
        if line.startswith("```"):
            if inside:
                blocks.append((start, lines))
            inside, start, lines = not inside, number, []
        elif inside:
            lines.append(line)
    return blocks


def _examples(page: Path) -> list[list[Example]]:
    found = []
    for start, lines in _blocks(page.read_text(encoding="utf-8")):
        examples: list[Example] = []
        i = 0
        while i < len(lines):
            if not lines[i].startswith("$ "):
                i += 1
                continue
            at = start + i + 1
            command = [lines[i][2:]]
            heredoc = "<<'EOF'" in lines[i]
            while heredoc or command[-1].endswith("\\"):
                i += 1
                command.append(lines[i])
                if heredoc and lines[i] == "EOF":
                    heredoc = False
            i += 1
            output = []
            while i < len(lines) and not lines[i].startswith("$ "):
                output.append(lines[i])
                i += 1
            examples.append(Example(page.name, at, "\n".join(command), "\n".join(output)))
        if examples:
            found.append(examples)
    return found


def _runnable(block: list[Example]) -> bool:
    return not any(SKIP.search(e.command) for e in block)


# Blocks of one page run in order in one scratch folder: a later block may use
# a file an earlier one wrote (check.md's commands.txt).
BY_PAGE = {page.name: [b for b in _examples(page) if _runnable(b)] for page in PAGES}


@pytest.mark.parametrize("page", [name for name, blocks in BY_PAGE.items() if blocks])
def test_example_output_matches_the_page(page: str, tmp_path: Path) -> None:
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    (tmp_path / "tmp").mkdir()
    bin_dir = str(Path(sys.executable).parent)
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ.get('PATH', '')}"}
    for example in (e for block in BY_PAGE[page] for e in block):
        command = example.command.replace(".venv/bin/halfstep", "halfstep")
        # The pages write scratch files in /tmp; each run gets its own, so runs
        # on one machine at once never read each other's files.
        command = command.replace("/tmp/", f"{tmp_path}/tmp/")
        done = subprocess.run(
            ["bash", "-c", command],
            cwd=tmp_path,
            env=env,
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        shown = [line.rstrip() for line in example.output.splitlines()]
        printed = [
            line.rstrip().replace(f"{tmp_path}/tmp/", "/tmp/") for line in done.stdout.splitlines()
        ]
        assert printed == shown, f"{example.page}:{example.line}: {example.command}"


def test_the_docs_have_examples_to_run() -> None:
    assert sum(len(blocks) for blocks in BY_PAGE.values()) >= 20
