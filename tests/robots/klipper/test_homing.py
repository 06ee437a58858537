"""Homing switches on the MCU (``[motor.N] endstop`` with robot = "klipper"),
against the fake MCU in virtual time: Klipper's endstop commands, the MCU
stopping the stepper at the switch, exact counts (docs/klipper.md, "Homing
on switches")."""

from __future__ import annotations

import dataclasses
import json
import zlib
from collections.abc import Callable, Iterator
from decimal import Decimal
from pathlib import Path
from typing import Any

import pytest

from halfstep.config import parse_config
from halfstep.config.klipper import KlipperEndstop, KlipperMotor
from halfstep.engine.outcomes import Held, Outcome
from halfstep.engine.plan import Halt, Run, RunCut, RunDone, RunStarted
from halfstep.engine.ramp import accel_per_ns2, at_rest, move
from halfstep.engine.session import Session
from halfstep.protocol.model import Motor
from halfstep.protocol.replies import OK, Error, Status
from halfstep.robots import RobotError
from halfstep.robots.klipper.feed import REASON_ENDSTOP, SAMPLE_COUNT

from .fake_mcu import FakeMcu
from .rig import MS, US, Rig, motors, step_pin

SWITCH = "PB8"  # motor 1's switch
MOTOR = 1


def wiring(endstop: KlipperEndstop | None = None) -> tuple[tuple[Motor, KlipperMotor], ...]:
    """The rig's six motors, motor 1 with a switch: pull-up, pressed reads 0."""
    endstop = endstop or KlipperEndstop(SWITCH, 1, True)
    return tuple(
        (m, dataclasses.replace(k, endstop=endstop) if m is Motor(MOTOR) else k)
        for m, k in motors()
    )


def make(
    tmp_path: Path,
    *,
    at: int = -25,
    before_open: Callable[[FakeMcu], None] | None = None,
    **settings: Any,
) -> Rig:
    def wire(mcu: FakeMcu) -> None:
        # A normally open switch to ground: pressed once the position is `at` or below.
        mcu.switch(SWITCH, step_pin=step_pin(MOTOR), at=at, below=True, pressed_value=0)
        if before_open is not None:
            before_open(mcu)

    return Rig.make(tmp_path, wiring=settings.pop("wiring", wiring()), before_open=wire, **settings)


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    rig = make(tmp_path)
    yield rig
    rig.robot.close()
    rig.mcu.close()


def position(rig: Rig) -> int:
    return rig.mcu.stepper_on(step_pin(MOTOR)).position


def last_home(rig: Rig) -> dict[str, int | bytes]:
    return rig.mcu.sent("endstop_home")[-1]


# -- at connect ---------------------------------------------------------------------------


def test_connect_configures_the_endstop_disarms_it_and_reads_the_switch(rig: Rig) -> None:
    (config,) = rig.mcu.sent("config_endstop")
    assert config["pin"] == rig.mcu.pin_names.index(SWITCH)
    assert config["pull_up"] == 1
    endstop = rig.mcu.endstops[int(config["oid"])]
    assert (endstop.pin, endstop.pull_up) == (SWITCH, 1)
    # Disarmed, then asked: an earlier session's sampling cannot stop a later run.
    assert rig.mcu.sent("endstop_home")[0]["sample_count"] == 0
    assert rig.mcu.sent("endstop_query_state") == [{"oid": config["oid"]}]
    assert endstop.homing is False
    rig.assert_healthy()


def test_a_pull_down_is_sent_as_klipper_reads_it(tmp_path: Path) -> None:
    rig = make(tmp_path, wiring=wiring(KlipperEndstop(SWITCH, -1, False)))
    try:
        (endstop,) = rig.mcu.endstops.values()
        assert endstop.pull_up == -1
        rig.assert_healthy()
    finally:
        rig.robot.close()
        rig.mcu.close()


def test_an_mcu_without_endstops_is_refused_with_the_reason(tmp_path: Path) -> None:
    def strip(mcu: FakeMcu) -> None:
        data = json.loads(zlib.decompress(mcu.dictionary))
        data["commands"] = {
            text: msgid for text, msgid in data["commands"].items() if "endstop" not in text
        }
        mcu.dictionary = zlib.compress(json.dumps(data).encode())

    with pytest.raises(RobotError) as caught:
        make(tmp_path, before_open=strip)
    message = str(caught.value)
    assert "lacks config_endstop, endstop_home, endstop_query_state" in message
    assert "homing on its switches" in message


