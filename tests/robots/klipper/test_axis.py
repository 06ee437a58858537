"""One motor's stop state machine (robots/klipper/axis.py), in virtual time, with no MCU.

The MCU's clock runs at 1 GHz from tick 0 at host time 0, so a tick is a
nanosecond and every tick below is exact. The test plays the MCU: it reads
the commands the axis sends (``Link.sent``), and answers with
``on_trsync_state`` and ``on_position`` as the firmware would.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from halfstep.config.klipper import KlipperMotor
from halfstep.engine.plan import Run, RunCut, RunDone
from halfstep.protocol.model import Motor
from halfstep.robots.klipper.axis import RETRY_NS, Axis, StopState
from halfstep.robots.klipper.clocksync import ClockSync
from halfstep.robots.klipper.report import Reports
from halfstep.robots.klipper.runstate import SEND_MARGIN_NS, AxisContext

MS = 1_000_000
DEADMAN_NS = 500 * MS
QUEUE_NS = 250 * MS
T0 = 1000 * MS  # the host's time when a test begins
STEPPER, TRSYNC = 0, 1


@dataclass
class Link:
    """What the axis sent, in order; ``steps_before`` plays it as the MCU's stepper does."""

    sent: list[tuple[str, dict[str, int]]] = field(default_factory=list)

    def __call__(self, name: str, /, **values: int) -> None:
        self.sent.append((name, values))

    def take(self) -> list[tuple[str, dict[str, int]]]:
        sent, self.sent = self.sent, []
        return sent

    def steps_before(self, history: list[tuple[str, dict[str, int]]], tick: int) -> int:
        """The signed steps the stepper makes of ``history`` before ``tick``."""
        clock, sign, position = 0, -1, 0
        for name, values in history:
            if name == "reset_step_clock":
                clock = values["clock"]
            elif name == "set_next_step_dir":
                sign = 1 if values["dir"] else -1
            elif name == "queue_step":
                for _ in range(values["count"]):
                    clock += values["interval"]
                    if clock < tick:
                        position += sign
        return position


