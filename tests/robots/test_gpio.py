"""The GPIO driver against a recording fake of the gpiod API (tests/robots/fake_gpiod.py).

The Robot contract (the driver in a ``StepTimer``, its steps read back from
the fake's lines), exact coil and pulse sequences, their due times from the
engine's plan through the ``StepTimer`` in virtual time, start-up validation,
faults and recovery.
"""

from __future__ import annotations

import errno
import os
import sys
from typing import Any

import pytest

from halfstep.config import parse_config
from halfstep.engine import ramp
from halfstep.engine.outcomes import Accepted, Rejected, Waiting
from halfstep.engine.plan import Run, RunCut, RunDone, RunStarted
from halfstep.engine.session import Session
from halfstep.errors import ConfigError
from halfstep.protocol.model import MOTORS, Motor
from halfstep.protocol.replies import OK, Error
from halfstep.robots import Robot, RobotError, StepDriver, StepTimer, make_robot
from halfstep.robots.gpio import (
    FULL_STEP_PHASES,
    HALF_STEP_PHASES,
    GpioRobot,
    GpioSettings,
    NotWired,
    StepDir,
    Uln2003,
)

from .contract import Made, RobotContract, StepDriverContract, VirtualClock
from .fake_gpiod import FakeGpiod, Write

MS = 1_000_000
COILS = {m: (4 * m, 4 * m + 1, 4 * m + 2, 4 * m + 3) for m in range(5)}
PLIER_STEP, PLIER_DIR, PLIER_ENABLE = 40, 41, 42


def uln_settings(release: bool = True) -> GpioSettings:
    drivers: list[Any] = [Uln2003(COILS[m]) for m in range(5)]
    drivers.append(Uln2003((20, 21, 22, 23), mode="full"))
    return GpioSettings(release_when_idle=release, drivers=tuple(drivers))


def mixed_settings(release: bool = True, **stepdir: Any) -> GpioSettings:
    drivers: list[Any] = [Uln2003(COILS[m]) for m in range(5)]
    drivers.append(StepDir(PLIER_STEP, PLIER_DIR, PLIER_ENABLE, **stepdir))
    return GpioSettings(release_when_idle=release, drivers=tuple(drivers))


def robot_on(fake: FakeGpiod, settings: GpioSettings) -> GpioRobot:
    return GpioRobot(
        settings, gpiod_module=fake, wait_ns=lambda ns: None, list_chips=lambda: list(fake.chips)
    )


def coil_writes(fake: FakeGpiod, motor: int) -> list[tuple[int, ...]]:
    """The motor's four coil levels of each write that sets them (alone or
    with other motors' lines: a batch)."""
    offsets = COILS[motor]
    return [
        tuple(w.values[o] for o in offsets) for w in fake.writes if set(offsets) <= set(w.values)
    ]


def steps_on_the_lines(fake: FakeGpiod, settings: GpioSettings) -> list[Made]:
    """The steps the motors made, read back from the lines: a phase moved, a STEP edge.

    One write may set several motors' lines (a batch). A coil write must move
    the phase by exactly one (either way) from the last one written by the
    same request; a new request (``reinit``) starts from phase 0 again. A
    STEP edge never shares its write with its own DIR or ENABLE (they are set
    up before it), and each pulse has gone back low before the next edge.
    """
    made: list[Made] = []
    request = -1
    phase: dict[Motor, int] = {}
    dir_level: dict[Motor, int] = {}
    step_level: dict[Motor, int] = {}
    for write in fake.writes:
        if write.request != request:
            request, phase, dir_level = write.request, dict.fromkeys(MOTORS, 0), {}
            step_level = {}
        for motor, driver in zip(MOTORS, settings.drivers, strict=True):
            if isinstance(driver, Uln2003):
                if not set(driver.pins) <= set(write.values):
                    continue
                levels = tuple(write.values[p] for p in driver.pins)
                if not any(levels):
                    continue  # released
                phases = HALF_STEP_PHASES if driver.mode == "half" else FULL_STEP_PHASES
                new = phases.index(levels)
                step = (new - phase[motor]) % len(phases)
                if step == 0:
                    continue  # the same phase again (a refresh): no step
                assert step in (1, len(phases) - 1), f"motor {motor.value}: a phase skipped"
                phase[motor] = new
                made.append((motor, 1 if step == 1 else -1, write.t_ns))
            elif isinstance(driver, StepDir):
                edge = write.values.get(driver.step) == 1
                setup = {driver.dir, driver.enable} & set(write.values)
                assert not (edge and setup), f"motor {motor.value}: DIR/ENABLE with its STEP edge"
                if driver.dir in write.values:
                    dir_level[motor] = write.values[driver.dir]
                if edge:
                    assert step_level.get(motor) != 1, f"motor {motor.value}: an edge while high"
                    made.append((motor, 1 if dir_level[motor] else -1, write.t_ns))
                if driver.step in write.values:
                    step_level[motor] = write.values[driver.step]
    return made


