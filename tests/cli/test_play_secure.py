"""``halfstep play`` and ``halfstep pose`` over TLS with a token (docs/server.md, "Security")."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from rigs.serve_process import LoggedServe

from .test_play import SCRIPT

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")


def _halfstep(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "-m", "halfstep", *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=60, check=False, env=env)


@pytest.fixture(scope="module")
def secure(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[LoggedServe, Path, str]]:
    folder = tmp_path_factory.mktemp("secure")
    assert _halfstep("cert", "new", "--name", "127.0.0.1", "--out", str(folder)).returncode == 0
    made = _halfstep("token", "new", "play", "--file", str(folder / "tokens"))
    token = made.stdout.strip()
    config = folder / "arm.toml"
    config.write_text(
        '[auth]\ntokens_file = "tokens"\ntrust_loopback = false\n'
        '[server]\ntls_cert = "cert.pem"\ntls_key = "key.pem"\n'
    )
    server = LoggedServe(folder / "serve.log", "--no-http", "--config", str(config))
    try:
        yield server, folder, token
    finally:
        assert server.stop() == 0


def test_play_and_pose_over_tls_with_a_token(
    secure: tuple[LoggedServe, Path, str], tmp_path: Path
) -> None:
    server, folder, token = secure
    script = tmp_path / "run.script"
    script.write_text(SCRIPT)
    env = {**os.environ, "HALFSTEP_TOKEN": token}
    connection = ["--port", str(server.port), "--ca", str(folder / "cert.pem")]
    dry = _halfstep("play", "--dry-run", "--keep-going", str(script))
    live = _halfstep("play", *connection, "--keep-going", str(script), env=env)
    assert live.returncode == 1, live.stderr  # the script's own ERR line
    assert len(live.stdout.splitlines()) == len(dry.stdout.splitlines())
    assert live.stdout.splitlines()[-1] == dry.stdout.splitlines()[-1]  # all still: exact
    poses = ["--poses", str(tmp_path / "poses.toml")]
    saved = _halfstep("pose", "save", "end", *connection, *poses, env=env)
    assert saved.returncode == 0, saved.stderr
    assert "saved end = 0:300 1:-228 2:100 3:-200 4:0 5:0" in saved.stdout
    went = _halfstep("pose", "go", "end", *connection, *poses, env=env)
    assert went.stdout == "already at end\n"


def test_without_the_token_nothing_is_played(
    secure: tuple[LoggedServe, Path, str], tmp_path: Path
) -> None:
    server, folder, _ = secure
    script = tmp_path / "run.script"
    script.write_text("0 C!W!0,R,H,10,1\n0.1 I!!\n")
    env = {k: v for k, v in os.environ.items() if k != "HALFSTEP_TOKEN"}
    done = _halfstep(
        "play", "--port", str(server.port), "--ca", str(folder / "cert.pem"), str(script), env=env
    )
    assert done.returncode == 1
    assert done.stdout == (
        "0.000000 ERR not authenticated: the first line must be AUTH <token> (docs/protocol.md)\n"
    )
