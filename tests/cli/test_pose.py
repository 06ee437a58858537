"""``halfstep pose list|save|go|delete`` against a real ``halfstep serve``."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from halfstep.cli.main import main
from rigs.serve_process import LoggedServe


def _pose(serve: LoggedServe, poses: Path, *args: str) -> list[str]:
    return ["pose", *args, "--port", str(serve.port), "--poses", str(poses)]


def test_save_move_away_go_back(
    fresh: LoggedServe, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    poses = tmp_path / "poses.toml"
    assert fresh.ask("C!W!0,L,H,40,1|1,R,H,20,1") == ["OK"]
    time.sleep(0.3)
    assert main(_pose(fresh, poses, "save", "reach")) == 0
    assert capsys.readouterr().out == f"saved reach = 0:-40 1:20 2:0 3:0 4:0 5:0 in {poses}\n"
    assert fresh.ask("C!W!0,R,H,100,1|2,L,H,30,1") == ["OK"]
    time.sleep(0.3)
    assert fresh.counters() == (60, 20, -30, 0, 0, 0)
    assert main(_pose(fresh, poses, "go", "reach", "--wait")) == 0
    out = capsys.readouterr().out.splitlines()
    assert out == ["C!W!0,L,H,100,1|2,R,H,30,3.333333 OK", "at 0:-40 1:20 2:0 3:0 4:0 5:0"]
    assert fresh.counters() == (-40, 20, 0, 0, 0, 0)
    assert main(_pose(fresh, poses, "go", "reach")) == 0
    assert capsys.readouterr().out == "already at reach\n"


def test_go_at_full_speed(
    fresh: LoggedServe, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    poses = tmp_path / "poses.toml"
    poses.write_text("[poses]\nout = [50, 0, -10, 0, 0, 0]\n")
    assert main(_pose(fresh, poses, "go", "out", "--full-speed", "--wait")) == 0
    assert capsys.readouterr().out.splitlines()[0] == "C!W!0,R,H,50,1|2,L,H,10,1 OK"
    assert fresh.counters() == (50, 0, -10, 0, 0, 0)


def test_list_and_delete(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    poses = tmp_path / "poses.toml"
    assert main(["pose", "list", "--poses", str(poses)]) == 0
    assert capsys.readouterr().out == (
        f"# {poses}\n# no poses yet: 'halfstep pose save NAME', or Save pose in the web panel\n"
    )
    poses.write_text("[poses]\nhome = [0, 0, 0, 0, 0, 0]\nover-table = [-1, 2, 3, 4, 5, 6]\n")
    assert main(["pose", "list", "--poses", str(poses)]) == 0
    assert capsys.readouterr().out == (
        f"# {poses}\nhome        0:0 1:0 2:0 3:0 4:0 5:0\nover-table  0:-1 1:2 2:3 3:4 4:5 5:6\n"
    )
    assert main(["pose", "delete", "home", "--poses", str(poses)]) == 0
    assert capsys.readouterr().out == "deleted home\n"
    assert main(["pose", "delete", "home", "--poses", str(poses)]) == 2
    assert capsys.readouterr().err == f"halfstep: no pose 'home' in {poses}\n"


def test_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    poses = tmp_path / "poses.toml"
    assert main(["pose", "go", "--poses", str(poses)]) == 2
    assert capsys.readouterr().err == "halfstep: pose go: which pose? give its NAME\n"
    poses.write_text("[poses\n")
    assert main(["pose", "list", "--poses", str(poses)]) == 2
    assert capsys.readouterr().err.startswith(f"halfstep: {poses}: not valid TOML")


def test_the_default_file_is_beside_the_configuration(tmp_path: Path) -> None:
    config = tmp_path / "arm.toml"
    config.write_text("")
    (tmp_path / "arm.poses.toml").write_text("[poses]\nhome = [0, 0, 0, 0, 0, 0]\n")
    command = [sys.executable, "-m", "halfstep", "pose", "list", "--config", str(config)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=30, check=True)
    assert done.stdout.splitlines() == [
        f"# {tmp_path / 'arm.poses.toml'}",
        "home  0:0 1:0 2:0 3:0 4:0 5:0",
    ]
