"""The layers of docs/architecture.md hold (its table, "The layers").

Two rules. Every module of ``src/halfstep`` imports, of halfstep, only its own
layer and the parts its row of the table names: the test reads the table
itself, so the document and the rule cannot drift apart. And the pure
packages, ``halfstep.protocol`` and ``halfstep.engine``, take time as an
argument and do no I/O, so they import nothing of I/O, concurrency or the
clock: checked statically on their source, and by importing them in a fresh
interpreter.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import inspect
import json
import re
import subprocess
import sys
from collections.abc import Mapping
from dataclasses import dataclass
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
import importlib, json, sys
before = set(sys.modules)
for name in sys.argv[1:]:
    importlib.import_module(name)
print(json.dumps({"before": sorted(before), "after": sorted(sys.modules)}))
"""


def loaded_by(*modules: str) -> tuple[set[str], set[str]]:
    """What a fresh interpreter had loaded before, and after, importing ``modules``."""
    result = subprocess.run(
        [sys.executable, "-c", PROBE, *modules],
        capture_output=True,
        text=True,
        check=True,
        timeout=30,
    )
    found = json.loads(result.stdout)
    return set(found["before"]), set(found["after"])


def pure_modules() -> list[str]:
    return [name for name in source_modules() if name.startswith(PURE_PACKAGES)]


# The modules beside the Session (docs/architecture.md, "The session"): pure
# like it, and none of them loaded by a driver, which gets the plan only.
SESSION_PARTS = ("outcomes", "reading", "rates", "relay")


def test_importing_the_pure_packages_loads_no_io_modules() -> None:
    modules = pure_modules()
    before, after = loaded_by(*modules)
    session = {"halfstep.engine.session", *(f"halfstep.engine.{m}" for m in SESSION_PARTS)}
    assert {*session, "halfstep.protocol.parser"} <= set(modules) <= after
    assert sorted((after - before) & set(NOT_LOADED)) == []


@pytest.mark.parametrize(
    ("importing", "not_loaded"),
    [
        # A driver gets the plan, not the engine that makes it.
        (
            ("halfstep.robots.klipper.driver", "halfstep.robots.gpio.driver", "halfstep.robots"),
            (
                "halfstep.engine.engine",
                "halfstep.engine.chain",
                "halfstep.engine.motions",
                "halfstep.engine.session",
                *(f"halfstep.engine.{m}" for m in SESSION_PARTS),
                "halfstep.realtime",
            ),
        ),
        # The web looks through the read API, and needs nothing of the
        # real-time shell: it catches StepClockStopped from halfstep.errors.
        (
            ("halfstep.web", "halfstep.web.ws", "halfstep.web.stream", "halfstep.web.status"),
            (
                "halfstep.engine.engine",
                "halfstep.engine.chain",
                "halfstep.engine.motions",
                "halfstep.engine.session",
                "halfstep.realtime",
            ),
        ),
        # So does the MQTT bridge.
        (
            ("halfstep.mqtt.serving", "halfstep.mqtt.bridge", "halfstep.mqtt.backend"),
            (
                "halfstep.engine.engine",
                "halfstep.engine.session",
                "halfstep.realtime",
                "halfstep.web",
            ),
        ),
        # The configuration, the drivers' tables with it, loads no driver.
        (
            ("halfstep.config", "halfstep.config.gpio", "halfstep.config.klipper"),
            ("halfstep.robots", "halfstep.engine", "halfstep.realtime"),
        ),
    ],
    ids=["drivers", "web", "mqtt", "config"],
)
def test_a_layer_loads_only_what_it_uses(
    importing: tuple[str, ...], not_loaded: tuple[str, ...]
) -> None:
    """The static rule holds at run time too: ``halfstep.engine``'s
    ``__init__`` loads its names lazily, so importing the plan or the read
    API loads nothing else of the engine."""
    _, after = loaded_by(*importing)
    assert set(importing) <= after
    assert sorted(m for m in after if m.startswith(not_loaded)) == []