# -- homing runs, one at a time ----------------------------------------------------------


def test_a_seek_stops_at_the_switch_with_the_count_at_the_edge(rig: Rig) -> None:
    run = rig.run(MOTOR, None, direction=-1)  # no end of its own: the switch ends it
    rig.execute([RunStarted(run, to_switch=True)])
    rig.advance(60 * MS)
    assert rig.done == [RunDone(run.run_id, Motor(MOTOR), -1, 25, at_switch=True)]
    # The MCU stopped it in hardware at the step that pressed the switch.
    assert len(rig.steps(MOTOR)) == 25
    assert position(rig) == -25
    home = rig.mcu.sent("endstop_home")[1]
    assert home["sample_count"] == SAMPLE_COUNT
    assert home["pin_value"] == 0  # "!": pressed reads low
    assert home["trigger_reason"] == REASON_ENDSTOP
    assert home["trsync_oid"] == rig.mcu.stepper_on(step_pin(MOTOR)).oid + 1
    # Sampling begins before the first step.
    first = rig.steps(MOTOR)[0].tick
    assert int(home["clock"]) < first % (1 << 32)
    rig.assert_healthy()
    # The motor moves on afterwards (the trsync is armed again): off the switch.
    rig.runs_again(MOTOR, 10, 40 * MS)
    assert position(rig) == -15


@pytest.mark.parametrize("interval_us", [1000, 200, 120])
def test_the_count_is_exact_at_a_fast_seek_too(tmp_path: Path, interval_us: int) -> None:
    rig = make(tmp_path, at=-300)
    try:
        run = rig.run(MOTOR, 1000, direction=-1, interval_ns=interval_us * 1000)
        rig.execute([RunStarted(run, to_switch=True)])
        rig.advance(400 * MS)
        assert rig.done == [RunDone(run.run_id, Motor(MOTOR), -1, 300, at_switch=True)]
        assert len(rig.steps(MOTOR)) == 300
        rig.assert_healthy()
    finally:
        rig.robot.close()
        rig.mcu.close()


def test_pressed_at_the_start_no_step(rig: Rig) -> None:
    rig.mcu.press(SWITCH, True)
    run = rig.run(MOTOR, 50, direction=-1)
    rig.execute([RunStarted(run, to_switch=True)])
    rig.advance(80 * MS)
    assert rig.done == [RunDone(run.run_id, Motor(MOTOR), -1, 0, at_switch=True)]
    assert rig.steps(MOTOR) == []
    rig.assert_healthy()
    # An ordinary run pays the switch no attention.
    rig.runs_again(MOTOR, 5, 40 * MS, direction=-1)


def test_a_seek_that_ends_without_the_switch_is_not_at_it(rig: Rig) -> None:
    run = rig.run(MOTOR, 20, direction=-1)  # the switch is at -25
    rig.execute([RunStarted(run, to_switch=True)])
    rig.advance(60 * MS)
    assert rig.done == [RunDone(run.run_id, Motor(MOTOR), -1, 20)]
    assert last_home(rig)["sample_count"] == 0  # disarmed at its end
    # Past the switch now, with no homing run: nothing stops the motor.
    rig.runs_again(MOTOR, 10, 40 * MS, direction=-1)
    assert position(rig) == -30
    rig.assert_healthy()


def test_the_last_step_pressing_the_switch_counts_as_at_it(rig: Rig) -> None:
    run = rig.run(MOTOR, 25, direction=-1)  # its last step presses the switch
    rig.execute([RunStarted(run, to_switch=True)])
    rig.advance(60 * MS)
    assert rig.done == [RunDone(run.run_id, Motor(MOTOR), -1, 25, at_switch=True)]
    rig.assert_healthy()


