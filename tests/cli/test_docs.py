"""``halfstep docs``: the pages --help points to, also where halfstep is installed by pip."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from halfstep.cli.common import COMMANDS
from halfstep.cli.main import main

ROOT = Path(__file__).resolve().parents[2]
PAGES = sorted(path.stem for path in (ROOT / "docs").glob("*.md"))


def test_it_lists_every_page_with_its_title(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["docs"]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in listed] == ["README", *PAGES]
    assert "protocol       The command language" in listed


@pytest.mark.parametrize("page", ["protocol", "protocol.md", "docs/protocol.md", "PROTOCOL"])
def test_it_prints_a_page(page: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["docs", page]) == 0
    assert capsys.readouterr().out == (ROOT / "docs" / "protocol.md").read_text()


def test_readme_is_a_page(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["docs", "readme"]) == 0
    assert capsys.readouterr().out == (ROOT / "README.md").read_text()


def test_an_unknown_page_is_one_line_naming_the_pages(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["docs", "nope"]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err == f"halfstep: no page 'nope'; the pages are {', '.join(['README', *PAGES])}\n"


@pytest.mark.parametrize("command", [None, *sorted(COMMANDS)])
def test_help_names_pages_the_user_has_not_paths_of_a_checkout(
    command: str | None, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit):
        main(["--help"] if command is None else [command, "--help"])
    out = capsys.readouterr().out
    assert re.findall(r"\S*docs/\S*|\S+\.md\b", out) == []
    for page in re.findall(r"'halfstep docs (\w+)", out):
        assert page == "README" or page in PAGES, page


def test_the_wheel_carries_the_pages_and_docs_reads_them_there(tmp_path: Path) -> None:
    built = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", str(ROOT), "-w", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=180,
        check=False,
    )
    assert built.returncode == 0, built.stderr
    (wheel,) = tmp_path.glob("halfstep-*.whl")
    installed = tmp_path / "site"
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        archive.extractall(installed)
    assert {f"halfstep/docs/{page}.md" for page in PAGES} | {"halfstep/docs/README.md"} <= names
    env = {**os.environ, "PYTHONPATH": str(installed)}  # ahead of the checkout's editable path
    shown = subprocess.run(
        [sys.executable, "-m", "halfstep", "docs", "check"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=60,
        check=False,
    )
    assert (shown.returncode, shown.stderr) == (0, "")
    assert shown.stdout == (ROOT / "docs" / "check.md").read_text()
    where = subprocess.run(
        [sys.executable, "-c", "from halfstep.cli.docs import docs_folder; print(docs_folder())"],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
        check=True,
    )
    assert where.stdout == f"{installed / 'halfstep' / 'docs'}\n"
