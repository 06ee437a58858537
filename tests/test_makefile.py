"""The Makefile's choice of Python (tools/find-pythons) and its hint when there is none.

Fake interpreters on a PATH of their own and a fake ``~/.pyenv`` stand in
for the machine's: each answers the script's question as a real one would,
or fails as a pyenv shim for an inactive version does.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
FIND = ROOT / "tools" / "find-pythons"
MAKE = shutil.which("make")


def fake_python(path: Path, version: str | None) -> Path:
    """An interpreter of ``version`` ("3.12"), too old ("3.9"), or a failing shim (None)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if version is None:
        body = f'echo "pyenv: {path.name}: command not found" >&2\nexit 127\n'
    elif tuple(map(int, version.split("."))) < (3, 11):
        body = "exit 1\n"  # what the script's question does on an old Python
    else:
        body = f'echo "{version} {path}"\n'
    path.write_text(f"#!/bin/sh\n{body}")
    path.chmod(0o755)
    return path


def run_find(tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {"PATH": str(tmp_path / "bin"), "HOME": str(tmp_path / "home")}
    return subprocess.run(
        ["/bin/sh", str(FIND), *args], capture_output=True, text=True, env=env, check=False
    )


def test_the_newest_name_on_path_comes_first_and_shims_and_old_ones_are_skipped(
    tmp_path: Path,
) -> None:
    bin_ = tmp_path / "bin"
    fake_python(bin_ / "python3.13", None)  # a pyenv shim, 3.13 not active
    fake_python(bin_ / "python3.12", "3.12")
    fake_python(bin_ / "python3", "3.9")
    pyenv = tmp_path / "home" / ".pyenv" / "versions"
    fake_python(pyenv / "3.9.18" / "bin" / "python3", "3.9")
    fake_python(pyenv / "3.12.1" / "bin" / "python3", "3.12")  # the same version again
    fake_python(pyenv / "3.13.0" / "bin" / "python3", "3.13")
    found = run_find(tmp_path)
    assert found.returncode == 0, found.stderr
    assert found.stdout.splitlines() == [
        f"3.12 {bin_ / 'python3.12'}",
        f"3.13 {pyenv / '3.13.0' / 'bin' / 'python3'}",
    ]
    first = run_find(tmp_path, "--first")
    assert first.stdout == f"{bin_ / 'python3.12'}\n"


def test_python3_is_taken_when_it_is_new_enough(tmp_path: Path) -> None:
    fake_python(tmp_path / "bin" / "python3", "3.13")  # Debian 13: python3 only
    assert run_find(tmp_path, "--first").stdout == f"{tmp_path / 'bin' / 'python3'}\n"


def test_none_found_is_status_1_and_no_output(tmp_path: Path) -> None:
    fake_python(tmp_path / "bin" / "python3", "3.9")
    found = run_find(tmp_path)
    assert (found.returncode, found.stdout) == (1, "")


@pytest.mark.skipif(MAKE is None, reason="make is not installed")
@pytest.mark.parametrize("target", ["venv", "test-pythons"])
def test_make_says_what_to_do_when_no_python_is_found(tmp_path: Path, target: str) -> None:
    assert MAKE is not None
    fake_python(tmp_path / "bin" / "python3", "3.9")
    venv = tmp_path / "venv"
    env = {"PATH": str(tmp_path / "bin"), "HOME": str(tmp_path / "home")}
    result = subprocess.run(
        [MAKE, "-s", "-C", str(ROOT), target, f"VENV={venv}"],
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    assert result.returncode != 0
    assert "make: no Python 3.11 or newer found" in result.stderr
    assert "make PYTHON=/path/to/python3.12" in result.stderr
    assert not venv.exists()


def test_the_make_variable_python_wins(tmp_path: Path) -> None:
    assert MAKE is not None
    chosen = fake_python(tmp_path / "elsewhere" / "python", "3.12")
    result = subprocess.run(
        [MAKE, "-n", "-C", str(ROOT), "venv", f"VENV={tmp_path / 'venv'}", f"PYTHON={chosen}"],
        capture_output=True,
        text=True,
        env={**os.environ},
        check=False,
    )
    assert f"{chosen} -m venv {tmp_path / 'venv'}" in result.stdout


def test_test_pythons_leaves_out_the_versions_it_is_told_to(tmp_path: Path) -> None:
    assert MAKE is not None
    fake_python(tmp_path / "bin" / "python3.12", "3.12")
    env = {"PATH": str(tmp_path / "bin"), "HOME": str(tmp_path / "home")}
    result = subprocess.run(
        [MAKE, "-s", "-C", str(ROOT), "test-pythons", "SKIP_PYTHONS=3.11 3.12"],
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    assert (result.returncode, result.stdout) == (0, "== Python 3.12: left out (SKIP_PYTHONS)\n")