@pytest.mark.parametrize("package", ["halfstep.engine"])
def test_a_lazy_package_gives_every_name_it_lists(package: str) -> None:
    namespace: dict[str, object] = {}
    exec(f"from {package} import *", namespace)
    del namespace["__builtins__"]
    module = importlib.import_module(package)
    assert sorted(namespace) == sorted(module.__all__)
    for name, value in namespace.items():
        assert getattr(module, name) is value
        if inspect.isclass(value) or inspect.isfunction(value):
            assert value.__module__.startswith(package + "."), name
    with pytest.raises(AttributeError, match="has no attribute 'Nope'"):
        module.Nope  # noqa: B018 - the attribute is the test


# -- the layers table ---------------------------------------------------------

ARCHITECTURE = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"
TABLE_HEADING = "## The layers, and where to find them"
_TICKED = re.compile(r"`([^`]+)`")


@dataclass(frozen=True, slots=True)
class Part:
    """A folder (``prefix``: all of it) or one module (only itself) of halfstep."""

    name: str
    prefix: bool

    def holds(self, module: str) -> bool:
        return module == self.name or (self.prefix and module.startswith(self.name + "."))


@dataclass(frozen=True, slots=True)
class Layer:
    row: int
    members: tuple[Part, ...]
    allowed: tuple[Part, ...]


def part(token: str, packages: frozenset[str]) -> Part:
    """``src/halfstep/robots/``, ``tls.py``, ``engine.plan``: paths from
    ``src/halfstep/``, a folder (ending in ``/``, or a package's dotted name)
    or a module (ending in ``.py``, or a module's dotted name)."""
    path = token.removeprefix("src/").removeprefix("halfstep/")
    if path.endswith("/"):
        return Part("halfstep." + path.strip("/").replace("/", "."), prefix=True)
    if path.endswith(".py"):
        dotted = path.removesuffix(".py").replace("/", ".")
        name = "halfstep" if dotted == "__init__" else "halfstep." + dotted
        return Part(name.removesuffix(".__init__"), prefix=False)
    return Part("halfstep." + path, prefix="halfstep." + path in packages)


def read_layers(markdown: str, packages: frozenset[str]) -> list[Layer]:
    """The rows of the layers table: who is in each, and what each may use.

    ``packages`` are halfstep's packages, to tell ``protocol`` (a folder)
    from ``engine.plan`` (a module) when a name is dotted.
    """
    lines = markdown[markdown.index(TABLE_HEADING) :].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| folder |"))
    layers = []
    for number, line in enumerate(lines[start + 2 :]):
        if not line.startswith("|"):
            break
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
        assert len(cells) == 3, f"row {number + 1}: {len(cells)} columns, not 3"

        members, allowed = (
            tuple(part(token, packages) for token in _TICKED.findall(cell))
            for cell in (cells[0], cells[2])
        )
        layers.append(Layer(number + 1, members, allowed))
    return layers


@dataclass(frozen=True, slots=True)
class Module:
    name: str
    package: bool  # an __init__.py
    source: str


def halfstep_imports(module: Module, known: frozenset[str]) -> list[tuple[int, str]]:
    """``(line, module)`` for every halfstep module ``module`` imports, wherever
    the import is (top level, a function, ``if TYPE_CHECKING``, a ``try``).

    ``from a import b`` imports ``a.b`` when that is a module, ``a`` otherwise;
    relative imports are resolved against ``module``'s package.
    """
    here = module.name if module.package else module.name.rpartition(".")[0]
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(module.source, module.name)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = here.split(".")[: len(here.split(".")) - (node.level - 1)]
                base = ".".join([*anchor, *([base] if base else [])])
            for alias in node.names:
                inner = f"{base}.{alias.name}"
                found.append((node.lineno, inner if inner in known else base))
    return [(line, name) for line, name in found if name.split(".")[0] == "halfstep"]