@pytest.mark.parametrize("late", [False, True])
def test_a_stop_during_the_seek_disarms_and_counts_exactly(rig: Rig, late: bool) -> None:
    run = rig.run(MOTOR, None, direction=-1, interval_ns=2 * MS)
    rig.execute([RunStarted(run, to_switch=True)])
    rig.advance(25 * MS)
    now = rig.clock.now
    at = now - 3 * MS if late else now + 5 * MS  # late: steps past it are made
    rig.execute([RunCut(run.run_id, Motor(MOTOR), run.steps_until(at), at)])
    rig.advance(60 * MS)
    (done,) = rig.done
    assert not done.at_switch
    assert done.steps == len(rig.steps(MOTOR)) == -position(rig)
    if not late:
        assert done.steps == run.steps_until(at)
    assert done.exact
    assert last_home(rig)["sample_count"] == 0
    rig.assert_healthy()


def test_a_halt_during_the_seek_disarms_and_counts_exactly(rig: Rig) -> None:
    run = rig.run(MOTOR, None, direction=-1, interval_ns=2 * MS)
    rig.execute([RunStarted(run, to_switch=True)])
    rig.advance(25 * MS)
    rig.execute([Halt()])
    rig.advance(40 * MS)
    (done,) = rig.done
    assert not done.at_switch
    assert done.exact
    assert done.steps == len(rig.steps(MOTOR)) == -position(rig) > 0
    assert last_home(rig)["sample_count"] == 0
    rig.assert_healthy()


def test_the_fake_rejects_what_klipper_would(rig: Rig) -> None:
    # An endstop_home naming a trsync that is none shuts the MCU down.
    (config,) = rig.mcu.sent("config_endstop")
    rig.robot._send(  # the real-firmware test's hook
        "endstop_home",
        oid=int(config["oid"]),
        clock=0,
        sample_ticks=1,
        sample_count=4,
        rest_ticks=1,
        pin_value=0,
        trsync_oid=int(config["oid"]),
        trigger_reason=4,
    )
    with pytest.raises(RobotError, match="Invalid oid type"):
        rig.advance(5 * MS)


# -- HOME through the session ----------------------------------------------------------------


def arm(**motor1: Any) -> Any:
    k = dict(motors())[Motor(MOTOR)]
    data = {
        "robot": "klipper",
        "klipper": {
            "serial": "/dev/null",
            "motor": {str(MOTOR): {"step_pin": k.step_pin, "dir_pin": k.dir_pin}},
        },
        "motor": {
            str(MOTOR): {
                "endstop": f"^!{SWITCH}",
                "home": "L",
                "home_backoff": 4,
                "interval": Decimal("0.0005"),
                **motor1,
            }
        },
    }
    return parse_config(data).arm


class Homing:
    """A Session driving the rig's KlipperRobot, as serve's step process does."""

    def __init__(self, rig: Rig, **motor1: Any) -> None:
        self.rig = rig
        self.session = Session(arm(**motor1), rig.clock.now, lead_ns=rig.robot.lead_ns)
        self.answers: dict[int, Outcome] = {}
        self._given = 0

    def line(self, text: str) -> Outcome:
        return self.session.line(text, self.rig.clock.now)

    def turn(self, duration_ns: int = MS) -> None:
        rig, session = self.rig, self.session
        rig.execute(session.take_changes())
        rig.advance(duration_ns)
        session.driver_done(rig.done[self._given :])
        self._given = len(rig.done)
        session.handle_timer(rig.clock.now)
        self.answers.update(session.take_answers())

    def until(self, ticket: int, limit_ns: int = 5_000 * MS) -> Outcome:
        end = self.rig.clock.now + limit_ns
        while ticket not in self.answers:
            assert self.rig.clock.now < end, "the HOME was never answered"
            self.turn()
        return self.answers[ticket]

    def status(self) -> Status:
        reply = self.session.answer("STATUS", self.rig.clock.now)
        assert isinstance(reply, Status)
        return reply


def test_home_through_the_session_on_the_mcu(rig: Rig) -> None:
    homing = Homing(rig)
    held = homing.line("HOME 1")
    assert isinstance(held, Held)
    assert homing.until(held.ticket).reply == OK
    status = homing.status()
    assert (status.get("1.homed"), status.get("1.position")) == ("true", "0")
    # Seek to -25, back off 4, touch again at -25: the MCU made every count.
    assert position(rig) == -25
    assert status.get("1.counter") == "-25"
    assert len(rig.steps(MOTOR)) == 25 + 4 + 4
    assert [d.at_switch for d in rig.done] == [True, False, True]
    assert all(d.exact for d in rig.done)
    rig.assert_healthy()


