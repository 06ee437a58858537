"""Klipper's own Linux-process MCU (klipper.elf), on the gpiochip shim, for opt-in tests.

``HALFSTEP_KLIPPER_MCU`` names a ``klipper.elf`` built for the Linux MCU
(``CONFIG_MACH_LINUX``; see docs/klipper.md, "Testing against the real
firmware"). It runs unmodified: the shim fakes /dev/gpiochip0 and logs each
line change with a CLOCK_MONOTONIC stamp (the host's ``time.monotonic_ns``).
Motor n: STEP on gpiochip0/gpio(2n+2), DIR on gpio(2n+3).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from halfstep.config.klipper import KlipperMotor
from halfstep.protocol.model import Motor

ENV = "HALFSTEP_KLIPPER_MCU"


def firmware() -> Path:
    value = os.environ.get(ENV)
    if not value:
        pytest.skip(f"{ENV} does not name a klipper.elf built for Klipper's Linux MCU")
    path = Path(value)
    if not os.access(path, os.X_OK):
        pytest.skip(f"{ENV}={value} is not an executable file")
    return path


def pins(motor: int) -> tuple[int, int]:
    return 2 * motor + 2, 2 * motor + 3


def motors(count: int = 6) -> tuple[tuple[Motor, KlipperMotor], ...]:
    return tuple(
        (Motor(n), KlipperMotor(f"gpiochip0/gpio{pins(n)[0]}", f"gpiochip0/gpio{pins(n)[1]}"))
        for n in range(count)
    )


@contextlib.contextmanager
def running(elf: Path, shim: Path, directory: Path) -> Iterator[tuple[Path, Path]]:
    """klipper.elf serving a pty at ``directory/klipper_mcu``; yields (port, line log)."""
    with firmware_process(elf, shim, directory) as (port, log, _):
        yield port, log


@contextlib.contextmanager
def firmware_process(
    elf: Path, shim: Path, directory: Path, **shim_env: str
) -> Iterator[tuple[Path, Path, subprocess.Popen[bytes]]]:
    """``running``, and the firmware's process (a test may kill it); ``shim_env``:
    more of the shim's settings (``HALFSTEP_SHIM_SWITCH``, a homing switch)."""
    port = directory / "klipper_mcu"
    log = directory / "lines.log"
    env = dict(os.environ, LD_PRELOAD=str(shim), HALFSTEP_SHIM_LOG=str(log), **shim_env)
    command = [str(elf), "-I", str(port)]
    if os.geteuid() == 0:
        command.insert(1, "-r")  # SCHED_FIFO, as the firmware is meant to run
    output = (directory / "klipper.out").open("w")
    process = subprocess.Popen(command, env=env, stdout=output, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 10
        while not port.exists():
            if process.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"klipper.elf did not start: {(directory / 'klipper.out').read_text()}")
            time.sleep(0.02)
        yield port, log, process
    finally:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(5)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(5)
        output.close()
