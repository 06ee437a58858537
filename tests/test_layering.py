"""The pure packages stay pure (docs/architecture.md).

``halfstep.protocol`` and ``halfstep.engine`` take time as an argument and do
no I/O, so they import nothing of I/O, concurrency or the clock. Checked twice:
statically on their source, and by importing them in a fresh interpreter.
"""

from __future__ import annotations

import ast
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

PURE_PACKAGES = ("halfstep.protocol", "halfstep.engine")

FORBIDDEN = frozenset(
    {
        "asyncio",
        "socket",
        "threading",
        "multiprocessing",
        "time",
        "selectors",
        "subprocess",
        "os",
        "io",
        "signal",
        "serial",
        "gpiod",
        "aiohttp",
        "logging",
    }
)

# Modules that must not appear in sys.modules because of the pure packages.
# (time, os and io are loaded by the interpreter itself before any import.)
NOT_LOADED = ("asyncio", "socket", "threading", "selectors")


def package_files(package: str) -> list[Path]:
    spec = importlib.util.find_spec(package)
    assert spec is not None
    assert spec.submodule_search_locations is not None
    (folder,) = spec.submodule_search_locations
    return sorted(Path(folder).rglob("*.py"))


def forbidden_imports(source: str, filename: str = "<source>") -> list[str]:
    """``line: module`` for every import of a forbidden top-level module."""
    found: list[str] = []
    for node in ast.walk(ast.parse(source, filename)):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found += [f"{node.lineno}: {n}" for n in names if n.split(".")[0] in FORBIDDEN]
    return found


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ("import time", ["1: time"]),
        ("import os.path", ["1: os.path"]),
        ("import json, socket as s", ["1: socket"]),
        ("from asyncio import sleep", ["1: asyncio"]),
        ("from logging.handlers import QueueHandler", ["1: logging.handlers"]),
        ("def f():\n    import threading\n", ["2: threading"]),
        ("if True:\n    from io import StringIO\n", ["2: io"]),
        ("try:\n    import gpiod\nexcept ImportError:\n    pass\n", ["2: gpiod"]),
        ("import timeit\nimport osmosis\nfrom . import time\n", []),
        ("from decimal import Decimal\nimport re\n", []),
    ],
    ids=[
        "import",
        "dotted",
        "several",
        "from",
        "from-dotted",
        "nested",
        "in-if",
        "in-try",
        "look-alikes-and-relative",
        "allowed",
    ],
)
def test_the_checker_sees_every_kind_of_import(source: str, expected: list[str]) -> None:
    assert forbidden_imports(source) == expected


@pytest.mark.parametrize("package", PURE_PACKAGES)
def test_pure_sources_import_no_io_nor_clock(package: str) -> None:
    files = package_files(package)
    names = {f.name for f in files}
    assert {"__init__.py", "parser.py" if package.endswith("protocol") else "engine.py"} <= names
    found = {
        str(f.name): hits
        for f in files
        if (hits := forbidden_imports(f.read_text(encoding="utf-8"), str(f)))
    }
    assert found == {}


PROBE = """
import json, sys
before = set(sys.modules)
import halfstep.protocol, halfstep.engine
print(json.dumps({"before": sorted(before), "after": sorted(sys.modules)}))
"""


def test_importing_the_pure_packages_loads_no_io_modules() -> None:
    result = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, check=True, timeout=30
    )
    modules = json.loads(result.stdout)
    before, after = set(modules["before"]), set(modules["after"])
    assert {"halfstep.protocol", "halfstep.engine"} <= after
    assert sorted((after - before) & set(NOT_LOADED)) == []
