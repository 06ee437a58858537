"""The README's tour, run against a real ``halfstep serve``, as a new user types it.

The tour's ``halfstep send`` lines are run in order (with the test server's
port), a pause between them standing for the typing; each must print exactly
what the README shows. Then the whole tour again: the counters add up, as
the README says.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TYPING_S = 0.7  # a person types the next command: the 0.455 s move is over


def tour() -> list[tuple[str, str]]:
    """The tour block's ``halfstep send`` commands and the output shown for each."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text[text.index("## A tour") :]
    block = section[section.index("```\n") + 4 :]
    block = block[: block.index("```\n")]
    steps: list[tuple[str, list[str]]] = []
    for line in block.splitlines():
        if line.startswith("$ "):
            steps.append((line[2:], []))
        elif steps:
            steps[-1][1].append(line)
    return [
        (command, "\n".join(out).strip() + "\n")
        for command, out in steps
        if "halfstep send" in command
    ]


@pytest.fixture
def server() -> Iterator[int]:
    """``halfstep serve`` on a free port; its port."""
    command = [sys.executable, "-m", "halfstep", "serve", "--port", "0", "--no-http"]
    process = subprocess.Popen(
        [*command, "--realtime", "off"],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert process.stderr is not None
        for line in process.stderr:
            if (started := re.search(r"serving on [0-9.]+:(\d+)", line)) is not None:
                break
        else:
            pytest.fail("halfstep serve did not start")
        yield int(started.group(1))
    finally:
        process.terminate()
        assert process.wait(30) == 0
        if process.stderr is not None:
            process.stderr.close()


def test_the_tour_talks_to_the_backend_with_halfstep_send_not_nc() -> None:
    steps = tour()
    assert [command for command, _ in steps] == [
        ".venv/bin/halfstep send 'C!W!0,L,D,40,1'",
        ".venv/bin/halfstep send 'I!!'",
    ]
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "counters add up" in text
    assert "-910" in text


def test_the_tour_prints_what_the_readme_shows_and_a_second_run_adds_up(server: int) -> None:
    halfstep = [sys.executable, "-m", "halfstep"]
    for run in (1, 2):
        for command, shown in tour():
            words = command.split(" ", 2)  # .venv/bin/halfstep send 'LINE'
            line = words[2].strip("'")
            done = subprocess.run(
                [*halfstep, "send", "--port", str(server), line],
                capture_output=True,
                text=True,
                timeout=60,
                check=False,
            )
            assert done.returncode == 0, done.stderr
            expected = shown if run == 1 else re.sub(r"0:-455\b", "0:-910", shown)
            assert done.stdout == expected
            time.sleep(TYPING_S)
