"""Start-up cost: what ``--help``, ``check`` and ``simulate`` import (docs/performance.md).

Timing is measured in bench/startup.py, not asserted here; what is asserted
is the cause of a slow start: modules that these commands never use. Each
command runs in a fresh interpreter, which then lists what it loaded.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from halfstep.cli.common import COMMANDS
from halfstep.cli.main import build_parser

# Loaded only by the commands that talk to a server or are one.
HEAVY = (
    "asyncio",
    "multiprocessing",
    "socket",
    "selectors",
    "aiohttp",
    "matplotlib",
    "halfstep.server",
    "halfstep.realtime",
    "halfstep.client",
    "halfstep.web",
    "halfstep.robots",
    "halfstep.cli.serve",
    "halfstep.cli.send",
    "halfstep.cli.shell",
    "halfstep.cli.play",
    "halfstep.cli.pose",
    "halfstep.cli.plot",
)

PROBE = """\
import json, sys
from halfstep.cli.main import main
try:
    main(sys.argv[1:])
except SystemExit:
    pass
print(json.dumps(sorted(sys.modules)), file=sys.stderr)
"""


def loaded(tmp_path: Path, *argv: str, stdin: str = "") -> set[str]:
    result = subprocess.run(
        [sys.executable, "-c", PROBE, *argv],
        input=stdin,
        capture_output=True,
        text=True,
        cwd=tmp_path,
        check=False,
        timeout=60,
    )
    return set(json.loads(result.stderr.splitlines()[-1]))


@pytest.mark.parametrize(
    ("argv", "stdin"),
    [
        (["--help"], ""),
        (["check"], "C!W!0,L,D,40,1\n"),
        (["simulate"], "0 C!W!0,L,H,200,1\n0.1 I!!\n0.2005 I!!\n"),
        (["simulate", "--trace"], "0 C!W!0,L,H,200,1\n"),
        (["check", "--help"], ""),
    ],
)
def test_offline_commands_load_nothing_of_the_server_or_the_client(
    tmp_path: Path, argv: list[str], stdin: str
) -> None:
    modules = loaded(tmp_path, *argv, stdin=stdin)
    heavy = sorted(m for m in modules if m.split(".")[0] in HEAVY or m.startswith(HEAVY))
    assert heavy == []


# Every driver's table, so every driver's settings are read.
DRIVERS_CONFIG = """\
robot = "klipper"

[klipper]
serial = "/dev/ttyACM0"

[klipper.motor.1]
step_pin = "PF0"
dir_pin = "PF1"

[motor.2.driver]
kind = "none"

[avr]
serial = "/dev/ttyUSB0"
"""


@pytest.mark.parametrize(
    ("argv", "stdin"),
    [
        (["check", "--config", "arm.toml"], "C!W!0,L,D,40,1\n"),
        (["simulate", "--config", "arm.toml"], "0 C!W!0,L,H,200,1\n0.1 I!!\n"),
    ],
)
def test_reading_the_drivers_tables_loads_no_driver(
    tmp_path: Path, argv: list[str], stdin: str
) -> None:
    """The drivers' settings are the configuration's (src/halfstep/config/):
    reading them imports nothing of ``halfstep.robots``."""
    (tmp_path / "arm.toml").write_text(DRIVERS_CONFIG, encoding="utf-8")
    modules = loaded(tmp_path, *argv, stdin=stdin)
    assert {"halfstep.config.klipper", "halfstep.config.gpio", "halfstep.config.avr"} <= modules
    heavy = sorted(m for m in modules if m.split(".")[0] in HEAVY or m.startswith(HEAVY))
    assert heavy == []


def test_a_command_loads_its_own_module(tmp_path: Path) -> None:
    assert "halfstep.cli.serve" in loaded(tmp_path, "serve", "--help")
    assert "halfstep.cli.send" in loaded(tmp_path, "send", "--help")


def test_each_commands_line_of_help_is_its_modules() -> None:
    parser = build_parser()  # every command's module, in full
    (commands,) = (a for a in parser._actions if a.dest == "command")
    helps = {choice.dest: choice.help for choice in commands._choices_actions}
    assert helps == COMMANDS
