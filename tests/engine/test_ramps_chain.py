"""Ramps in the chain (decisions.md 8): every rule of sections 3 to 5 with ``accel`` on.

A ``Drive`` is the ``Session`` with a robot's plan (lead 0), woken whenever it
asks, as the step clock's one timer does, with every plan change it hands
out kept: the steps a driver would make are the runs' steps, cuts applied.
Expectations are computed independently, from the motion's formulas in
exact integers (``isqrt``), never from the engine's own ramp code.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from fractions import Fraction

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.engine import Session
from halfstep.engine.plan import Halt, PlanChange, Run, RunCut, RunStarted
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec
from halfstep.protocol.model import Motor
from halfstep.protocol.replies import OK, Error, format_reply

from . import MS, S

A = 2000  # half-steps per s**2: 1,000 half-steps a second after 0.5 s and 250 half-steps
RATE = Fraction(1, 10**6)  # 1,000 half-steps a second, in half-steps per ns


def ramped_arm(accel: int | Fraction = A, *motors: int, **changes: object) -> ArmSpec:
    """The default arm with ``accel`` on ``motors`` (motor 0 if none given)."""
    chosen = motors or (0,)
    specs = [
        replace(spec, accel=Fraction(accel), **changes) if m in chosen else spec  # type: ignore[arg-type]
        for m, spec in enumerate(DEFAULT_ARM.motors)
    ]
    return ArmSpec(tuple(specs))


def ceil_sqrt(y: int) -> int:
    root = math.isqrt(y)
    return root if root * root == y else root + 1


def up_ns(k: int, accel: int = A) -> int:
    """From rest at 0, step k (section 8's formula)."""
    return math.isqrt(2 * k * 10**18 // accel)


def down_ns(rest_ns: int, left: int, accel: int = A) -> int:
    """Slowing at A to rest at ``rest_ns``: the step ``left`` half-steps before the rest."""
    return rest_ns - ceil_sqrt(2 * left * 10**18 // accel)


def trapezoid_ns(k: int) -> int:
    """``0,R,H,2000,1`` at 0 with A = 2000: step k (up 250, cruise, down 250)."""
    if k <= 250:
        return up_ns(k)
    if k <= 1750:
        return S // 2 + (k - 250) * MS
    return down_ns(5 * S // 2, 2000 - k)


class Drive:
    """The session with a robot's plan, woken when it asks; its plan kept."""

    def __init__(self, arm: ArmSpec, lead_ns: int = 0) -> None:
        self.session = Session(arm, 0, lead_ns=lead_ns, robot=True)
        self.lead_ns = lead_ns
        self.now = 0
        self.runs: dict[int, Run] = {}
        self.kept: dict[int, int | None] = {}
        self.order: list[PlanChange] = []
        self.resets: list[int] = []  # C!! instants (engine time)

    def _take(self) -> None:
        for change in self.session.take_changes():
            self.order.append(change)
            if isinstance(change, RunStarted):
                self.runs[change.run.run_id] = change.run
                self.kept[change.run.run_id] = change.run.count
            elif isinstance(change, RunCut):
                known = self.kept[change.run_id]
                self.kept[change.run_id] = (
                    change.count if known is None else min(known, change.count)
                )
            elif isinstance(change, Halt):  # every motor stops at once
                at = self.now + self.lead_ns
                for run_id, run in self.runs.items():
                    made = run.steps_until(at)
                    known = self.kept[run_id]
                    self.kept[run_id] = made if known is None else min(known, made)

    def run_to(self, t_ns: int) -> None:
        while True:
            wake = self.session.next_timer_ns()
            if wake is None or wake > t_ns:
                break
            self.now = max(self.now, wake)
            self.session.handle_timer(self.now)
            self._take()
        self.now = t_ns

    def line(self, text: str, t_ns: int) -> str:
        self.run_to(t_ns)
        if text == "C!!":
            self.resets.append(t_ns + self.lead_ns)
        reply = format_reply(self.session.answer(text, t_ns))
        self._take()
        return reply

    def counters(self, t_ns: int) -> tuple[int, ...]:
        text = self.line("I!!", t_ns)
        assert text.startswith("OK ")
        return tuple(int(field.split(":")[1]) for field in text[3:].split())

    def counter(self, t_ns: int, motor: int = 0) -> int:
        return self.counters(t_ns)[motor]

    def made(self, motor: int, t_ns: int) -> int:
        """The net steps the plan's runs make by ``t_ns``, cuts applied."""
        total = 0
        for run_id, run in self.runs.items():
            if run.motor == motor:
                due = run.steps_until(t_ns)
                kept = self.kept[run_id]
                total += run.direction * (due if kept is None else min(due, kept))
        return total

    def plan_counter(self, motor: int, t_ns: int) -> int:
        """What ``I!!`` must say: the steps made, less those due by the last ``C!!``."""
        reset = self.resets[-1] if self.resets else None
        return self.made(motor, t_ns) - (0 if reset is None else self.made(motor, reset))

    def started(self, motor: int = 0) -> list[Run]:
        return [c.run for c in self.order if isinstance(c, RunStarted) and c.run.motor == motor]

    def cuts(self, motor: int = 0) -> list[RunCut]:
        return [c for c in self.order if isinstance(c, RunCut) and c.motor == motor]


# -- the Done-when ------------------------------------------------------------


def test_a_ramped_move_speeds_up_cruises_and_rests_on_its_end() -> None:
    drive = Drive(ramped_arm())
    assert drive.line("C!W!0,R,H,2000,1", 0) == "OK"
    (run,) = drive.started()
    assert (run.direction, run.count, run.interval_ns) == (1, 2000, MS)
    assert run.motion is not None
    # 1,000 half-steps a second after 0.5 s and 250 half-steps.
    assert run.motion.speed_at(S // 2) == RATE
    assert run.motion.position_at(S // 2) == 250
    for k in (*range(1, 300), *range(1700, 2001), 1000, 1234):
        assert run.step_ns(k) == trapezoid_ns(k), k
    assert run.step_ns(2000) == 5 * S // 2  # the last step, at rest, at 2.5 s
    # I!! at any instant: the steps of that exact motion due by then.
    instants = [0, 1, up_ns(1) - 1, up_ns(1), up_ns(250), S // 2 + 1, S, 2 * S]
    instants += [trapezoid_ns(k) + d for k in (2, 250, 251, 1750, 1751, 1999) for d in (-1, 0)]
    for t in sorted(instants):
        expected = sum(1 for k in range(1, 2001) if trapezoid_ns(k) <= t)
        assert drive.counter(t) == expected == drive.plan_counter(0, t), t
    # It rests on 2,000 at 2.5 s: the instruction, and its set, end then.
    assert drive.line("A!W!1,R,H,1,1", 2 * S) == "OK"
    assert drive.counters(5 * S // 2 + MS - 1)[:2] == (1999 + 1, 0)
    assert drive.counters(5 * S // 2 + MS)[:2] == (2000, 1)
    assert drive.session.engine.current_set() is None


def test_stop_all_at_one_second_rests_on_1000_at_one_and_a_half() -> None:
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,H,2000,1", 0)
    assert drive.counter(S) == 750
    assert drive.line("C!W!A,N,H,0,1", S) == "OK"
    (move, slow) = drive.started()
    (cut,) = drive.cuts()
    assert (cut.run_id, cut.count, cut.at_ns) == (move.run_id, 750, S)
    # The slow-down, at A from 1,000 half-steps a second: 250 more, the last at 1.5 s.
    assert (slow.direction, slow.count) == (1, 250)
    assert slow.motion is not None and slow.motion.v0 == RATE
    for k in range(1, 251):
        assert slow.step_ns(k) == down_ns(3 * S // 2, 250 - k), k
    assert drive.counter(3 * S // 2 - 1) == 999
    assert drive.counter(3 * S // 2) == 1000
    assert drive.counter(10 * S) == 1000 == drive.plan_counter(0, 10 * S)


def test_the_stop_all_set_is_over_at_once_while_the_motor_slows() -> None:
    """The old instruction and its set are over when the chain says: the next
    set starts at once, the ramp does not delay it."""
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,U,0,1", 0)
    drive.line("C!W!A,N,H,0,1", S)
    assert drive.line("A!W!1,R,H,3,1", S) == "OK"
    # 3 ms slowing from 1,000 a second: 750 + 3 - 2000 * 0.003**2 / 2 = 752.991
    assert drive.counters(S + 3 * MS)[:2] == (752, 3)
    assert drive.session.engine.current_set() is None
    assert drive.counter(2 * S) == 1000


# -- cancel, merge and STOP ALL in each phase --------------------------------------------


def _state(t_ns: int) -> tuple[Fraction, Fraction]:
    """Position (half-steps) and speed (per s) of ``0,R,H,2000,1`` at ``t_ns``."""
    t = Fraction(t_ns, S)
    if t <= Fraction(1, 2):
        return A * t * t / 2, A * t
    if t <= 2:
        return 250 + 1000 * (t - Fraction(1, 2)), Fraction(1000)
    left = Fraction(5, 2) - t
    return 2000 - A * left * left / 2, A * left


@pytest.mark.parametrize("t_ns", [S // 4, S // 3, S, 7 * S // 4, 9 * S // 4, 2 * S + 123_457])
@pytest.mark.parametrize(
    "line", ["C!W!0,N,S,0,1", "C!W!A,N,H,0,1", "M!W!0,N,U,0,1", "C!W!1,R,U,0,1"]
)
def test_stopped_in_any_phase_it_rests_on_the_first_half_step_past_its_stopping_point(
    t_ns: int, line: str
) -> None:
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,H,2000,1", 0)
    drive.line(line, t_ns)
    x, v = _state(t_ns)
    rest = math.ceil(x + v * v / (2 * A))
    assert drive.counter(10 * S) == rest == drive.plan_counter(0, 10 * S)
    runs = drive.started()
    if rest > math.floor(x):  # a slow-down run, from the speed it had
        assert runs[-1].motion is not None
        assert runs[-1].motion.v0 * S == v


def test_a_stop_in_the_slow_down_keeps_the_same_steps() -> None:
    """From the slow-down (already at A), slowing to rest at A is that same motion."""
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,H,2000,1", 0)
    drive.line("C!W!A,N,H,0,1", 9 * S // 4)
    slow = drive.started()[-1]
    assert slow.count == 2000 - 1937
    for k in range(1, 64):
        assert slow.step_ns(k) == trapezoid_ns(1937 + k)


@pytest.mark.parametrize("t_ns", [S // 4, S, 9 * S // 4])
def test_merge_the_same_way_slower_changes_speed_at_a_without_stopping(t_ns: int) -> None:
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,H,2000,1", 0)
    drive.line("M!W!0,R,U,0,2", t_ns)  # 500 half-steps a second
    x, v = _state(t_ns)
    new = drive.started()[-1]
    assert new.motion is not None and new.motion.v0 * S == v and new.direction == 1
    # Its fastest interval: the new rate's, or the speed it starts from if faster.
    assert new.interval_ns == (2 * MS if v <= 500 else math.floor(S / v))
    # Then, once at 500 a second, one step every 2 ms for good.
    change = abs(v - 500) / A
    at = x + (v + 500) * change / 2
    later = t_ns + int(change * S) + 10 * S
    position = at + 500 * (Fraction(later, S) - Fraction(t_ns, S) - change)
    assert drive.counter(later) == math.floor(position) == drive.plan_counter(0, later)
    steps = [new.step_ns(k) for k in range(new.steps_until(later) - 3, new.steps_until(later))]
    assert [b - a for a, b in itertools.pairwise(steps)] == [2 * MS, 2 * MS]


def test_merge_the_same_way_faster_speeds_up_from_the_speed_it_has() -> None:
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,U,0,2", 0)  # to 500 a second in 0.25 s (62.5 half-steps)
    drive.line("M!W!0,R,U,0,1", S)  # at 437.5, on to 1,000 a second: 0.25 s, 187.5 half-steps
    new = drive.started()[-1]
    assert new.motion is not None and new.motion.v0 * S == 500
    assert drive.counter(S + S // 4) == 625
    assert drive.counter(3 * S) == 625 + 1750


def test_a_move_the_other_way_slows_to_rest_first_then_goes_from_there() -> None:
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,H,2000,1", 0)
    drive.line("M!W!0,L,H,100,1", S)
    slow, back = drive.started()[1:]
    assert (slow.direction, slow.count, back.direction, back.count) == (1, 250, -1, 100)
    assert slow.motion is not None and slow.motion.v0 == RATE
    assert back.motion is not None and back.motion.t0 == 3 * S // 2 and back.motion.v0 == 0
    assert back.step_ns(1) == 3 * S // 2 + up_ns(1)
    assert drive.counter(3 * S // 2) == 1000
    end = back.step_ns(100)
    assert drive.counter(end - 1) == 901
    assert drive.counter(end) == 900
    assert drive.session.engine.current_set() is None  # its end is its motion's


def test_a_move_its_way_too_fast_to_stop_within_it_overshoots_and_comes_back() -> None:
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,U,0,1", 0)
    drive.line("M!W!0,R,H,100,1", S)  # at 750, 1,000 a second: needs 250 to stop
    over, back = drive.started()[1:]
    assert (over.direction, over.count, back.direction, back.count) == (1, 250, -1, 150)
    assert drive.counter(3 * S // 2) == 1000  # the far point: past the end, then back
    assert drive.counter(10 * S) == 850
    assert drive.session.engine.current_set() is None


def test_u_then_the_other_way() -> None:
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,U,0,1", 0)
    drive.line("C!W!0,L,U,0,1", S)
    assert drive.counter(3 * S // 2) == 1000
    assert drive.counter(2 * S) == 1000 - 250
    assert drive.counter(3 * S) == 1000 - 250 - 1000


# -- I, S, sets, carry ---------------------------------------------------------------------


def test_i_goes_back_like_an_h_move_and_rests_on_zero() -> None:
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,H,1000,1", 0)  # a trapezoid: rests on 1,000 at 1.5 s
    assert drive.counter(3 * S // 2) == 1000
    drive.line("C!W!0,I,U,0,1", 2 * S)
    back = drive.started()[-1]
    assert (back.direction, back.count) == (-1, 1000)
    assert back.step_ns(1) == 2 * S + up_ns(1)
    assert back.step_ns(1000) == 2 * S + 3 * S // 2
    assert drive.counter(2 * S + 3 * S // 2 - 1) == 1
    assert drive.counter(2 * S + 3 * S // 2) == 0
    assert drive.session.engine.current_set() is None


def test_i_while_moving_away_from_zero_slows_first_and_counts_the_slow_down() -> None:
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,U,0,1", 0)
    drive.line("M!W!0,I,U,0,1", S)  # at 750, going up: rests on 1,000 at 1.5 s, then 1,000 back
    assert drive.counter(3 * S // 2) == 1000
    assert drive.counter(3 * S - 1) == 1
    assert drive.counter(3 * S) == 0
    assert drive.session.engine.current_set() is None


def test_i_toward_zero_too_fast_overshoots_and_lands_on_zero() -> None:
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,H,300,1", 0)
    drive.run_to(2 * S)
    drive.line("C!W!0,L,U,0,1", 2 * S)  # 250 half-steps later, 1,000 a second toward 0
    drive.line("M!W!0,I,U,0,1", 2 * S + S // 2)  # at 50: stopping takes 250
    over = drive.started()[-2]
    assert (over.direction, over.count) == (-1, 250)
    assert over.motion is not None and over.motion.end_ns is not None
    assert drive.counter(over.motion.end_ns) == -200
    assert drive.counter(10 * S) == 0
    assert drive.session.engine.current_set() is None


def test_a_counter_reset_ends_i_and_the_motor_slows_to_rest() -> None:
    drive = Drive(ramped_arm())
    drive.line("C!W!0,L,U,0,1", 0)
    drive.line("M!W!0,I,U,0,1", S)  # from -750, going down: slows to -1000, back up
    assert drive.counter(2 * S) == -1000 + 250
    drive.line("C!!", 2 * S)  # at 1,000 a second toward 0: the I ends, it slows to rest
    assert drive.session.engine.current_set() is None
    assert drive.counter(10 * S) == 250 == drive.plan_counter(0, 10 * S)


def test_s_makes_the_half_steps_of_the_fastest_motion_at_rest_by_its_end() -> None:
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,S,1,1", 0)  # up 0.5 s, down 0.5 s: 500 half-steps, at rest at 1 s
    (run,) = drive.started()
    assert run.count == 500 and run.step_ns(500) == S
    drive.line("A!W!1,R,H,1,1", 0)
    assert drive.counters(S + MS)[:2] == (500, 1)  # the S ended at 1 s, its set then
    drive.line("C!W!0,R,S,0.3,1", 2 * S)  # a triangle: 2000 * 0.3**2 / 4 = 45 half-steps
    assert drive.started()[-1].count == 45
    assert drive.counter(2 * S + 3 * S // 10) == 545
    drive.line("C!W!0,R,S,0.01,1", 3 * S)  # too short for a half-step: none, ends at 10 ms
    assert drive.counter(4 * S) == 545
    assert drive.session.engine.set_over_ns() is None


def test_s_is_over_at_its_end_even_while_the_motor_still_slows() -> None:
    drive = Drive(ramped_arm())
    drive.line("C!W!0,L,U,0,1", 0)
    drive.line("C!W!0,R,S,0.1,1", S)  # slowing from -750 takes 0.5 s: no step right
    drive.line("A!W!1,R,H,1,1", S)
    assert drive.counters(S + S // 10 + MS)[:2][1] == 1  # the S set was over at 1.1 s
    assert drive.counter(10 * S) == -1000


def test_a_nowait_set_over_leaves_its_ramped_motor_slowing_and_starts_the_next() -> None:
    drive = Drive(ramped_arm())
    drive.line("C!N!0,R,H,2000,1|1,R,S,0.5,1", 0)
    drive.line("A!W!2,R,H,1,1", 0)
    # 2 ms slowing from 1,000 a second past 250: 251.996; motor 2 stepped at 0.501 s.
    assert drive.counters(S // 2 + 2 * MS) == (251, 500, 1, 0, 0, 0)
    assert drive.counter(S) == 500
    assert drive.counter(10 * S) == 500


def test_a_wait_set_waits_for_the_ramped_end() -> None:
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,H,2000,1|1,R,H,5,1", 0)
    drive.line("A!W!2,R,H,1,1", 0)
    assert drive.counters(5 * S // 2) == (2000, 5, 0, 0, 0, 0)
    assert drive.counters(5 * S // 2 + MS) == (2000, 5, 1, 0, 0, 0)


def test_the_carry_keeps_its_meaning() -> None:
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,H,0.5,1", 0)  # rounds to 0, carries 0.5
    assert drive.counter(S) == 0
    drive.line("C!W!0,R,H,0.5,1", S)  # 1.0: one half-step
    assert drive.counter(3 * S) == 1
    assert drive.session.engine.carry(Motor.BASE) == 0
    drive.line("C!W!0,R,H,1.5,1", 3 * S)  # 2 half-steps, carry -0.5 once it completes
    drive.line("C!W!0,N,S,0,1", 3 * S + MS)  # cancelled before its end: the carry stays
    assert drive.session.engine.carry(Motor.BASE) == 0
    assert drive.counter(5 * S) == 2  # it slowed to rest on its next half-step


def test_n_with_h_lasts_its_time_while_a_moving_motor_slows_to_rest() -> None:
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,U,0,1", 0)
    drive.line("C!W!0,N,H,5,1", S)  # 5 ms, no step of its own
    drive.line("A!W!1,R,H,1,1", S)
    assert drive.counters(S + 6 * MS)[1] == 1
    assert drive.counter(2 * S) == 1000


def test_a_motor_slowing_to_rest_is_moving_and_cannot_be_homed_until_at_rest() -> None:
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,U,0,1", 0)
    drive.line("C!W!A,N,H,0,1", S)
    assert "0.moving=true" in drive.line("STATUS", S + S // 4)
    assert (
        drive.line("HOME HERE 0", S + S // 4) == "ERR motor 0 is moving; stop it before HOME HERE"
    )
    assert "0.moving=false" in drive.line("STATUS", 3 * S // 2)
    assert drive.line("HOME HERE 0", 3 * S // 2) == "OK"


# -- stops at once -----------------------------------------------------------------------


def test_reinit_stops_a_ramped_motor_at_once() -> None:
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,H,2000,1", 0)
    drive.line("R!!", S)
    assert drive.counter(S) == 750
    assert drive.counter(10 * S) == 750 == drive.plan_counter(0, 10 * S)
    halt = next(i for i, c in enumerate(drive.order) if isinstance(c, Halt))
    assert not any(isinstance(c, RunStarted) for c in drive.order[halt:])


@pytest.mark.parametrize("how", ["halt", "fault"])
def test_a_halt_or_a_fault_stops_a_ramped_motor_at_once(how: str) -> None:
    drive = Drive(ramped_arm(A, 0, 1))
    drive.line("C!W!0,R,U,0,1|1,L,H,2000,1", 0)
    drive.line("A!W!2,R,H,1,1", 0)
    drive.run_to(S)
    if how == "halt":
        drive.session.halt(S)
    else:
        drive.session.robot_fault("the board went away", S)
    drive._take()
    halt = next(i for i, c in enumerate(drive.order) if isinstance(c, Halt))
    assert not any(isinstance(c, RunStarted) for c in drive.order[halt:])
    assert drive.session.engine.counters()[:3] == (750, -750, 0)
    drive.run_to(10 * S)
    assert drive.session.engine.counters()[:3] == (750, -750, 0)
    assert drive.session.engine.plan() == (None,) * 6


# -- the creep case (ramp-fast changes ramp.slow_to_rest) ------------------------------------


def test_a_motor_cut_just_after_its_start_still_rests_on_a_whole_half_step() -> None:
    """CREEP: cut 10 us after a start the motor moves at 0.02 half-steps a
    second. decisions.md 8 read literally slows it over its next half-step,
    about 100 s; ramp-fast's ``slow_to_rest`` makes that half-step a short
    move at A instead. Only what holds either way is asserted here: it makes
    exactly that one half-step and rests on it; the lead may add the timing."""
    drive = Drive(ramped_arm())
    drive.line("C!W!0,R,U,0,1", 0)
    drive.line("C!W!A,N,H,0,1", 10_000)
    assert drive.counter(10_000) == 0
    assert drive.counter(1000 * S) == 1 == drive.plan_counter(0, 1000 * S)
    assert drive.session.engine.plan() == (None,) * 6


# -- soft limits ---------------------------------------------------------------------------


def test_u_toward_a_limit_rests_on_it() -> None:
    drive = Drive(ramped_arm(A, 0, min=0, max=700, limits_always=True))
    drive.line("C!W!0,R,U,0,1", 0)
    assert drive.counter(10 * S) == 700
    assert drive.session.engine.current_set() is None  # it ended there, as its own end
    stops = drive.session.take_limit_stops()
    assert [(s.motor, s.position, s.bound) for s in stops] == [(Motor.BASE, 700, "max")]
    drive.line("C!W!0,L,S,20,1", 10 * S)  # would go 19,500 half-steps: rests on the min
    assert drive.counter(40 * S) == 0


def test_h_past_a_limit_is_refused_and_within_it_is_taken() -> None:
    drive = Drive(ramped_arm(A, 0, max=700, limits_always=True))
    assert drive.line("C!W!0,R,H,701,1", 0).startswith("ERR soft limit")
    assert drive.line("C!W!0,R,H,700,1", 0) == "OK"
    assert drive.counter(10 * S) == 700


# -- properties ------------------------------------------------------------------------------

_VALUES = st.sampled_from(["0", "1", "2.5", "7", "40", "0.5", "0.003", "0.02", "0.3"])


@st.composite
def _instruction(draw: st.DrawFn, motors: str) -> str:
    motor = draw(st.sampled_from(motors))
    rotation = draw(st.sampled_from("LRNI"))
    unit = "U" if rotation == "I" else draw(st.sampled_from("HDSU" if motor != "A" else "HSU"))
    value = "0" if unit == "U" else draw(_VALUES)
    return f"{motor},{rotation},{unit},{value},{draw(st.sampled_from(['1', '2', '1.5']))}"


@st.composite
def _line(draw: st.DrawFn, motors: str = "0123A") -> str:
    kind = draw(st.integers(0, 12))
    if kind == 0:
        return draw(st.sampled_from(["I!!", "C!!", "R!!", "C!W!A,N,H,0,1"]))
    body = "|".join(draw(st.lists(_instruction(motors), min_size=1, max_size=3)))
    return f"{draw(st.sampled_from('CAM'))}!{draw(st.sampled_from('WND'))}!{body}"


_GAPS = st.sampled_from([0, 0, 3 * MS, 20 * MS, 60 * MS, 200 * MS, 700 * MS])


def _play(arm: ArmSpec, script: list[tuple[int, str]]) -> tuple[Drive, list[str], int]:
    drive = Drive(arm)
    replies = []
    now = 0
    for gap, text in script:
        now += gap
        replies.append(drive.line(text, now))
    return drive, replies, now


@settings(max_examples=150, deadline=None)
@given(
    st.lists(st.tuples(_GAPS, _line()), max_size=14),
    st.sampled_from([2000, 20_000, 10**6]),
    st.lists(st.booleans(), min_size=4, max_size=4),
)
def test_counters_are_the_steps_the_plan_makes(
    script: list[tuple[int, str]], accel: int, ramped: list[bool]
) -> None:
    motors = [m for m in range(4) if ramped[m]]
    arm = ramped_arm(accel, *motors) if motors else DEFAULT_ARM
    drive, _, now = _play(arm, script)
    for t in (now, now + 300 * MS, now + 30 * S):
        counters = drive.counters(t)
        assert counters == tuple(drive.plan_counter(m, t) for m in range(6)), t
    # Each motor's runs follow each other: one never starts before the one
    # before it has made its last kept step, and a run that takes over a
    # moving motor starts from the speed it had (never stopped dead by the chain).
    halts = [i for i, c in enumerate(drive.order) if isinstance(c, Halt)]
    for motor in range(6):
        runs = drive.started(motor)
        for run in runs:  # never faster than its interval says (the step-rate limit's rate)
            for phase in run.motion.phases if run.motion is not None else ():
                assert phase.v_start * run.interval_ns <= 1
                assert phase.v_end is None or phase.v_end * run.interval_ns <= 1
        for before, after in itertools.pairwise(runs):
            kept = drive.kept[before.run_id]
            if kept:
                assert before.step_ns(kept) <= after.step_ns(1)
            if before.motion is None or after.motion is None or kept == 0:
                continue
            if any(
                drive.order.index(RunStarted(before)) < h < drive.order.index(RunStarted(after))
                for h in halts
            ):
                continue
            t0 = after.motion.t0
            if t0 == before.motion.t0 or before.motion.speed_at(t0) == 0:
                continue
            assert after.motion.v0 == before.motion.speed_at(t0)
            assert after.motion.direction == before.motion.direction


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(_GAPS, _line("0123")), max_size=12))
def test_ramps_on_a_motor_that_never_moves_change_nothing(script: list[tuple[int, str]]) -> None:
    """Without ramps on the motors that move, every reply and every plan
    change is the same as with no ``accel`` anywhere (the plier, ramped here,
    is never given an instruction)."""
    plain, plain_replies, _ = _play(DEFAULT_ARM, script)
    ramped, ramped_replies, _ = _play(ramped_arm(A, 5), script)
    assert ramped_replies == plain_replies
    assert ramped.order == plain.order


@pytest.mark.parametrize(
    "line",
    [
        "M!W!0,N,U,0,1|2,R,U,0,1",  # the base given N: it slows to rest from 1,000 a second
        "M!W!0,L,U,0,4|2,R,U,0,1",  # the other way: it slows to rest first, from 1,000
        "M!W!0,R,U,0,4|2,R,U,0,1",  # its way, slower: it changes speed at A, from 1,000
    ],
)
def test_the_rate_limit_counts_a_merged_ramped_motor_at_the_speed_it_has(line: str) -> None:
    # docs/protocol.md 10.5: a ramp never steps faster than the rate it is
    # counted at. A ramped motor a merge takes over goes on from the speed it
    # has (decisions.md 8), so at first the base still makes 1,000 a second,
    # and with the shoulder and the elbow that is 3,000, over the 2,500.
    session = Session(ramped_arm(), max_step_rate=2_500)
    assert session.answer("C!W!0,R,U,0,1|1,R,U,0,1", 0) == OK
    refused = session.answer(line, S)
    assert isinstance(refused, Error) and refused.message.startswith(
        "too fast: this would make 3,000 half-steps"
    )
    # Alone with the shoulder, the base slowing from 1,000 fits.
    assert session.answer(line.split("|", maxsplit=1)[0], S) == OK


def test_the_rate_limit_counts_a_ramped_motor_slowing_after_its_instruction() -> None:
    # docs/protocol.md 10.5: for a merge, a motor still slowing to rest after
    # its instruction counts at the rate it slows from.
    session = Session(ramped_arm(), max_step_rate=2_500)
    assert session.answer("C!W!0,R,U,0,1|1,R,U,0,1", 0) == OK
    assert session.answer("M!W!0,N,U,0,1", S) == OK  # slows to rest until 1.5 s
    refused = session.answer("M!W!2,R,U,0,1", S + 1)
    assert isinstance(refused, Error) and refused.message.startswith("too fast: ")
    assert session.answer("M!W!2,R,U,0,1", 3 * S // 2) == OK  # at rest now


@pytest.mark.parametrize(
    "line",
    [
        "C!W!1,R,U,0,1|2,R,U,0,1",  # a cancel: its set starts now, the base still slowing
        "A!W!1,R,U,0,1|2,R,U,0,1",  # queued onto an empty chain: it starts now too
        "M!W!1,R,U,0,1|2,R,U,0,1",  # merged into an empty chain: the same
        "C!W!0,L,U,0,4|1,R,U,0,1|2,R,U,0,1",  # the base the other way: it slows first
    ],
)
def test_the_rate_limit_counts_a_ramped_motor_still_slowing_when_a_set_starts(line: str) -> None:
    # docs/protocol.md 10.5: a set that starts at once, while a ramped motor
    # still slows to rest after a stop, runs with that motor's slow-down: at
    # first the base still makes 1,000 half-steps a second, and with the
    # shoulder and the elbow that is 3,000, over the 2,500.
    session = Session(ramped_arm(), max_step_rate=2_500)
    assert session.answer("C!W!0,R,U,0,1", 0) == OK
    assert session.answer("C!W!A,N,H,0,1", S) == OK  # the base slows to rest until 1.5 s
    refused = session.answer(line, S + 1)
    assert isinstance(refused, Error) and refused.message.startswith(
        "too fast: this would make 3,000 half-steps"
    )
    assert session.answer(line, 3 * S // 2) == OK  # at rest now: 2,000 fit


@pytest.mark.parametrize("stop", ["C!W!A,N,H,0,1", "M!W!A,N,H,0,1", "C!W!2,N,U,0,1"])
def test_a_stop_is_never_too_fast(stop: str) -> None:
    # A set that moves nothing only slows motors down: it is never refused,
    # even when the motors it slows make more than the limit together (a set
    # queued behind a nowait one is counted alone: here it starts at 1 s
    # beside the base still slowing from 1,000 a second).
    session = Session(ramped_arm(A, 0, 2, 3), max_step_rate=2_500)
    assert session.answer("C!N!0,R,U,0,1|1,R,H,1000,1", 0) == OK
    assert session.answer("A!W!2,R,U,0,1|3,R,U,0,1", 0) == OK
    assert session.answer(stop, 14 * S // 10) == OK
    assert session.answer("I!!", 3 * S) == session.answer("I!!", 4 * S)  # all at rest


@pytest.mark.parametrize("stop", ["C!W!0,N,H,0,1", "M!W!0,N,H,0,1", "C!W!1,R,H,1,1"])
def test_a_slow_down_after_a_stop_never_steps_faster_than_its_rate(stop: str) -> None:
    # decisions.md 8: the motion is made of phases at most A and of the
    # instruction's rate, never faster. Stopped 20 ms into a speed-up at
    # A = 10**6 toward 1.5 ms a half-step, the base is slower than one
    # half-step from rest at A reaches: it creeps to rest, and that creep
    # sped up to sqrt(2A), 1,414 half-steps a second, past its 667.
    session = Session(ramped_arm(10**6), lead_ns=0)
    session.line("C!W!0,L,U,0,1.5", 0)
    session.line(stop, 20 * MS)
    runs = [
        c.run
        for c in session.take_changes()
        if isinstance(c, RunStarted) and c.run.motor == Motor.BASE
    ]
    assert len(runs) == 2  # the speed-up, then the slow-down to rest
    for run in runs:
        assert run.interval_ns == 1_500_000
        assert run.motion is not None
        for phase in run.motion.phases:
            assert phase.v_start * run.interval_ns <= 1
            assert phase.v_end is None or phase.v_end * run.interval_ns <= 1
    slow = runs[1]
    assert slow.count is not None
    steps = [slow.step_ns(k) for k in range(1, slow.count + 1)]
    first = runs[0].step_ns(runs[0].steps_until(20 * MS))
    spacings = [b - a for a, b in itertools.pairwise([first, *steps])]
    assert min(spacings) >= 1_500_000


def test_stop_all_while_catching_up_still_brings_a_ramped_motor_to_rest() -> None:
    # decisions.md 8: STOP ALL brings every ramped motor to rest; only R!!,
    # a fault, a signal or a shutdown stop it dead. A STOP ALL that comes
    # while the engine works through a chain of sets that take no time drops
    # them where the engine stands; it halted every motor there, so the
    # base, slowing to rest on 1,000 from 1,000 a second, stopped dead at 750.
    session = Session(ramped_arm(), lead_ns=5 * MS, sets_per_turn=2)
    session.line("C!W!0,R,U,0,1", 0)
    session.line("C!W!1,R,H,1,1", S)  # the base slows to rest from 1,005 ms to 1,505 ms
    for _ in range(20):
        session.line("A!W!1,R,H,0,1", S)  # sets that take no time, after 1 ms
    session.handle_timer(S + 2 * MS)
    assert session.behind
    session.take_changes()
    assert session.line("C!W!A,N,H,0,1", S + 2 * MS).reply == OK  # type: ignore[union-attr]
    assert not session.behind
    changes = session.take_changes()
    assert not any(isinstance(c, Halt) for c in changes)
    assert not any(isinstance(c, RunCut) and c.motor == Motor.BASE for c in changes)
    session.handle_timer(2 * S)
    assert session.engine.counters() == (1000, 1, 0, 0, 0, 0)
    assert session.engine.motion(Motor.BASE) == ()  # at rest
