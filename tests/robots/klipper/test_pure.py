"""The klipper driver's pure modules stay pure (docs/klipper.md, section 9).

``axis``, ``endstop``, ``feed``, ``fitting``, ``runstate``, ``report`` and the wire's ``codec``,
``transport`` and ``clocksync`` read no clock and touch no port: every
instant is an argument. Checked on their source: no import of the clock,
I/O or concurrency, and none of the driver's shell modules.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from halfstep.robots import klipper

PURE = (
    "axis",
    "endstop",
    "feed",
    "fitting",
    "runstate",
    "report",
    "codec",
    "transport",
    "clocksync",
)
SHELL = ("driver", "link", "connect", "hostclock", "serialport")
FORBIDDEN = frozenset(
    {"time", "os", "select", "selectors", "socket", "threading", "asyncio", "serial", "signal"}
)


def imports(module: str) -> list[str]:
    path = Path(klipper.__file__).parent / f"{module}.py"
    found: list[str] = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.append(node.module)
    return found


@pytest.mark.parametrize("module", PURE)
def test_a_pure_module_imports_no_clock_no_io_and_no_shell(module: str) -> None:
    names = imports(module)
    assert names, "the check must see the module's imports"
    assert [n for n in names if n.split(".")[0] in FORBIDDEN] == []
    assert [n for n in names if n.removeprefix("halfstep.robots.klipper.") in SHELL] == []


def test_only_hostclock_reads_the_os_clock() -> None:
    folder = Path(klipper.__file__).parent
    readers = sorted(p.stem for p in folder.glob("*.py") if "time" in imports(p.stem))
    assert readers == ["hostclock"]