def layer_of(module: str, layers: list[Layer]) -> Layer | None:
    """The row that names ``module``: the most specific member wins."""
    best: tuple[int, Layer] | None = None
    for layer in layers:
        for member in layer.members:
            if member.holds(module):
                rank = 2 if not member.prefix else 1
                rank = rank * 1000 + member.name.count(".")
                assert best is None or best[0] != rank, f"{module} is in two rows"
                if best is None or rank > best[0]:
                    best = (rank, layer)
    return None if best is None else best[1]


def layering_violations(modules: Mapping[str, Module], layers: list[Layer]) -> list[str]:
    """Every halfstep import the table does not allow, as ``module:line: target``."""
    known = frozenset(modules)
    found: list[str] = []
    for name, module in sorted(modules.items()):
        layer = layer_of(name, layers)
        if layer is None:
            found.append(f"{name}: in no row of the table")
            continue
        for line, target in sorted(set(halfstep_imports(module, known))):
            if layer_of(target, layers) is layer:
                continue
            if not any(p.holds(target) for p in layer.allowed):
                found.append(f"{name}:{line}: {target}")
    return found


def source_modules() -> dict[str, Module]:
    files = package_files("halfstep")
    root = files[0].parent  # src/halfstep/__init__.py comes first
    assert files[0].name == "__init__.py"
    modules = {}
    for path in files:
        parts = ("halfstep", *path.relative_to(root).with_suffix("").parts)
        package = parts[-1] == "__init__"
        name = ".".join(parts[:-1] if package else parts)
        modules[name] = Module(name, package, path.read_text(encoding="utf-8"))
    return modules


def packages_of(modules: Mapping[str, Module]) -> frozenset[str]:
    return frozenset(name for name, module in modules.items() if module.package)


def test_every_module_imports_only_what_its_layer_may_use() -> None:
    modules = source_modules()
    layers = read_layers(ARCHITECTURE.read_text(encoding="utf-8"), packages_of(modules))
    assert len(layers) >= 12, "the table was read"
    assert layering_violations(modules, layers) == []


def test_the_table_names_only_parts_that_exist() -> None:
    modules = source_modules()
    layers = read_layers(ARCHITECTURE.read_text(encoding="utf-8"), packages_of(modules))
    named = [p for layer in layers for p in (*layer.members, *layer.allowed)]
    missing = [p.name for p in named if p.name not in modules]
    assert missing == []
    # Every module is in a row, and every row holds some module.
    assert [m for m in modules if layer_of(m, layers) is None] == []
    assert [
        layer.row for layer in layers if not any(layer_of(m, layers) is layer for m in modules)
    ] == []


# Libraries that one part of halfstep needs, and only it may import (the
# "may use" column says so for aiohttp and the hardware libraries).
THIRD_PARTY_HOMES = {
    "aiohttp": ("halfstep.web",),
    "gpiod": ("halfstep.robots.gpio",),
    "serial": ("halfstep.robots.klipper", "halfstep.robots.avr"),  # pyserial
    "matplotlib": ("halfstep.cli",),
    "paho": ("halfstep.mqtt", "halfstep.cli.fleet"),  # paho-mqtt
}


def outside_imports(module: Module) -> list[tuple[int, str]]:
    """``(line, top-level name)`` of every absolute import outside halfstep."""
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(module.source, module.name)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name.split(".")[0]) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module.split(".")[0]))
    return [(line, name) for line, name in found if name != "halfstep"]


def test_each_library_of_one_part_is_imported_only_there() -> None:
    found = [
        f"{name}:{line}: {library}"
        for name, module in sorted(source_modules().items())
        for line, library in outside_imports(module)
        if library in THIRD_PARTY_HOMES
        and not any(Part(home, prefix=True).holds(name) for home in THIRD_PARTY_HOMES[library])
    ]
    assert found == []
    assert outside_imports(Module("x", False, "import gpiod.line\nfrom aiohttp import web\n")) == [
        (1, "gpiod"),
        (2, "aiohttp"),
    ]