class GpioContract(RobotContract):
    """The gpio robot as ``robot = "gpio"`` builds it, on a fake chip in virtual time."""

    settings: GpioSettings

    def make_robot(self, clock: VirtualClock) -> Robot:
        self.fake = FakeGpiod(clock)
        return StepTimer(robot_on(self.fake, self.settings), work_clock_ns=clock)

    def steps_made(self, robot: Robot) -> list[Made] | None:
        return steps_on_the_lines(self.fake, self.settings)


class TestGpioContract(GpioContract):
    settings = mixed_settings()


class TestGpioHeldCoilsContract(GpioContract):
    settings = uln_settings(release=False)


class TestGpioStepDriverContract(StepDriverContract):
    def make_driver(self) -> StepDriver:
        return robot_on(FakeGpiod(), mixed_settings())


def test_the_line_reader_sees_what_the_driver_was_told() -> None:
    fake = FakeGpiod(VirtualClock(7))
    settings = mixed_settings()
    robot = robot_on(fake, settings)
    robot.open()
    told = [(Motor.BASE, 1), (Motor.BASE, 1), (Motor.BASE, -1), (Motor.PLIER, -1)]
    told += [(Motor.PLIER, 1), (Motor.PLIER, 1), (Motor.HAND, -1)]
    for motor, direction in told:
        robot.step(motor, direction, 0)
    robot.idle(Motor.BASE)
    robot.reinit()
    robot.step(Motor.BASE, -1, 0)
    told.append((Motor.BASE, -1))
    assert steps_on_the_lines(fake, settings) == [(m, d, 7) for m, d in told]


# -- waveforms ------------------------------------------------------------------


def test_half_step_sequence_forward_and_back() -> None:
    fake = FakeGpiod()
    robot = robot_on(fake, uln_settings())
    robot.open()
    for k in range(9):
        robot.step(Motor.BASE, 1, k)
    for k in range(3):
        robot.step(Motor.BASE, -1, k)
    expected = [HALF_STEP_PHASES[i % 8] for i in range(1, 10)]
    expected += [HALF_STEP_PHASES[0], HALF_STEP_PHASES[7], HALF_STEP_PHASES[6]]
    assert coil_writes(fake, 0) == expected
    assert fake.levels(COILS[0]) == HALF_STEP_PHASES[6]


def test_each_step_writes_all_four_lines_in_one_call() -> None:
    fake = FakeGpiod()
    robot = robot_on(fake, uln_settings())
    robot.open()
    robot.step(Motor.WRIST, -1, 0)
    assert fake.writes == [Write(0, dict(zip(COILS[3], HALF_STEP_PHASES[7], strict=True)))]


def test_plier_defaults_to_full_steps() -> None:
    config = parse_config(
        {
            "robot": "gpio",
            "motor": {
                str(m): {"driver": {"kind": "uln2003", "pins": list(range(4 * m, 4 * m + 4))}}
                for m in range(6)
            },
        }
    )
    assert config.gpio is not None
    modes = [d.mode for d in config.gpio.drivers if isinstance(d, Uln2003)]
    assert modes == ["half"] * 5 + ["full"]
    fake = FakeGpiod()
    robot = robot_on(fake, config.gpio)
    robot.open()
    for k in range(5):
        robot.step(Motor.PLIER, 1, k)
    plier = (20, 21, 22, 23)
    written = [tuple(w.values[o] for o in plier) for w in fake.writes]
    assert written == [FULL_STEP_PHASES[i % 4] for i in range(1, 6)]


def test_stepdir_pulse_sequence_and_direction_changes() -> None:
    fake = FakeGpiod()
    waits: list[int] = []
    robot = GpioRobot(
        mixed_settings(pulse_us=7),
        gpiod_module=fake,
        wait_ns=waits.append,
        list_chips=lambda: list(fake.chips),
    )
    robot.open()
    robot.step(Motor.PLIER, 1, 0)
    robot.step(Motor.PLIER, 1, 1)
    robot.step(Motor.PLIER, -1, 2)
    assert [w.values for w in fake.writes] == [
        {PLIER_DIR: 1, PLIER_ENABLE: 1},
        {PLIER_STEP: 1},
        {PLIER_STEP: 0},
        {PLIER_STEP: 1},
        {PLIER_STEP: 0},
        {PLIER_DIR: 0},
        {PLIER_STEP: 1},
        {PLIER_STEP: 0},
    ]
    assert waits == [7000, 7000, 7000]


