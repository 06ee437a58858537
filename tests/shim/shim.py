"""Build the gpiochip LD_PRELOAD shim (gpiochip_shim.c) and read its log."""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

SOURCE = Path(__file__).with_name("gpiochip_shim.c")


def build(directory: Path) -> Path:
    """Compile the shim into ``directory``; skip the test with the reason if it cannot."""
    compiler = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if compiler is None:
        pytest.skip("no C compiler (cc, gcc or clang) to build the gpiochip shim")
    target = directory / "gpiochip_shim.so"
    result = subprocess.run(
        [
            compiler,
            "-shared",
            "-fPIC",
            "-O2",
            "-Wall",
            "-o",
            str(target),
            str(SOURCE),
            "-ldl",
            "-lpthread",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    if result.returncode != 0:
        if "linux/gpio.h" in result.stderr:  # no kernel headers here: nothing to test against
            pytest.skip(f"no <linux/gpio.h> to build the shim: {result.stderr.strip()[:300]}")
        # Anything else is a fault of the shim's own source: a skip would hide it.
        pytest.fail(f"the gpiochip shim does not compile: {result.stderr.strip()[:2000]}")
    return target


@dataclass(frozen=True, slots=True)
class Change:
    ns: int
    chip: int
    line: int
    value: int


def read_log(path: Path) -> list[Change]:
    changes = []
    if not path.exists():
        return changes
    for text in path.read_text().splitlines():
        ns, chip, line, value = (int(field) for field in text.split())
        changes.append(Change(ns, chip, line, value))
    return changes


def steps(
    changes: list[Change], step: int, direction: int, *, chip: int = 0
) -> list[tuple[int, int]]:
    """Each rising edge of line ``step`` with the value of line ``direction`` then."""
    made = []
    dir_value = 0
    level = 0
    for change in changes:
        if change.chip != chip:
            continue
        if change.line == direction:
            dir_value = change.value
        elif change.line == step:
            if change.value and not level:
                made.append((change.ns, dir_value))
            level = change.value
    return made