# A table and a package of its own, to show the checker catches what it must.
TOY_TABLE = f"""
{TABLE_HEADING}

| folder | job | may use |
| --- | --- | --- |
| `src/halfstep/errors.py` | the root | nothing |
| `src/halfstep/engine/` | the core | `errors.py` |
| `src/halfstep/robots/` | drivers | `engine.plan`, `errors.py` |
| `src/halfstep/web/`, `halfstep/tools.py` | the panel | `engine.views`, hardware libraries |

After the table.
"""

TOY_SOURCES = {
    "halfstep.errors": (False, ""),
    "halfstep.engine": (True, "from halfstep.engine.session import Session\n"),
    "halfstep.engine.plan": (False, "from halfstep import errors\n"),
    "halfstep.engine.views": (False, "from . import plan\n"),
    "halfstep.engine.session": (False, "import halfstep.engine.plan\n"),
    "halfstep.robots": (True, ""),
    "halfstep.robots.fine": (
        False,
        "import gpiod\nfrom halfstep.engine.plan import Run\nfrom .bad import x\n",
    ),
    "halfstep.robots.bad": (
        False,
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n"
        "    from halfstep.engine.session import Session\n"
        "def late():\n"
        "    from ..engine import session\n"
        "try:\n"
        "    import halfstep.web.app\n"
        "except ImportError:\n"
        "    pass\n",
    ),
    "halfstep.web": (True, ""),
    "halfstep.web.app": (False, "from halfstep.engine.views import View\nfrom .. import tools\n"),
    "halfstep.tools": (False, "from halfstep.engine import Session\n"),
    "halfstep.stray": (False, ""),
}


def toy() -> tuple[dict[str, Module], list[Layer]]:
    modules = {
        name: Module(name, package, source) for name, (package, source) in TOY_SOURCES.items()
    }
    return modules, read_layers(TOY_TABLE, packages_of(modules))


def test_the_table_is_read_row_by_row() -> None:
    _, layers = toy()
    assert [(layer.row, layer.members, layer.allowed) for layer in layers] == [
        (1, (Part("halfstep.errors", False),), ()),
        (2, (Part("halfstep.engine", True),), (Part("halfstep.errors", False),)),
        (
            3,
            (Part("halfstep.robots", True),),
            (Part("halfstep.engine.plan", False), Part("halfstep.errors", False)),
        ),
        (
            4,
            (Part("halfstep.web", True), Part("halfstep.tools", False)),
            (Part("halfstep.engine.views", False),),
        ),
    ]


def test_the_layering_checker_catches_each_kind_of_violation() -> None:
    modules, layers = toy()
    assert layering_violations(modules, layers) == [
        # A driver that reaches past the plan, under TYPE_CHECKING, in a
        # function (relative) and in a try: each is caught, with its line.
        "halfstep.robots.bad:3: halfstep.engine.session",
        "halfstep.robots.bad:5: halfstep.engine.session",
        "halfstep.robots.bad:7: halfstep.web.app",
        # ``from halfstep.engine import Session`` is the engine package itself.
        "halfstep.stray: in no row of the table",
        "halfstep.tools:1: halfstep.engine",
    ]


def test_imports_are_resolved_as_python_resolves_them() -> None:
    modules, _ = toy()
    known = frozenset(modules)
    assert halfstep_imports(modules["halfstep.engine.views"], known) == [
        (1, "halfstep.engine.plan")
    ]
    assert halfstep_imports(modules["halfstep.engine.plan"], known) == [(1, "halfstep.errors")]
    assert halfstep_imports(modules["halfstep.web.app"], known) == [
        (1, "halfstep.engine.views"),
        (2, "halfstep.tools"),
    ]
    assert halfstep_imports(modules["halfstep.robots.fine"], known) == [
        (2, "halfstep.engine.plan"),
        (3, "halfstep.robots.bad"),
    ]
