"""``HOME`` through a real ``halfstep serve`` on ``sim``, over TCP: the
issue's example (a switch at -1200, max 500), a stop from a second
connection, ``[homing] on_start``, and the start-up errors of drivers that
cannot home yet (decisions.md 9; docs/protocol.md 1.4.4)."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from rigs.serve_process import Serve, connect

from .conftest import fields, serve_with

# 0.2 ms a half-step: the seek (1200 at period 2) takes about half a second.
CONFIG = '[motor.1]\ninterval = 0.0002\nendstop = -1200\nhome = "L"\nmax = 500\n'


@pytest.fixture
def served(tmp_path: Path) -> Iterator[tuple[Serve, tuple[str, int]]]:
    process, address = serve_with(tmp_path, CONFIG)
    try:
        yield process, address
        assert process.stop() == 0
    finally:
        process.close()


def wait_still(client: object, motor: int, timeout_s: float = 10.0) -> dict[str, str]:
    deadline = time.monotonic() + timeout_s  # generous: the moves take a fraction of it
    while True:
        (status,) = client.ask("STATUS")  # type: ignore[attr-defined]
        now = fields(status)
        if now[f"{motor}.moving"] == "false" or time.monotonic() > deadline:
            return now
        time.sleep(0.05)


def test_home_then_soft_limits_over_tcp(served: tuple[Serve, tuple[str, int]]) -> None:
    _process, address = served
    client = connect(address)
    try:
        assert client.ask("HOME 1") == ["OK"]
        (status,) = client.ask("STATUS")
        now = fields(status)
        assert (now["1.position"], now["1.homed"], now["1.counter"]) == ("0", "true", "-1200")
        assert client.ask("HOME HERE 1", "C!W!1,R,H,600,1") == [
            "OK",
            "ERR soft limit: motor 1 would reach 600, its max is 500",
        ]
        assert fields(client.ask("STATUS")[0])["1.moving"] == "false"  # nothing moves
        assert client.ask("C!W!1,R,U,0,1") == ["OK"]
        now = wait_still(client, 1)
        assert (now["1.position"], now["1.counter"], now["chain"]) == ("500", "-700", "0")
    finally:
        client.close()


def test_a_stop_from_another_connection_cancels_a_home(
    tmp_path: Path,
) -> None:
    # No switch within reach: the seek goes on until the stop.
    process, address = serve_with(tmp_path, CONFIG.replace("-1200", "-10000000"))
    homing, other = connect(address), connect(address)
    try:
        homing.send("HOME\n")
        deadline = time.monotonic() + 10
        while fields(other.ask("STATUS")[0])["1.moving"] == "false":
            assert time.monotonic() < deadline, "the seek never started"
            time.sleep(0.02)
        assert other.ask("C!W!0,R,H,5,1") == [
            "ERR homing in progress; a stop (C!W!A,N,H,0,1) cancels it"
        ]
        assert other.ask("C!W!A,N,H,0,1") == ["OK"]
        assert homing.line() == "ERR motor 1: homing cancelled by a stop"
        now = wait_still(other, 1)
        assert now["1.homed"] == "false"
        assert other.ask("C!W!0,R,H,5,1") == ["OK"]
        assert process.stop() == 0
    finally:
        homing.close()
        other.close()
        process.close()


def test_home_on_start(tmp_path: Path) -> None:
    process, address = serve_with(tmp_path, CONFIG + "[homing]\non_start = true\n")
    try:
        process.wait_log("homing at start-up: every motor with a switch is homed")
        client = connect(address)
        try:
            now = fields(client.ask("STATUS")[0])
            assert (now["1.homed"], now["1.position"]) == ("true", "0")
        finally:
            client.close()
        assert process.stop() == 0
    finally:
        process.close()


@pytest.mark.parametrize(
    ("robot", "message"),
    [
        # sim's switch positions are no pins of an MCU's.
        ("avr", "motor.1.endstop: -1200 is no endstop the avr robot reads"),
        ("klipper", "motor.1.endstop: -1200 is no endstop the klipper robot reads"),
    ],
)
def test_avr_and_klipper_refuse_an_endstop_they_cannot_read_at_start_up(
    tmp_path: Path, robot: str, message: str
) -> None:
    config = tmp_path / "arm.toml"
    config.write_text(CONFIG, encoding="utf-8")
    done = subprocess.run(
        [sys.executable, "-m", "halfstep", "serve", "--config", str(config), "--robot", robot],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode != 0
    assert message in done.stderr


def halfstep(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "halfstep", *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_the_home_command_and_the_client(served: tuple[Serve, tuple[str, int]]) -> None:
    from halfstep.client import Client
    from halfstep.protocol.replies import OK, Error, Status

    _process, (host, port) = served
    done = halfstep("home", "1", "--host", host, "--port", str(port))
    assert (done.returncode, done.stdout) == (0, "OK\n")
    done = halfstep("home", "3", "--host", host, "--port", str(port))
    assert done.returncode == 1
    assert done.stdout.startswith("ERR motor 3 has no switch (endstop) configured")
    done = halfstep("home", "--here", "0,2", "--host", host, "--port", str(port))
    assert (done.returncode, done.stdout) == (0, "OK\n")
    with Client(host, port, timeout=60) as client:
        status = client.status()
        assert isinstance(status, Status)
        assert [status.get(f"{m}.homed") for m in range(3)] == ["true", "true", "true"]
        assert client.home_switches(1) == OK
        assert client.home_switches([1, 3]) == Error(
            "motor 3 has no switch (endstop) configured; "
            "HOME HERE marks motors homed where they stand"
        )
        assert client.home_here() == OK


def test_ctrl_c_in_halfstep_home_cancels_the_homing(tmp_path: Path) -> None:
    import signal

    process, (host, port) = serve_with(tmp_path, CONFIG.replace("-1200", "-10000000"))
    other = connect((host, port))
    home = subprocess.Popen(
        [sys.executable, "-m", "halfstep", "home", "--host", host, "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 20
        while fields(other.ask("STATUS")[0])["1.moving"] == "false":
            assert time.monotonic() < deadline, "the seek never started"
            time.sleep(0.02)
        home.send_signal(signal.SIGINT)
        _out, err = home.communicate(timeout=30)
        assert home.returncode == 130, err
        assert "interrupted while homing: every motor stopped" in err
        now = wait_still(other, 1)
        assert (now["1.moving"], now["1.homed"], now["chain"]) == ("false", "false", "0")
        assert other.ask("C!W!0,R,H,5,1") == ["OK"]  # homing is over: moves are taken
        assert process.stop() == 0
    finally:
        if home.poll() is None:
            home.kill()
        other.close()
        process.close()