def test_home_fails_when_the_switch_is_not_within_travel(rig: Rig) -> None:
    homing = Homing(rig, home_travel=20)
    held = homing.line("HOME 1")
    assert isinstance(held, Held)
    reply = homing.until(held.ticket).reply
    assert reply == Error("motor 1: switch not found within home_travel (20 half-steps)")
    assert position(rig) == -20
    assert homing.status().get("1.homed") == "false"
    assert homing.status().get("1.counter") == "-20"
    rig.assert_healthy()


def test_home_with_the_switch_stuck_pressed(rig: Rig) -> None:
    rig.mcu.press(SWITCH, True)
    homing = Homing(rig)
    held = homing.line("HOME 1")
    assert isinstance(held, Held)
    reply = homing.until(held.ticket).reply
    assert reply == Error("motor 1: switch stuck: still pressed after backing off 4 half-steps")
    # The seek made no step (pressed at the start), the back-off 4, the touch none.
    assert position(rig) == 4
    assert homing.status().get("1.counter") == "4"
    rig.assert_healthy()


def test_a_stop_during_the_seek_cancels_the_home_with_exact_counts(rig: Rig) -> None:
    rig.mcu.switches[SWITCH].at = -10_000  # far away
    homing = Homing(rig)
    held = homing.line("HOME 1")
    assert isinstance(held, Held)
    for _ in range(30):
        homing.turn()
    assert homing.line("C!W!A,N,S,0,1").reply == OK  # type: ignore[union-attr]
    reply = homing.until(held.ticket).reply
    assert reply == Error("motor 1: homing cancelled by a stop")
    for _ in range(100):
        homing.turn()
    made = len(rig.steps(MOTOR))
    assert made > 0
    assert position(rig) == -made
    assert homing.status().get("1.counter") == str(-made)
    assert homing.status().get("1.homed") == "false"
    assert last_home(rig)["sample_count"] == 0
    rig.assert_healthy()


def test_a_ramped_seek_stops_at_the_switch_too(tmp_path: Path) -> None:
    # A motor with accel seeks on a ramp (engine/ramp.py): the endstop stops
    # it mid-ramp, on the step that pressed the switch.
    rig = make(tmp_path, at=-150)
    try:
        start = rig.clock.now + 20 * MS
        (motion,) = move(at_rest(start), -1, 400, 500 * US, accel_per_ns2(8000))
        run = Run(rig.next_id, Motor(MOTOR), -1, motion.time_of_step(1), 500 * US, 400, motion)
        rig.execute([RunStarted(run, to_switch=True)])
        rig.advance(800 * MS)
        assert rig.done == [RunDone(run.run_id, Motor(MOTOR), -1, 150, at_switch=True)]
        assert len(rig.steps(MOTOR)) == 150
        assert any(p["add"] for p in rig.mcu.sent("queue_step"))
        rig.assert_healthy()
    finally:
        rig.robot.close()
        rig.mcu.close()


def test_a_stop_during_a_ramped_seek_is_still_stopped_by_the_mcu_at_the_switch(
    tmp_path: Path,
) -> None:
    # docs/protocol.md 1.4.4: the stop slows the seek (1,000 half-steps a
    # second) down at A = 2000, 250 half-steps, toward the switch 40 away:
    # the slow-down is a homing run too, the MCU's endstop stops it there.
    rig = make(tmp_path, at=-300)
    try:
        homing = Homing(rig, accel=2000)
        held = homing.line("HOME 1")
        assert isinstance(held, Held)
        while position(rig) > -260:
            homing.turn()
        assert homing.line("C!W!A,N,H,0,1").reply == OK  # type: ignore[union-attr]
        reply = homing.until(held.ticket).reply
        assert reply == Error("motor 1: homing cancelled by a stop")
        for _ in range(1000):
            homing.turn()
        assert position(rig) == -300
        status = homing.status()
        assert (status.get("1.counter"), status.get("1.moving")) == ("-300", "false")
        assert rig.done[-1].at_switch
        rig.assert_healthy()
    finally:
        rig.robot.close()
        rig.mcu.close()