def test_stepdir_invert_flags_are_active_low_lines() -> None:
    fake = FakeGpiod()
    robot = robot_on(fake, mixed_settings(invert_step=True, invert_dir=True, invert_enable=False))
    robot.open()
    (request,) = fake.live_requests
    assert request.config[PLIER_STEP].active_low is True
    assert request.config[PLIER_DIR].active_low is True
    assert request.config[PLIER_ENABLE].active_low is False
    # Idle and inverted: STEP and DIR sit high.
    assert fake.levels((PLIER_STEP, PLIER_DIR, PLIER_ENABLE)) == (1, 1, 0)
    robot.step(Motor.PLIER, 1, 0)
    assert fake.levels((PLIER_STEP, PLIER_DIR, PLIER_ENABLE)) == (1, 0, 1)


def test_every_line_is_an_output_requested_once_and_inactive() -> None:
    fake = FakeGpiod()
    robot = robot_on(fake, mixed_settings())
    robot.open()
    (request,) = fake.live_requests
    offsets = {o for m in range(5) for o in COILS[m]} | {PLIER_STEP, PLIER_DIR, PLIER_ENABLE}
    assert set(request.config) == offsets
    assert {s.direction for s in request.config.values()} == {fake.line.Direction.OUTPUT}
    assert request.consumer == "halfstep"
    robot.close()
    assert fake.live_requests == []


# -- through the step clock, in virtual time --------------------------------------


class Rig:
    """The ``Session`` (the one engine, no lead), and the gpio robot in a ``StepTimer``
    on a fake chip."""

    def __init__(self, settings: GpioSettings) -> None:
        self.clock = VirtualClock()
        self.fake = FakeGpiod(self.clock)
        self.gpio = robot_on(self.fake, settings)
        self.timer = StepTimer(self.gpio, work_clock_ns=self.clock)
        self.timer.open()
        self.session = Session(parse_config({}).arm, 0)
        self.done: list[RunDone] = []

    def line(self, text: str, t_ns: int) -> object:
        self.clock.now = t_ns
        outcome = self.session.line(text, t_ns)
        assert isinstance(outcome, Accepted | Rejected), outcome
        self.report(self.timer.execute(self.session.take_changes(), t_ns))
        return outcome.reply

    def run_until_idle(self, end_ns: int | None = None) -> None:
        """Poll at each wake-up of the driver or the engine (up to ``end_ns``)."""
        while wakes := [
            w for w in (self.timer.next_wake_ns(), self.session.next_timer_ns()) if w is not None
        ]:
            if end_ns is not None and min(wakes) > end_ns:
                break
            self.poll(min(wakes))

    def poll(self, t_ns: int) -> None:
        """The engine runs ahead of the motors: its changes up to ``t_ns`` go first."""
        self.clock.now = t_ns
        self.session.handle_timer(t_ns)
        self.report(self.timer.execute(self.session.take_changes(), t_ns))
        self.report(self.timer.poll(t_ns))

    def report(self, done: list[RunDone]) -> None:
        self.done += done
        self.session.driver_done(done)

    def writes(self, offsets: tuple[int, ...]) -> list[tuple[int, tuple[int, ...]]]:
        return [
            (w.t_ns, tuple(w.values[o] for o in offsets))
            for w in self.fake.writes
            if set(offsets) <= set(w.values)
        ]


def test_writes_happen_at_their_due_times() -> None:
    rig = Rig(mixed_settings())
    assert rig.line("C!W!0,R,H,3,1|1,L,H,2,2", 0) == OK
    rig.run_until_idle()
    # Steps at t0 + k * interval; then the coils are released when idle.
    assert rig.writes(COILS[0]) == [
        (1 * MS, HALF_STEP_PHASES[1]),
        (2 * MS, HALF_STEP_PHASES[2]),
        (3 * MS, HALF_STEP_PHASES[3]),
        (3 * MS, (0, 0, 0, 0)),
    ]
    assert rig.writes(COILS[1]) == [
        (2 * MS, HALF_STEP_PHASES[7]),
        (4 * MS, HALF_STEP_PHASES[6]),
        (4 * MS, (0, 0, 0, 0)),
    ]
    assert sorted((d.motor, d.direction, d.steps) for d in rig.done) == [
        (Motor.BASE, 1, 3),
        (Motor.SHOULDER, -1, 2),
    ]
    assert rig.session.engine.counters()[:2] == (3, -2)
    assert rig.session.take_corrections() == []


