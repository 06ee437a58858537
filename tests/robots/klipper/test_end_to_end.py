"""``halfstep serve --robot klipper`` end to end, against the fake MCU in real time.

The server and its step process are real subprocesses; the fake MCU runs in
a thread of the test on a pty. Bounds are generous (a loaded VM); counts are
exact: what ``I!!`` reports is what the MCU made.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from rigs.serve_process import counts, served, wait_idle

from .fake_mcu import FakeMcu
from .rig import step_pin

STARTUP = re.compile(r"serving on (?P<host>[0-9.]+):(?P<port>\d+)\b.*\(robot: klipper;")


def _config(path: Path, serial: Path, extra: str = "") -> Path:
    lines = ['robot = "klipper"', "[klipper]", f'serial = "{serial}"']
    for motor in range(6):
        pins = [f"P{chr(65 + i // 16)}{i % 16}" for i in range(3 * motor, 3 * motor + 3)]
        lines += [
            f"[klipper.motor.{motor}]",
            f'step_pin = "{pins[0]}"',
            f'dir_pin = "{pins[1]}"',
            f'enable_pin = "{pins[2]}"',
        ]
    path.write_text("\n".join(lines) + "\n" + extra)
    return path


@pytest.fixture
def mcu(tmp_path: Path) -> Iterator[FakeMcu]:
    # Real time, in a thread of this process: forgive the fake's own lateness
    # in reading commands on a loaded machine (the driver's is what is tested).
    fake = FakeMcu(tmp_path, late_ns=100_000_000)
    fake.start()
    yield fake
    fake.close()


def test_serve_drives_the_mcu_and_counts_what_it_made(tmp_path: Path, mcu: FakeMcu) -> None:
    config = _config(tmp_path / "arm.toml", mcu.path)
    serve = served(
        "--port", "0", "--no-http", "--config", str(config), "--robot", "klipper", startup=STARTUP
    )
    with serve as (_, client):
        # A set on three motors, both ways.
        assert client.ask("C!W!0,R,H,120,1|1,L,H,80,1|2,R,H,50,2") == ["OK"]
        made = wait_idle(client)
        assert made == [120, -80, 50, 0, 0, 0]
        assert len(mcu.stepper_on(step_pin(0)).steps) == 120
        assert len(mcu.stepper_on(step_pin(1)).steps) == 80
        # A cancel of endless runs: the counters are what the MCU made.
        assert client.ask("C!W!3,R,U,0,1|4,L,U,0,1") == ["OK"]
        time.sleep(0.3)
        assert client.ask("C!W!3,N,U,0,1|4,N,U,0,1") == ["OK"]
        wait_idle(client)
        # A cut that reached the MCU late (a loaded machine) is corrected to
        # what the MCU made when its position comes back: wait for it.
        deadline = time.monotonic() + 10
        while True:
            made = counts(client.ask("I!!")[0])
            made3 = len(mcu.stepper_on(step_pin(3)).steps)
            made4 = len(mcu.stepper_on(step_pin(4)).steps)
            if (made[3], made[4]) == (made3, -made4) or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        assert made[3] == made3 > 100
        assert made[4] == -made4 < -100
        assert mcu.shutdown_reason is None
        assert mcu.violations == []


def test_serve_homes_on_the_mcus_switch(tmp_path: Path, mcu: FakeMcu) -> None:
    # Motor 1's switch on PB8, normally open with the pull-up: pressed at -25.
    mcu.switch("PB8", step_pin=step_pin(1), at=-25, below=True, pressed_value=0)
    homing = '[motor.1]\nendstop = "^!PB8"\nhome = "L"\nhome_backoff = 5\n'
    config = _config(tmp_path / "arm.toml", mcu.path, homing)
    serve = served("--port", "0", "--no-http", "--config", str(config), startup=STARTUP)
    with serve as (_, client):
        assert client.ask("HOME 1") == ["OK"]
        (status,) = client.ask("STATUS")
        fields = dict(f.split("=", 1) for f in status.split()[1:])
        assert (fields["1.homed"], fields["1.position"]) == ("true", "0")
        assert fields["1.counter"] == "-25"
        assert mcu.stepper_on(step_pin(1)).position == -25
        assert len(mcu.stepper_on(step_pin(1)).steps) == 25 + 5 + 5
        assert mcu.shutdown_reason is None
        assert mcu.violations == []