@dataclass
class Bench:
    axis: Axis
    link: Link
    reports: Reports
    history: list[tuple[str, dict[str, int]]] = field(default_factory=list)
    next_id: int = 1

    def run(
        self, count: int | None, *, first_ns: int, interval_ns: int = MS, direction: int = 1
    ) -> Run:
        run = Run(self.next_id, Motor.BASE, direction, first_ns, interval_ns, count)
        self.next_id += 1
        self.axis.start(run)
        return run

    def service(self, now_ns: int) -> list[tuple[str, dict[str, int]]]:
        sync = self.axis.ctx.sync
        self.axis.service(
            now_ns,
            horizon=sync.tick_at(now_ns + QUEUE_NS),
            low_water=sync.tick_at(now_ns + QUEUE_NS * 3 // 4),
            budget=128,
            per_axis=100,
        )
        return self.sent()

    def sent(self) -> list[tuple[str, dict[str, int]]]:
        sent = self.link.take()
        self.history += sent
        return sent

    def names(self) -> list[str]:
        return [name for name, _ in self.sent()]

    def position_at(self, tick: int) -> int:
        return self.link.steps_before(self.history, tick)


def bench(*, wired: bool = True) -> Bench:
    sync = ClockSync(1_000_000_000)
    sync.start(0, 0, 0)
    link = Link()
    reports = Reports()
    ctx = AxisContext(sync, link, reports, DEADMAN_NS, QUEUE_NS, rtt_ns=lambda: 0)
    settings = KlipperMotor("PA0", "PA1", "PA2") if wired else None
    axis = Axis(Motor.BASE, settings, ctx)
    axis.feed.oid, axis.feed.trsync = STEPPER, TRSYNC  # as connecting sets them
    return Bench(axis, link, reports)


def ended(b: Bench) -> dict[int, int]:
    return {d.run_id: d.steps for d in b.reports.take()}


def test_a_run_is_armed_queued_and_reported_once_its_last_step_is_past() -> None:
    b = bench()
    run = b.run(10, first_ns=T0 + 10 * MS, interval_ns=10 * MS)
    assert b.service(T0) == [
        ("trsync_start", {"oid": TRSYNC, "report_clock": 0, "report_ticks": 0, "expire_reason": 2}),
        ("stepper_stop_on_trigger", {"oid": STEPPER, "trsync_oid": TRSYNC}),
        ("trsync_set_timeout", {"oid": TRSYNC, "clock": T0 + DEADMAN_NS}),
        ("reset_step_clock", {"oid": STEPPER, "clock": T0}),
        ("set_next_step_dir", {"oid": STEPPER, "dir": 1}),
        ("queue_step", {"oid": STEPPER, "interval": 10 * MS, "count": 10, "add": 0}),
    ]
    b.service(run.step_ns(10) - 1)
    assert ended(b) == {}
    b.service(run.step_ns(10))
    assert ended(b) == {run.run_id: 10}
    assert b.axis.state is StopState.IDLE
    assert not b.axis.busy


def test_the_dead_mans_switch_is_pushed_ahead_while_armed() -> None:
    b = bench()
    b.run(1, first_ns=T0 + MS)
    b.service(T0)
    # Renewed once a quarter of the timeout has gone by, not before.
    assert b.service(T0 + DEADMAN_NS // 4 - 1) == []
    assert b.service(T0 + DEADMAN_NS // 4) == [
        ("trsync_set_timeout", {"oid": TRSYNC, "clock": T0 + DEADMAN_NS // 4 + DEADMAN_NS})
    ]


def test_a_cut_of_steps_not_sent_yet_only_lowers_the_count() -> None:
    b = bench()
    run = b.run(None, first_ns=T0 + 400 * MS)  # past the 250 ms queued
    b.service(T0)
    b.axis.cut(RunCut(run.run_id, run.motor, 25, run.step_ns(25)), T0)
    assert b.axis.state is StopState.IDLE
    b.service(T0 + 200 * MS)
    assert [v["count"] for n, v in b.sent() + b.history if n == "queue_step"] == [25]
    assert not [n for n, _ in b.history if n in ("trsync_trigger", "stepper_get_position")]
    b.service(run.step_ns(25))
    assert ended(b) == {run.run_id: 25}


def test_a_cut_of_queued_steps_stops_the_motor_between_two_steps() -> None:
    b = bench()
    run = b.run(None, first_ns=T0 + 10 * MS)  # a step every ms
    b.service(T0)
    cut_ns = T0 + 40 * MS
    b.axis.cut(RunCut(run.run_id, run.motor, 50, run.step_ns(50)), cut_ns)
    # Half way between step 50 and step 51.
    stop_tick = run.step_ns(50) + MS // 2
    assert b.sent() == [("trsync_set_timeout", {"oid": TRSYNC, "clock": stop_tick})]
    assert b.axis.state is StopState.CUTTING
    # The MCU stops the motor there and says so: the position is asked to
    # confirm the count, and the motor takes steps again at once.
    b.axis.on_trsync_state(stop_tick, stop_tick + 30_000)
    assert b.sent() == [("stepper_get_position", {"oid": STEPPER})]
    assert b.axis.state is StopState.IDLE
    assert ended(b) == {}
    b.axis.on_position(b.position_at(stop_tick))
    assert ended(b) == {run.run_id: 50}
    follow = b.run(5, first_ns=stop_tick + 10 * MS, direction=-1)
    names = [n for n, _ in b.service(stop_tick + MS)]
    assert names[:3] == ["trsync_start", "stepper_stop_on_trigger", "trsync_set_timeout"]
    # A stopped stepper wants a fresh step clock; its DIR pin is 0 again.
    assert names[3:] == ["reset_step_clock", "queue_step"]
    b.service(follow.step_ns(5))
    assert ended(b) == {follow.run_id: 5}


def test_a_position_other_than_expected_after_a_cut_is_a_fault_with_the_true_count() -> None:
    b = bench()
    run = b.run(None, first_ns=T0 + 10 * MS)
    b.service(T0)
    b.axis.cut(RunCut(run.run_id, run.motor, 50, run.step_ns(50)), T0 + 40 * MS)
    stop_tick = run.step_ns(50) + MS // 2
    b.axis.on_trsync_state(stop_tick, stop_tick)
    b.axis.on_position(48)
    assert ended(b) == {run.run_id: 48}
    assert b.reports.fault == "motor 0: the MCU stopped it at position 48, 50 expected"


def test_a_wrong_position_is_charged_to_the_run_the_stop_ended() -> None:
    b = bench()
    run = b.run(None, first_ns=T0 + 10 * MS)
    after = b.run(30, first_ns=T0 + 500 * MS)
    b.service(T0)
    b.axis.cut(RunCut(after.run_id, after.motor, 0, after.first_ns), T0 + 20 * MS)
    assert b.sent() == []  # none of its steps sent: no stop needed
    b.axis.cut(RunCut(run.run_id, run.motor, 50, run.step_ns(50)), T0 + 40 * MS)
    stop_tick = run.step_ns(50) + MS // 2
    b.axis.on_trsync_state(stop_tick, stop_tick)
    b.axis.on_position(47)
    assert ended(b) == {run.run_id: 47, after.run_id: 0}
    assert b.reports.fault == "motor 0: the MCU stopped it at position 47, 50 expected"


def test_a_cut_too_close_to_now_triggers_at_once_and_counts_from_the_position() -> None:
    b = bench()
    run = b.run(None, first_ns=T0 + 10 * MS)
    b.service(T0)
    now = run.step_ns(30) + 200_000
    # The tick between steps 30 and 31 lies inside the send margin.
    assert run.step_ns(30) + MS // 2 < now + SEND_MARGIN_NS
    b.axis.cut(RunCut(run.run_id, run.motor, 30, run.step_ns(30)), now)
    assert b.sent() == [("trsync_trigger", {"oid": TRSYNC, "reason": 1})]
    assert b.axis.state is StopState.TRIGGERED
    stopped_at = now + 100_000  # the trigger reaches the MCU: step 31 not made
    b.axis.on_trsync_state(0, stopped_at)
    assert b.sent() == [("stepper_get_position", {"oid": STEPPER})]
    assert b.axis.state is StopState.POSITION
    b.axis.on_position(b.position_at(stopped_at))
    assert ended(b) == {run.run_id: 30}
    assert b.axis.state is StopState.IDLE
    assert b.reports.fault is None


def test_halt_stops_a_moving_motor_and_ends_every_run_with_the_steps_made() -> None:
    b = bench()
    first = b.run(20, first_ns=T0 + 10 * MS)
    second = b.run(20, first_ns=first.step_ns(20) + MS, direction=-1)
    b.service(T0)
    now = first.step_ns(20) + 5 * MS + MS // 2  # 5 steps into the second run
    b.axis.halt(now)
    assert b.sent() == [("trsync_trigger", {"oid": TRSYNC, "reason": 3})]
    b.axis.on_trsync_state(0, now)
    b.sent()
    b.axis.on_position(b.position_at(now))
    assert b.position_at(now) == 20 - 5
    assert ended(b) == {first.run_id: 20, second.run_id: 5}
    assert not b.axis.busy


def test_halt_of_an_idle_motor_sends_nothing() -> None:
    b = bench()
    run = b.run(None, first_ns=T0 + 400 * MS)  # nothing of it on the MCU yet
    b.service(T0)
    b.axis.halt(T0 + MS)
    assert b.sent() == []
    assert ended(b) == {run.run_id: 0}


def test_an_unasked_stop_while_moving_is_the_dead_mans_switch() -> None:
    b = bench()
    b.run(None, first_ns=T0 + 10 * MS)
    b.service(T0)
    fired = T0 + DEADMAN_NS
    b.axis.on_trsync_state(fired, fired + 400 * MS)
    assert b.reports.fault == (
        "the MCU's dead man's switch stopped motor 0: it heard nothing from the host "
        "for 500 ms (the host stalled (it noticed 400 ms later))"
    )
    assert b.sent() == [("stepper_get_position", {"oid": STEPPER})]
    assert b.axis.state is StopState.POSITION


def test_a_report_for_a_trsync_not_armed_changes_nothing() -> None:
    b = bench()
    b.axis.on_trsync_state(T0, T0)
    assert b.sent() == []
    assert b.reports.fault is None
    assert b.axis.state is StopState.IDLE


def test_unanswered_questions_are_asked_again_and_only_the_latest_answer_counts() -> None:
    b = bench()
    run = b.run(None, first_ns=T0 + 10 * MS)
    b.service(T0)
    now = T0 + 50 * MS + MS // 2
    b.axis.halt(now)
    b.sent()
    assert b.service(now + RETRY_NS - 1) == []
    assert b.service(now + RETRY_NS) == [("trsync_trigger", {"oid": TRSYNC, "reason": 3})]
    # Both triggers are answered: the second answer is stale.
    b.axis.on_trsync_state(0, now + RETRY_NS)
    assert b.sent() == [("stepper_get_position", {"oid": STEPPER})]
    b.axis.on_trsync_state(0, now + RETRY_NS)
    assert b.sent() == []
    # The position is lost: asked again; the first (late) answer is ignored.
    later = now + 2 * RETRY_NS
    assert b.service(later) == [("stepper_get_position", {"oid": STEPPER})]
    b.axis.on_position(999)
    assert ended(b) == {}
    b.axis.on_position(b.position_at(now))
    assert ended(b) == {run.run_id: run.steps_until(now)}


def test_a_lost_report_of_a_cut_is_followed_by_a_trigger() -> None:
    b = bench()
    run = b.run(None, first_ns=T0 + 10 * MS)
    b.service(T0)
    b.axis.cut(RunCut(run.run_id, run.motor, 50, run.step_ns(50)), T0 + 40 * MS)
    stop_tick = run.step_ns(50) + MS // 2
    b.sent()
    assert b.service(stop_tick + RETRY_NS) == []
    assert b.service(stop_tick + RETRY_NS + 1) == [("trsync_trigger", {"oid": TRSYNC, "reason": 1})]
    assert b.axis.state is StopState.TRIGGERED


@pytest.mark.parametrize("cut_at", [7, 12])
def test_an_unwired_motor_is_counted_by_time(cut_at: int) -> None:
    b = bench(wired=False)
    run = b.run(None, first_ns=T0 + MS)
    b.axis.cut(RunCut(run.run_id, run.motor, cut_at, run.step_ns(cut_at)), T0)
    b.service(run.step_ns(cut_at) - 1)
    assert ended(b) == {}
    b.service(run.step_ns(cut_at))
    assert ended(b) == {run.run_id: cut_at}
    assert b.sent() == []


def test_an_unwired_motor_halted_mid_run_counts_the_steps_due() -> None:
    b = bench(wired=False)
    run = b.run(20, first_ns=T0 + MS)
    b.service(T0 + 5 * MS)
    b.axis.halt(run.step_ns(8))
    assert ended(b) == {run.run_id: 8}
    assert not b.axis.busy


def test_a_new_link_stops_the_motor_and_reads_its_position() -> None:
    b = bench()
    b.axis.new_link()
    assert b.sent() == [
        ("trsync_trigger", {"oid": TRSYNC, "reason": 3}),
        ("stepper_get_position", {"oid": STEPPER}),
    ]
    b.axis.on_position(-12)
    assert b.axis.position == -12
    assert ended(b) == {}


def test_runs_done_carry_motor_and_direction() -> None:
    b = bench()
    run = b.run(3, first_ns=T0 + MS, direction=-1)
    b.service(T0)
    b.service(run.step_ns(3))
    assert b.reports.take() == [RunDone(run.run_id, Motor.BASE, -1, 3)]


def _bounds(b: Bench) -> dict[int, tuple[int, int | None]]:
    return {d.run_id: (d.steps, d.error_bound) for d in b.reports.take()}


def test_after_a_shutdown_the_position_ends_every_run_exactly() -> None:
    b = bench()
    first = b.run(20, first_ns=T0 + 10 * MS)
    second = b.run(None, first_ns=first.step_ns(20) + MS, direction=-1)
    b.service(T0)
    b.axis.ask_position()  # asked while shut down: answered with is_shutdown, never
    b.sent()
    shutdown = first.step_ns(20) + 7 * MS + MS // 2  # the tick the MCU stopped at
    assert b.axis.after_shutdown(shutdown, shutdown)
    assert b.sent() == [("stepper_get_position", {"oid": STEPPER})]
    # The MCU had fallen behind: it made 3 steps of the second run, not 7.
    b.axis.on_position(20 - 3)
    assert _bounds(b) == {first.run_id: (20, 0), second.run_id: (3, 0)}
    assert not b.axis.busy


def test_after_a_shutdown_a_position_no_run_explains_is_no_count_at_all() -> None:
    b = bench()
    run = b.run(None, first_ns=T0 + 10 * MS)
    b.service(T0)
    b.sent()
    assert b.axis.after_shutdown(T0 + 30 * MS, T0 + 30 * MS)
    b.axis.on_position(-5)  # backwards: no split of the run's steps gives it
    ((steps, bound),) = _bounds(b).values()
    assert bound is None
    assert steps == run.steps_until(T0 + 30 * MS)


def test_an_idle_motor_has_nothing_to_ask_after_a_shutdown() -> None:
    b = bench()
    b.run(None, first_ns=T0 + 400 * MS)  # nothing of it on the MCU yet
    b.service(T0)
    b.sent()
    assert not b.axis.after_shutdown(T0 + MS, None)
    assert b.sent() == []


def test_abandoned_runs_are_an_estimate_bounded_by_the_steps_known_made() -> None:
    b = bench()
    first = b.run(30, first_ns=T0 + 10 * MS)
    second = b.run(None, first_ns=first.step_ns(30) + MS, direction=-1)
    b.service(T0)
    limit = second.step_ns(40)  # the MCU stopped here at the latest
    known = first.step_ns(25)  # and had run past here for certain
    b.axis.abandon(limit, limit, known)
    assert _bounds(b) == {first.run_id: (30, 5), second.run_id: (40, 40)}