def test_a_chain_on_one_motor_is_not_released_between_sets() -> None:
    rig = Rig(mixed_settings())
    rig.line("C!W!0,R,H,2,1", 0)
    rig.line("A!W!0,L,H,2,1", 0)
    rig.run_until_idle()
    assert rig.writes(COILS[0]) == [
        (1 * MS, HALF_STEP_PHASES[1]),
        (2 * MS, HALF_STEP_PHASES[2]),
        (3 * MS, HALF_STEP_PHASES[1]),
        (4 * MS, HALF_STEP_PHASES[0]),
        (4 * MS, (0, 0, 0, 0)),
    ]
    assert rig.session.engine.counters()[0] == 0


def test_a_cancel_ahead_of_time_makes_no_step_past_the_cut() -> None:
    rig = Rig(mixed_settings())
    rig.line("C!W!0,R,U,0,1", 0)
    rig.run_until_idle(2 * MS)
    # The cancel takes effect at 4.5 ms (arrival + lead): steps 3 and 4 are still made.
    rig.line("C!W!0,N,S,0,1", 4 * MS + 500_000)
    assert rig.done == []  # the run is cut, not over: two steps are still to come
    rig.run_until_idle()
    assert rig.writes(COILS[0]) == [
        (1 * MS, HALF_STEP_PHASES[1]),
        (2 * MS, HALF_STEP_PHASES[2]),
        (3 * MS, HALF_STEP_PHASES[3]),
        (4 * MS, HALF_STEP_PHASES[4]),
        (4 * MS, (0, 0, 0, 0)),
    ]
    assert [d.steps for d in rig.done] == [4]
    assert rig.session.engine.counters()[0] == 4


def test_a_replacing_command_keeps_the_coils_energised() -> None:
    rig = Rig(mixed_settings())
    rig.line("C!W!0,R,U,0,1", 0)
    rig.run_until_idle(5 * MS)
    rig.line("C!W!0,L,H,2,1", 5 * MS)  # the cut and the new run in one batch
    rig.run_until_idle()
    assert rig.writes(COILS[0]) == [
        *((k * MS, HALF_STEP_PHASES[k]) for k in range(1, 6)),
        (6 * MS, HALF_STEP_PHASES[4]),
        (7 * MS, HALF_STEP_PHASES[3]),
        (7 * MS, (0, 0, 0, 0)),  # released once, at the very end
    ]
    assert rig.session.engine.counters()[0] == 3


def test_a_late_cut_keeps_the_steps_made_and_the_counter_follows() -> None:
    rig = Rig(mixed_settings())
    rig.line("C!W!0,R,U,0,1", 0)
    while (wake := rig.timer.next_wake_ns()) is not None and wake <= 6 * MS:
        rig.clock.now = wake  # each step on time, but the cut below reaches it after step 6
        rig.report(rig.timer.poll(wake))
    rig.session.line("C!W!0,N,S,0,1", 3 * MS + 500_000)
    changes = rig.session.take_changes()
    assert [c for c in changes if isinstance(c, RunCut)] == [RunCut(1, Motor.BASE, 3, 3_500_000)]
    rig.clock.now = 6 * MS + 1
    rig.report(rig.timer.execute(changes, 6 * MS + 1))
    assert rig.done == [RunDone(1, Motor.BASE, 1, 6)]
    assert len(rig.writes(COILS[0])) == 7  # six steps, then released
    assert rig.writes(COILS[0])[-1] == (6 * MS + 1, (0, 0, 0, 0))
    (correction,) = rig.session.take_corrections()
    assert (correction.planned, correction.made) == (3, 6)
    assert rig.session.engine.counters()[0] == 6


def test_a_stall_shifts_the_writes_and_the_counter_follows_the_steps_made() -> None:
    rig = Rig(mixed_settings())
    rig.line("C!W!0,R,U,0,1", 0)
    rig.run_until_idle(2 * MS)
    rig.poll(4 * MS + 300_000)  # a stall: step 3 was due at 3 ms, step 4 at 4 ms
    rig.session.line("C!W!0,N,S,0,1", 6 * MS)  # a stop at 6 ms, reaching the driver in time
    rig.clock.now = 4 * MS + 300_001
    rig.report(rig.timer.execute(rig.session.take_changes(), rig.clock.now))
    rig.run_until_idle()
    # No burst: step 4 follows step 3 one interval later; step 5 would come
    # after the cut's instant, so the run ends with 4 steps where the plan
    # counted 6, and the coils are released with the last step made.
    assert rig.writes(COILS[0]) == [
        (MS, HALF_STEP_PHASES[1]),
        (2 * MS, HALF_STEP_PHASES[2]),
        (4 * MS + 300_000, HALF_STEP_PHASES[3]),
        (5 * MS + 300_000, HALF_STEP_PHASES[4]),
        (5 * MS + 300_000, (0, 0, 0, 0)),
    ]
    assert rig.done == [RunDone(1, Motor.BASE, 1, 4)]
    (correction,) = rig.session.take_corrections()
    assert (correction.planned, correction.made) == (6, 4)
    assert rig.session.engine.counters()[0] == 4


