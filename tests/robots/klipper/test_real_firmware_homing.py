"""Homing on a switch with Klipper's real firmware (opt-in: HALFSTEP_KLIPPER_MCU).

Klipper's Linux-process MCU runs unmodified on the gpiochip shim, with a
switch the shim wires to an input line (``HALFSTEP_SHIM_SWITCH``): pressed
once the position counted on motor 1's STEP and DIR lines reaches a given
one. The firmware's own endstop samples that line and stops the stepper;
the counts must be the pulses on the STEP line.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterator
from decimal import Decimal
from pathlib import Path

import pytest

from halfstep.config import parse_config
from halfstep.config.klipper import KlipperEndstop, KlipperSettings
from halfstep.engine.outcomes import Held, Outcome
from halfstep.engine.plan import Run, RunDone, RunStarted
from halfstep.engine.session import Session
from halfstep.protocol.model import Motor
from halfstep.protocol.replies import OK, Status
from halfstep.robots.klipper.driver import KlipperRobot
from shim.shim import build, read_log, steps

from .real_mcu import firmware, firmware_process, motors, pins

MS = 1_000_000
MOTOR = 1
SWITCH_LINE = 40
AT = -30  # the switch is pressed at position -30 and below


@pytest.fixture
def mcu(tmp_path: Path) -> Iterator[tuple[Path, Path]]:
    elf = firmware()
    shim = build(tmp_path)
    step, direction = pins(MOTOR)
    # A normally open switch to ground, with the pull-up: pressed reads 0.
    switch = f"{SWITCH_LINE},{step},{direction},{AT},0"
    with firmware_process(elf, shim, tmp_path, HALFSTEP_SHIM_SWITCH=switch) as (port, log, _):
        yield port, log


def _robot(port: Path) -> KlipperRobot:
    endstop = KlipperEndstop(f"gpiochip0/gpio{SWITCH_LINE}", 1, True)
    wired = tuple(
        (m, dataclasses.replace(k, endstop=endstop) if m is Motor(MOTOR) else k)
        for m, k in motors()
    )
    robot = KlipperRobot(KlipperSettings(str(port), motors=wired))
    robot.open()
    return robot


def _pulses(log: Path) -> list[tuple[int, int]]:
    return steps(read_log(log), *pins(MOTOR))


def _switch_changes(log: Path) -> list[tuple[int, int]]:
    return [(c.ns, c.value) for c in read_log(log) if c.line == SWITCH_LINE]


@pytest.mark.parametrize("interval_us", [2000, 300])
def test_a_seek_stops_at_the_switch_and_counts_the_pulses(
    mcu: tuple[Path, Path], interval_us: int
) -> None:
    port, log = mcu
    robot = _robot(port)
    try:
        now = time.monotonic_ns()
        run = Run(1, Motor(MOTOR), -1, now + 20 * MS, interval_us * 1000, None)  # no end
        done: list[RunDone] = robot.execute([RunStarted(run, to_switch=True)], now)
        end = time.monotonic() + 2
        while not done and time.monotonic() < end:
            done += robot.poll(time.monotonic_ns())
            time.sleep(0.001)
        (result,) = done
        pulses = _pulses(log)
        assert result.at_switch and result.exact
        assert result.steps == len(pulses)
        # The MCU stopped the pulses at the switch: at the step that pressed
        # it (a step of 300 us or more leaves the firmware's sampling, at
        # most 150 + 45 us after it, ample time; measured: never one more).
        assert len(pulses) == -AT
        pressed = [ns for ns, value in _switch_changes(log) if value == 0]
        assert pressed and all(ns <= pressed[0] for ns, _ in pulses)
    finally:
        robot.close()


def test_home_through_the_session_on_the_real_firmware(mcu: tuple[Path, Path]) -> None:
    port, log = mcu
    robot = _robot(port)
    try:
        data = {
            "motor": {
                str(MOTOR): {
                    "endstop": -1,  # the arm's homing keys (the switch itself is the shim's)
                    "home": "L",
                    "home_backoff": 6,
                    "interval": Decimal("0.001"),
                }
            }
        }
        arm = parse_config(data).arm
        session = Session(arm, time.monotonic_ns(), lead_ns=robot.lead_ns)
        held = session.line("HOME 1", time.monotonic_ns())
        assert isinstance(held, Held)
        answers: dict[int, Outcome] = {}
        end = time.monotonic() + 10
        while held.ticket not in answers and time.monotonic() < end:
            now = time.monotonic_ns()
            session.driver_done(robot.execute(session.take_changes(), now))
            session.driver_done(robot.poll(time.monotonic_ns()))
            session.handle_timer(time.monotonic_ns())
            answers.update(session.take_answers())
            time.sleep(0.001)
        assert answers[held.ticket].reply == OK
        status = session.answer("STATUS", time.monotonic_ns())
        assert isinstance(status, Status)
        assert (status.get("1.homed"), status.get("1.position")) == ("true", "0")
        # Seek to the switch, back off 6, touch it again: the counter is the
        # pulses on the line, each way, and the motor rests at the switch.
        pulses = _pulses(log)
        net = sum(1 if d else -1 for _, d in pulses)
        assert int(status.get("1.counter") or 0) == net == AT
        assert len(pulses) == -AT + 6 + 6
    finally:
        robot.close()
