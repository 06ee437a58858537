"""``halfstep serve --robot avr`` end to end: the firmware in simavr, in real time.

The harness runs the ELF at the wall clock's pace (``--speed 1``) on a pty;
the server and its step process are real subprocesses. Counts are exact:
what ``I!!`` reports is what the coils made, read from the harness's log
(after a set, and after each ``R!!`` that ends endless runs on random motors:
``HALFSTEP_AVR_SEED`` picks the scripts). ``HOME`` on the board's switches:
the harness presses each as its motor's position, counted from the coils,
reaches it (``--switch``).
"""

from __future__ import annotations

import os
import random
import re
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from rigs.serve_process import counts, served, wait_idle

from .sim import Built, SimMcu

SEED = int(os.environ.get("HALFSTEP_AVR_SEED", "24"))
ROUNDS = 4
# generous: the default 10 ms is for a board with its own clock; here simavr
# and the server share a machine that CI loads with the other tests, and a
# run sent after its first step is a fault ("the host fell behind")
LEAD = "lead_ms = 100\n"
STARTUP = re.compile(r"serving on (?P<host>[0-9.]+):(?P<port>\d+)\b.*\(robot: avr;")


@pytest.fixture
def board(built: Built, tmp_path: Path) -> Iterator[Path]:
    with _harness(built, tmp_path) as directory:
        yield directory


@contextmanager
def _harness(built: Built, tmp_path: Path, *args: str) -> Iterator[Path]:
    pty = tmp_path / "avr.pty"
    log = tmp_path / "coils.log"
    errors = (tmp_path / "harness.err").open("w")
    process = subprocess.Popen(
        [
            str(built.harness),
            "--speed",
            "1",
            "--pty",
            str(pty),
            "--log",
            str(log),
            *args,
            str(built.elf),
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=errors,
    )
    try:
        deadline = time.monotonic() + 10
        while not pty.exists():
            assert time.monotonic() < deadline, "the harness made no pty"
            time.sleep(0.02)
        yield tmp_path
    finally:
        process.terminate()
        process.wait(10)
        errors.close()


def _coil_steps(directory: Path) -> list[int]:
    """Each motor's net half-steps, from the coil log."""
    sim = SimMcu.__new__(SimMcu)  # only its log readers
    sim.log = directory / "coils.log"
    return [sum(d for _, d in sim.steps(motor)) for motor in range(6)]


def test_serve_drives_the_board_and_counts_what_the_coils_made(board: Path) -> None:
    config = board / "arm.toml"
    config.write_text(f'robot = "avr"\n[avr]\nserial = "{board / "avr.pty"}"\n{LEAD}')
    serve = served("--port", "0", "--no-http", "--config", str(config), startup=STARTUP)
    with serve as (process, client):
        assert client.ask("C!W!0,R,H,120,1|1,L,H,80,1|5,R,H,50,2") == ["OK"]
        made = wait_idle(client, pause_s=0.1)
        assert made == [120, -80, 0, 0, 0, 50]
        time.sleep(0.2)  # the harness writes its log every 0.1 ms of its time
        assert _coil_steps(board) == made
        # Endless runs on random motors, ended by R!! at a random time:
        # the counters are the coils' steps, exactly, at once.
        rng = random.Random(SEED)
        for _ in range(ROUNDS):
            motors = rng.sample(range(6), rng.randrange(1, 7))
            script = "|".join(
                f"{m},{rng.choice('LR')},U,0,{rng.choice((1, 1.5, 2, 3))}" for m in motors
            )
            assert client.ask(f"C!W!{script}") == ["OK"]
            time.sleep(rng.uniform(0.05, 0.4))
            assert client.ask("R!!") == ["OK"]
            made = counts(client.ask("I!!")[0])
            time.sleep(0.2)
            assert _coil_steps(board) == made, script
    # Every stop was answered: the counts are the board's, not the plan's guess.
    assert "did not answer" not in "\n".join(process.log)


# Motor 1's switch is pressed at -300 and below (D2, PE4); motor 2's is out
# of reach (D3, PE5); motor 3's is pressed from -1000 up, so always: stuck.
HOMING = """
[motor.1]
interval = 0.0005
endstop = "D2"
home = "L"

[motor.2]
interval = 0.0005
endstop = 3
home = "R"
home_travel = 50

[motor.3]
interval = 0.0005
endstop = "A0"
home = "L"
"""
SWITCHES = ("--switch", "1,E4,-300,L", "--switch", "2,E5,100000,R", "--switch", "3,F0,-1000,R")


def _fields(reply: str) -> dict[str, str]:
    assert reply.startswith("OK "), reply
    return dict(field.split("=", 1) for field in reply[3:].split())


def test_home_on_the_boards_switches(built: Built, tmp_path: Path) -> None:
    with _harness(built, tmp_path, *SWITCHES) as directory:
        config = directory / "arm.toml"
        config.write_text(
            f'robot = "avr"\n[avr]\nserial = "{directory / "avr.pty"}"\n{LEAD}{HOMING}'
            "[homing]\nhome_order = [[1], [2], [3]]\n"
        )
        # generous: simavr keeps the wall clock's pace only on an idle machine
        serve = served(
            "--port",
            "0",
            "--no-http",
            "--config",
            str(config),
            startup=STARTUP,
            client_timeout_s=60,
        )
        with serve as (process, client):
            # seek 300, back off 100, touch 100: homed at the switch, exactly
            assert client.ask("HOME 1") == ["OK"]
            now = _fields(client.ask("STATUS")[0])
            assert (now["1.position"], now["1.homed"], now["1.counter"]) == ("0", "true", "-300")
            assert client.ask("HOME 2") == [
                "ERR motor 2: switch not found within home_travel (50 half-steps)"
            ]
            assert client.ask("HOME 3") == [
                "ERR motor 3: switch stuck: still pressed after backing off 100 half-steps"
            ]
            made = wait_idle(client, pause_s=0.1)
            assert made[1:4] == [-300, 50, 100]
            time.sleep(0.2)  # the harness writes its log every 0.1 ms of its time
            assert _coil_steps(directory) == made
            # homed, a move goes on from the switch's position
            assert client.ask("C!W!1,R,H,40,1") == ["OK"]
            assert wait_idle(client, pause_s=0.1)[1] == -260
            assert _fields(client.ask("STATUS")[0])["1.position"] == "40"
    assert "did not answer" not in "\n".join(process.log)