def test_coils_held_when_release_when_idle_is_false() -> None:
    rig = Rig(uln_settings(release=False))
    rig.line("C!W!2,R,H,2,1", 0)
    rig.run_until_idle()
    assert rig.writes(COILS[2]) == [(MS, HALF_STEP_PHASES[1]), (2 * MS, HALF_STEP_PHASES[2])]
    assert rig.timer.halt() == []
    assert rig.fake.levels(COILS[2]) == HALF_STEP_PHASES[2]
    rig.timer.close()  # close always de-energises
    assert rig.fake.levels(COILS[2]) == (0, 0, 0, 0)


def test_stepdir_enable_released_when_idle() -> None:
    rig = Rig(mixed_settings())
    rig.line("C!W!5,R,H,1,1", 0)
    rig.run_until_idle()
    assert [(w.t_ns, w.values) for w in rig.fake.writes] == [
        (MS, {PLIER_DIR: 1, PLIER_ENABLE: 1}),
        (MS, {PLIER_STEP: 1}),
        (MS, {PLIER_STEP: 0}),
        (MS, {PLIER_ENABLE: 0}),
    ]


def test_stepdir_pulses_at_their_due_times_both_ways() -> None:
    rig = Rig(mixed_settings())
    rig.line("C!W!5,R,H,2,2", 0)
    rig.line("A!W!5,L,H,1,1", 0)
    rig.run_until_idle()
    assert [(w.t_ns, w.values) for w in rig.fake.writes] == [
        (2 * MS, {PLIER_DIR: 1, PLIER_ENABLE: 1}),
        (2 * MS, {PLIER_STEP: 1}),
        (2 * MS, {PLIER_STEP: 0}),
        (4 * MS, {PLIER_STEP: 1}),
        (4 * MS, {PLIER_STEP: 0}),
        (5 * MS, {PLIER_DIR: 0}),
        (5 * MS, {PLIER_STEP: 1}),
        (5 * MS, {PLIER_STEP: 0}),
        (5 * MS, {PLIER_ENABLE: 0}),
    ]
    assert rig.session.engine.counters()[5] == 1


def test_ramped_runs_are_written_at_their_exact_instants() -> None:
    """decisions.md 8: a coil motor and a STEP/DIR one on ramps, one cut and
    slowed down, the other reversing; the lines change at each step's instant."""
    clock = VirtualClock()
    fake = FakeGpiod(clock)
    settings = mixed_settings()
    timer = StepTimer(robot_on(fake, settings), work_clock_ns=clock)
    timer.open()
    a = ramp.accel_per_ns2(20_000)
    (jog,) = ramp.keep_rate(ramp.at_rest(0), 1, MS, a)
    (move,) = ramp.move(ramp.at_rest(0), -1, 120, 2 * MS, a)
    cut_ns = 100 * MS
    kept, state = jog.cut(cut_ns)
    back = ramp.move(state, -1, 30, MS, a)  # slows to rest, then 30 back
    runs = {
        "jog": Run(1, Motor.ELBOW, 1, jog.time_of_step(1), MS, None, jog),
        "move": Run(2, Motor.PLIER, -1, move.time_of_step(1), 2 * MS, 120, move),
    }
    later = [
        Run(3 + i, Motor.ELBOW, m.direction, m.time_of_step(1), MS, m.count, m)
        for i, m in enumerate(back)
    ]
    done = timer.execute([RunStarted(r) for r in runs.values()], 0)

    def drive(end_ns: int) -> None:
        nonlocal done
        while (wake := timer.next_wake_ns()) is not None and wake <= end_ns:
            clock.now = wake
            done += timer.poll(wake)

    drive(cut_ns - 5 * MS)
    clock.now = cut_ns - 5 * MS
    done += timer.execute(
        [RunCut(1, Motor.ELBOW, kept, cut_ns), *(RunStarted(r) for r in later)], clock.now
    )
    drive(10**10)
    expected: list[Made] = [(Motor.ELBOW, 1, jog.time_of_step(k)) for k in range(1, kept + 1)]
    for run in [runs["move"], *later]:
        assert run.count is not None
        expected += [(run.motor, run.direction, run.step_ns(k)) for k in range(1, run.count + 1)]
    made = steps_on_the_lines(fake, settings)
    assert sorted(made, key=lambda s: (s[2], s[0])) == sorted(expected, key=lambda s: (s[2], s[0]))
    assert [t for _, _, t in made] == sorted(t for _, _, t in made)
    assert sorted((d.run_id, d.steps) for d in done) == [
        (1, kept),
        (2, 120),
        *((r.run_id, r.count) for r in later),
    ]


# -- start-up validation -------------------------------------------------------------


def test_pin_used_twice_is_a_config_error_naming_motor_and_pin() -> None:
    data = {
        "robot": "gpio",
        "motor": {
            str(m): {"driver": {"kind": "uln2003", "pins": list(range(4 * m, 4 * m + 4))}}
            for m in range(6)
        },
    }
    data["motor"]["5"]["driver"]["pins"] = [20, 21, 22, 3]  # 3 is motor 0's IN4
    with pytest.raises(ConfigError) as caught:
        parse_config(data, "arm.toml")
    assert str(caught.value) == (
        "arm.toml: motor.5.driver: pin 3 (motor 5 IN4) is already used by motor 0 IN4"
    )


def test_name_and_offset_of_the_same_line_are_caught_at_open() -> None:
    fake = FakeGpiod()
    fake.chips["/dev/gpiochip0"].names["GPIO0"] = 0
    drivers = list(uln_settings().drivers)
    drivers[4] = Uln2003(("GPIO0", 17, 18, 19))
    robot = robot_on(fake, GpioSettings(drivers=tuple(drivers)))
    with pytest.raises(RobotError) as caught:
        robot.open()
    assert str(caught.value) == (
        "gpio: line 0 is used twice: motor 0 IN1 (pin 0) and motor 4 IN1 (pin 'GPIO0')"
    )
    assert fake.live_requests == []


def test_missing_chip() -> None:
    fake = FakeGpiod()
    robot = robot_on(fake, GpioSettings(chip="/dev/gpiochip9", drivers=uln_settings().drivers))
    with pytest.raises(RobotError, match=r"cannot open chip /dev/gpiochip9: no such file"):
        robot.open()


def test_chip_by_label_and_unknown_label() -> None:
    fake = FakeGpiod()
    fake.add_chip("/dev/gpiochip4", "gpiochip4", "pinctrl-rp1")
    robot = robot_on(fake, GpioSettings(chip="pinctrl-rp1", drivers=uln_settings().drivers))
    robot.open()
    assert fake.requests[0]._state.path == "/dev/gpiochip4"
    robot.close()
    lost = robot_on(fake, GpioSettings(chip="pinctrl-bcm", drivers=uln_settings().drivers))
    with pytest.raises(RobotError) as caught:
        lost.open()
    assert str(caught.value) == (
        "gpio: no chip called 'pinctrl-bcm'; chips here: "
        "/dev/gpiochip0 (pinctrl-fake), /dev/gpiochip4 (pinctrl-rp1)"
    )


def test_line_out_of_range_names_motor_and_pin() -> None:
    fake = FakeGpiod()
    drivers = list(uln_settings().drivers)
    drivers[2] = Uln2003((8, 9, 10, 99))
    robot = robot_on(fake, GpioSettings(drivers=tuple(drivers)))
    with pytest.raises(RobotError) as caught:
        robot.open()
    assert str(caught.value).startswith("gpio: motor 2 IN4 (pin 99): no such line on this chip")
    assert fake.live_requests == []


def test_busy_line_names_motor_pin_and_user() -> None:
    fake = FakeGpiod()
    fake.chips["/dev/gpiochip0"].busy[9] = "pigpiod"
    robot = robot_on(fake, uln_settings())
    with pytest.raises(RobotError) as caught:
        robot.open()
    assert str(caught.value) == "gpio: line 9 (motor 2 IN2) is busy: used by 'pigpiod'"
    assert fake.live_requests == []


@pytest.mark.parametrize(
    ("driver", "message"),
    [
        (
            {"kind": "l298"},
            'motor.0.driver.kind: must be one of uln2003, stepdir, none, got "l298"',
        ),
        ({}, "motor.0.driver.kind: missing (one of uln2003, stepdir, none)"),
        ({"kind": "uln2003"}, "motor.0.driver.pins: missing (a uln2003 driver needs 4 pins: IN1"),
        ({"kind": "uln2003", "pins": [1, 2, 3]}, "motor.0.driver.pins: must be a list of 4 pins"),
        ({"kind": "uln2003", "pins": [1, 2, 3, 4], "mode": "micro"}, "motor.0.driver.mode"),
        ({"kind": "stepdir", "step": 1}, "motor.0.driver.dir: missing"),
        (
            {"kind": "stepdir", "step": 1, "dir": 2, "pulse_us": 0},
            "motor.0.driver.pulse_us: must be between 1 and 100 microseconds, got 0",
        ),
        (
            {"kind": "stepdir", "step": 1, "dir": 2, "pulse_us": 1.5},
            "motor.0.driver.pulse_us: must be a whole number of microseconds, got 1.5",
        ),
        (
            {"kind": "none", "pins": [1, 2, 3, 4]},
            "motor.0.driver.pins: unknown key; known keys are kind",
        ),
        ({"kind": "stepdir", "step": 1, "dir": True}, "motor.0.driver.dir: must be a line offset"),
        ({"kind": "uln2003", "pins": [1, 2, 3, 4], "speed": 3}, "motor.0.driver.speed: unknown"),
    ],
)
def test_bad_driver_tables(driver: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError) as caught:
        parse_config({"motor": {"0": {"driver": driver}}}, "arm.toml")
    assert str(caught.value).startswith("arm.toml: ")
    assert message in str(caught.value)


def test_gpio_robot_needs_every_motor_described() -> None:
    data = {"robot": "gpio", "motor": {"0": {"driver": {"kind": "none"}}}}
    with pytest.raises(ConfigError) as caught:
        parse_config(data, "arm.toml")
    assert "missing: 1, 2, 3, 4, 5" in str(caught.value)
    assert 'kind = "none"' in str(caught.value)


def test_not_wired_motors_count_but_write_nothing() -> None:
    fake = FakeGpiod()
    robot = robot_on(fake, GpioSettings(drivers=tuple(NotWired() for _ in MOTORS)))
    robot.open()
    robot.step(Motor.HAND, 1, 0)
    assert fake.writes == []
    assert fake.requests == []


def test_without_the_extra_a_clear_message(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "gpiod", None)  # import gpiod raises ImportError
    robot = GpioRobot(uln_settings(), list_chips=lambda: ["/dev/gpiochip0"])
    with pytest.raises(RobotError) as caught:
        robot.open()
    assert str(caught.value) == (
        "the gpio robot needs the gpiod package: pip install 'halfstep[gpio]'"
    )


def test_registry_builds_the_gpio_robot_only_with_its_settings() -> None:
    robot = make_robot("gpio", None, uln_settings())
    assert isinstance(robot, StepTimer)
    assert isinstance(robot.driver, GpioRobot)
    assert robot.name == "gpio"
    with pytest.raises(RobotError, match=r"\[gpio\] and \[motor.N.driver\]"):
        make_robot("gpio")


# -- faults and recovery ---------------------------------------------------------------


def test_a_failed_write_stops_everything_and_r_recovers() -> None:
    rig = Rig(uln_settings())
    rig.line("C!W!0,R,U,0,1|1,R,U,0,1", 0)
    rig.run_until_idle(2 * MS)
    rig.fake.fail_writes = OSError(errno.EIO, "Input/output error")
    rig.clock.now = 3 * MS
    with pytest.raises(RobotError) as caught:
        rig.timer.poll(3 * MS)
    assert str(caught.value) == "gpio: write failed: input/output error"
    # The step process stops every motor: each run ends with the steps really made.
    done = rig.timer.halt()
    assert sorted((d.motor, d.steps) for d in done) == [(Motor.BASE, 2), (Motor.SHOULDER, 2)]
    assert rig.timer.next_wake_ns() is None
    rig.session.robot_fault(str(caught.value), 3 * MS)
    rig.report(rig.timer.execute(rig.session.take_changes(), 3 * MS))
    rig.report(done)
    assert rig.session.engine.idle
    assert rig.session.engine.counters()[:2] == (2, 2)  # the counters follow the motors
    # Both motors' third steps were one write (due at one instant), and it
    # failed: made or not, nobody knows, for either. Their positions are
    # marked uncertain, by one half-step at most.
    assert rig.fake.writes[-1].t_ns == 2 * MS  # the last write that went through
    assert rig.session.uncertainty() == {Motor.BASE: 1, Motor.SHOULDER: 1}
    reply = rig.line("C!W!2,R,H,5,1", 4 * MS)
    assert isinstance(reply, Error)
    assert "robot fault: gpio: write failed" in reply.message
    # R!! once the line works again: the lines are requested again.
    rig.fake.fail_writes = None
    assert isinstance(rig.session.line("R!!", 5 * MS), Waiting)  # its reply: the re-init's
    rig.report(rig.timer.execute(rig.session.take_changes(), 5 * MS))
    rig.timer.reinit()
    assert rig.session.reinit_done(None) == OK
    assert len(rig.fake.requests) == 2 and rig.fake.requests[0].released
    assert len(rig.fake.live_requests) == 1
    assert rig.line("C!W!2,R,H,1,1", 6 * MS) == OK
    rig.run_until_idle()
    assert rig.writes(COILS[2]) == [(7 * MS, HALF_STEP_PHASES[1]), (7 * MS, (0, 0, 0, 0))]
    assert rig.session.engine.counters()[:3] == (2, 2, 1)


def test_reinit_failure_is_a_robot_error_with_the_reason() -> None:
    rig = Rig(uln_settings())
    # Another program grabs a line while ours are released for the re-init.
    rig.fake.chips["/dev/gpiochip0"].busy[0] = "other"
    with pytest.raises(RobotError) as caught:
        rig.timer.reinit()
    assert str(caught.value) == "gpio: line 0 (motor 0 IN1) is busy: used by 'other'"
    assert rig.session.reinit_done(str(caught.value)) == Error(
        "re-init failed: gpio: line 0 (motor 0 IN1) is busy: used by 'other'"
    )
    assert rig.session.fault is not None
    del rig.fake.chips["/dev/gpiochip0"].busy[0]
    rig.timer.reinit()
    assert rig.session.reinit_done(None) == OK
    assert rig.session.fault is None


def test_reinit_resets_the_phase() -> None:
    fake = FakeGpiod()
    robot = robot_on(fake, uln_settings())
    robot.open()
    robot.step(Motor.BASE, 1, 0)
    robot.step(Motor.BASE, 1, 1)
    robot.reinit()
    robot.step(Motor.BASE, 1, 2)
    assert coil_writes(fake, 0) == [
        HALF_STEP_PHASES[1],
        HALF_STEP_PHASES[2],
        (0, 0, 0, 0),  # de-energised first
        HALF_STEP_PHASES[1],  # phase back to the start
    ]


# -- the kernel's own simulator, where there is one -------------------------------------

GPIO_SIM = "/sys/kernel/config/gpio-sim"


@pytest.mark.skipif(
    not os.path.isdir(GPIO_SIM),
    reason=f"this kernel offers no gpio-sim chip ({GPIO_SIM} is absent: needs "
    "CONFIG_GPIO_SIM and configfs mounted)",
)
def test_against_a_gpio_sim_chip() -> None:  # pragma: no cover - needs the kernel module
    import gpiod

    chips = [p for p in sorted(os.listdir("/dev")) if p.startswith("gpiochip")]
    sim = [f"/dev/{c}" for c in chips if "gpio-sim" in gpiod.Chip(f"/dev/{c}").get_info().label]
    if not sim:
        pytest.skip("gpio-sim is available but no simulated chip is configured")
    robot = GpioRobot(uln_settings(), list_chips=lambda: sim)
    robot.open()
    robot.step(Motor.BASE, 1, 0)
    robot.close()


@pytest.mark.parametrize("name", ["gpio-uln2003.toml", "gpio-stepdir.toml"])
def test_example_configurations_load_and_open(name: str) -> None:
    from pathlib import Path

    from halfstep.config import load_config

    path = Path(__file__).resolve().parents[2] / "examples" / name
    config = load_config(path)
    assert config.robot == "gpio" and config.gpio is not None
    fake = FakeGpiod()
    fake.add_chip("/dev/gpiochip4", "gpiochip4", "pinctrl-rp1")
    robot = GpioRobot(
        config.gpio, gpiod_module=fake, wait_ns=lambda ns: None, list_chips=lambda: list(fake.chips)
    )
    robot.open()
    robot.step(Motor.BASE, 1, 0)
    robot.close()
    assert fake.live_requests == []


def test_a_release_that_failed_is_said_and_tried_again_at_the_next_idle(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """The coils of a motor at rest are released (a 28BYJ-48 heats up if
    they are not); a write that fails then is logged, and the motor counts
    as energised still, so the next idle releases it."""
    fake = FakeGpiod()
    robot = robot_on(fake, uln_settings())
    robot.open()
    robot.step(Motor.ELBOW, 1, 0)
    assert fake.levels(COILS[2]) == HALF_STEP_PHASES[1]
    fake.fail_writes = OSError(errno.EIO, "Input/output error")
    with caplog.at_level("WARNING", logger="halfstep.robots.gpio.driver"):
        robot.idle(Motor.ELBOW)  # never raises
    assert "releasing motor 2's lines failed (input/output error)" in caplog.text
    assert fake.levels(COILS[2]) == HALF_STEP_PHASES[1]
    fake.fail_writes = None
    robot.idle_all()
    assert fake.levels(COILS[2]) == (0, 0, 0, 0)
