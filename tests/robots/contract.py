"""The contracts robot drivers pass (src/halfstep/robots/base.py).

``RobotContract`` is what every ``Robot`` (the plan interface) passes: a
driver's test module subclasses it as ``Test<Driver>Contract``, returns a
fresh, unopened robot on the given virtual clock from ``make_robot(clock)``,
and, where the steps can be seen (a per-step driver: the simulation, a fake
GPIO chip), returns them from ``steps_made(robot)``; the suite then checks
every step exactly, in virtual time. The suite calls the robot only in the
documented order: ``open`` once, then ``execute``, ``poll``, ``halt`` and
``reinit``, then ``close``; it advances the clock only forward and polls at
``next_wake_ns()`` as the step process does.

It plans as the engine does: every run starts, and every cut takes effect,
at least one lead (``robot.lead_ns``) after the call that hands it over, so
each driver is given what the engine would give it (a hardware-timed board
behind a serial link needs that time). A test is late on purpose only where
it says so: a cut at the present or in the past (a stall), or steps already
due (the bounded-poll test).

``StepDriverContract`` is the smaller contract of the per-step interface
(``StepDriver``) a ``StepTimer`` drives.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator, Sequence

import pytest

from halfstep.engine.plan import Halt, PlanChange, Run, RunCut, RunDone, RunStarted
from halfstep.protocol.model import MOTORS, Motor
from halfstep.robots import Robot, RobotError, StepDriver
from halfstep.robots.steps import STEPS_PER_POLL

MS = 1_000_000
US = 1_000

Made = tuple[Motor, int, int]  # motor, direction, when it was made (ns)


class VirtualClock:
    """Time a test owns: ``clock()`` is ``clock.now``."""

    def __init__(self, now: int = 0) -> None:
        self.now = now

    def __call__(self) -> int:
        return self.now


def make_run(
    run_id: int,
    motor: Motor = Motor.BASE,
    direction: int = 1,
    *,
    first_ns: int = MS,
    interval_ns: int = MS,
    count: int | None = 5,
) -> Run:
    return Run(run_id, motor, direction, first_ns, interval_ns, count)


def due(run: Run, count: int | None = None) -> list[Made]:
    """The first ``count`` steps of ``run`` (all of them by default), at their due times."""
    n = run.count if count is None else count
    assert n is not None
    return [(run.motor, run.direction, run.step_ns(k)) for k in range(1, n + 1)]


def in_time_order(steps: Sequence[Made]) -> list[Made]:
    return sorted(steps, key=lambda s: (s[2], s[0]))


class RobotContract:
    """Subclass as ``Test...``; implement ``make_robot`` (and ``steps_made`` if you can)."""

    # Steps one ``poll`` makes at most (the step process reads its pipe between polls).
    steps_per_poll = STEPS_PER_POLL
    # Whether the runs a stop ends come back from the ``execute`` that asked
    # for it (True), or from a later poll (False: a klipper MCU says where a
    # trsync stop left a motor a round trip later).
    stops_reported_at_once = True

    def make_robot(self, clock: VirtualClock) -> Robot:
        """A fresh robot on ``clock``, built but not opened."""
        raise NotImplementedError

    def steps_made(self, robot: Robot) -> list[Made] | None:
        """Every step the motors made so far, in order; ``None`` if it cannot be seen."""
        return None

    # -- fixtures and helpers ------------------------------------------------

    @pytest.fixture
    def clock(self) -> VirtualClock:
        return VirtualClock()

    @pytest.fixture
    def robot(self, clock: VirtualClock) -> Iterator[Robot]:
        """A fresh robot; closed at the end whatever the test did."""
        robot = self.make_robot(clock)
        try:
            yield robot
        finally:
            robot.close()

    @pytest.fixture
    def opened(self, robot: Robot) -> Robot:
        robot.open()
        return robot

    def execute(
        self, robot: Robot, clock: VirtualClock, changes: Sequence[PlanChange], at_ns: int
    ) -> list[RunDone]:
        assert at_ns >= clock.now, "the test moves time forward only"
        clock.now = at_ns
        return robot.execute(changes, at_ns)

    def poll(self, robot: Robot, clock: VirtualClock, at_ns: int) -> list[RunDone]:
        assert at_ns >= clock.now, "the test moves time forward only"
        clock.now = at_ns
        return robot.poll(at_ns)

    def drive(self, robot: Robot, clock: VirtualClock, end_ns: int) -> list[RunDone]:
        """Poll at every wake-up up to ``end_ns``, then at ``end_ns``; the runs that ended."""
        done: list[RunDone] = []
        for _ in range(100_000):
            wake = robot.next_wake_ns()
            if wake is None or wake > end_ns:
                break
            done += self.poll(robot, clock, max(wake, clock.now))
        else:
            pytest.fail("next_wake_ns keeps asking for polls: no progress")
        done += self.poll(robot, clock, max(end_ns, clock.now))
        return done

    def stop_every_run(
        self, robot: Robot, clock: VirtualClock, changes: Sequence[PlanChange], at_ns: int
    ) -> list[RunDone]:
        """What a batch that ends every run reports (by the polls of the next
        100 ms too, where stops are not reported at once); then nothing is due."""
        done = self.execute(robot, clock, changes, at_ns)
        if self.stops_reported_at_once:
            assert robot.next_wake_ns() is None
            assert self.drive(robot, clock, 100 * MS) == []
        else:
            done += self.drive(robot, clock, 100 * MS)
        assert robot.next_wake_ns() is None
        return done

    def check_made(self, robot: Robot, expected: Sequence[Made], *, on_time: bool = True) -> None:
        """Where the steps can be seen: exactly ``expected``, in time order, none early.

        ``on_time``: each step was made at its due time (the test polled at every
        wake-up); otherwise at or after it.
        """
        made = self.steps_made(robot)
        if made is None:
            return
        times = [t for _, _, t in made]
        assert times == sorted(times), "steps made out of time order"
        if on_time:
            assert in_time_order(made) == in_time_order(expected)
            return
        for motor in MOTORS:
            mine = [(d, t) for m, d, t in made if m is motor]
            wanted = [(d, t) for m, d, t in in_time_order(expected) if m is motor]
            assert [d for d, _ in mine] == [d for d, _ in wanted], f"motor {motor.value}"
            assert all(t >= w for (_, t), (_, w) in zip(mine, wanted, strict=True)), "made early"

    def made_count(self, robot: Robot) -> int | None:
        made = self.steps_made(robot)
        return None if made is None else len(made)

    @staticmethod
    def ends(done: Sequence[RunDone]) -> dict[int, int]:
        """run_id -> steps, checking that no run ended twice."""
        twice = [run_id for run_id, n in Counter(d.run_id for d in done).items() if n > 1]
        assert not twice, f"runs ended more than once: {twice}"
        return {d.run_id: d.steps for d in done}

    def _reinit(self, robot: Robot) -> bool:
        """``reinit`` either works or raises ``RobotError`` with a message."""
        try:
            robot.reinit()
        except RobotError as error:
            assert str(error).strip(), "a RobotError says why"
            return False
        return True

    # -- the interface -------------------------------------------------------

    def test_is_a_robot(self, robot: Robot) -> None:
        assert isinstance(robot, Robot)

    def test_name_is_short_text(self, robot: Robot) -> None:
        assert isinstance(robot.name, str)
        assert 0 < len(robot.name) <= 20
        assert robot.name == robot.name.strip()

    def test_lead_and_step_rate_are_positive_ints(self, robot: Robot) -> None:
        for value in (robot.lead_ns, robot.max_step_rate):
            assert type(value) is int
            assert value > 0

    def test_reinit_timeout_is_a_whole_number_of_ns(self, robot: Robot) -> None:
        assert type(robot.reinit_timeout_ns) is int
        assert 0 <= robot.reinit_timeout_ns <= 3600 * 10**9

    def test_fds_are_ints(self, opened: Robot) -> None:
        assert all(type(fd) is int and fd >= 0 for fd in opened.fds())

    # -- the documented order ------------------------------------------------

    def test_whole_life_in_documented_order(self, robot: Robot, clock: VirtualClock) -> None:
        robot.open()
        lead = robot.lead_ns
        first = make_run(1, Motor.SHOULDER, -1, first_ns=lead + MS, count=None)
        assert self.execute(robot, clock, [RunStarted(first)], 0) == []
        assert self.drive(robot, clock, lead + 3 * MS) == []
        assert self.ends(robot.halt()) == {1: 3}
        if self._reinit(robot):  # after a failed one the step process only stops and closes
            now = lead + 4 * MS
            second = make_run(2, Motor.SHOULDER, 1, first_ns=now + lead + MS, count=2)
            done = self.execute(robot, clock, [RunStarted(second)], now)
            done += self.drive(robot, clock, now + lead + 10 * MS)
            assert self.ends(done) == {2: 2}
            self.check_made(robot, due(first, 3) + due(second))
        robot.halt()
        robot.close()

    def test_idle_robot_has_nothing_to_do(self, opened: Robot, clock: VirtualClock) -> None:
        assert opened.next_wake_ns() is None
        assert self.poll(opened, clock, 10 * MS) == []
        assert self.execute(opened, clock, [], 11 * MS) == []
        assert opened.next_wake_ns() is None
        self.check_made(opened, [])

    def test_close_twice_is_safe(self, robot: Robot, clock: VirtualClock) -> None:
        robot.open()
        lead = robot.lead_ns
        self.execute(robot, clock, [RunStarted(make_run(1, first_ns=lead + MS))], 0)
        self.poll(robot, clock, lead + 2 * MS)
        robot.close()
        robot.close()

    def test_close_without_moving(self, robot: Robot) -> None:
        robot.open()
        robot.close()
        robot.close()

    def test_close_after_halt(self, robot: Robot, clock: VirtualClock) -> None:
        robot.open()
        lead = robot.lead_ns
        self.execute(
            robot, clock, [RunStarted(make_run(1, Motor.WRIST, -1, first_ns=lead + MS))], 0
        )
        self.poll(robot, clock, lead + MS)
        robot.halt()
        robot.close()

    # -- runs ------------------------------------------------------------------

    def test_runs_are_made_and_each_ends_once_with_its_count(
        self, opened: Robot, clock: VirtualClock
    ) -> None:
        lead = opened.lead_ns
        runs = [
            make_run(1, Motor.BASE, 1, first_ns=lead + MS, count=4),
            make_run(
                2, Motor.SHOULDER, -1, first_ns=lead + 1500 * US, interval_ns=1500 * US, count=3
            ),
            make_run(3, Motor.ELBOW, 1, first_ns=lead + 7 * MS + 3, interval_ns=2 * MS, count=2),
            make_run(4, Motor.WRIST, -1, first_ns=lead + MS, count=1),
            make_run(5, Motor.HAND, 1, first_ns=lead + MS, interval_ns=250 * US, count=9),
            make_run(6, Motor.PLIER, -1, first_ns=lead + 3 * MS, interval_ns=3 * MS, count=3),
        ]
        done = self.execute(opened, clock, [RunStarted(r) for r in runs], 0)
        done += self.drive(opened, clock, lead + 100 * MS)
        assert self.ends(done) == {r.run_id: r.count for r in runs}
        for item in done:
            run = runs[item.run_id - 1]
            assert (item.motor, item.direction) == (run.motor, run.direction)
        self.check_made(opened, [s for r in runs for s in due(r)])
        assert opened.next_wake_ns() is None

    def test_each_step_is_made_at_its_due_time(self, opened: Robot, clock: VirtualClock) -> None:
        lead = opened.lead_ns
        run = make_run(1, Motor.ELBOW, -1, first_ns=lead + 5 * MS, interval_ns=2 * MS, count=3)
        self.execute(opened, clock, [RunStarted(run)], 0)
        wake = opened.next_wake_ns()
        assert wake is not None
        assert wake <= lead + 5 * MS
        assert self.poll(opened, clock, lead + 5 * MS - 1) == []
        self.check_made(opened, [])
        assert self.poll(opened, clock, lead + 5 * MS) == []  # the run is not over yet
        self.check_made(opened, due(run, 1))
        assert self.poll(opened, clock, lead + 7 * MS) == []
        self.check_made(opened, due(run, 2))
        assert self.ends(self.drive(opened, clock, lead + 9 * MS)) == {1: 3}
        self.check_made(opened, due(run))

    def test_a_run_does_not_end_before_its_last_step(
        self, opened: Robot, clock: VirtualClock
    ) -> None:
        lead = opened.lead_ns
        run = make_run(1, first_ns=lead + MS, count=3)
        self.execute(opened, clock, [RunStarted(run)], 0)
        assert self.drive(opened, clock, lead + 3 * MS - 1) == []
        assert self.ends(self.drive(opened, clock, lead + 3 * MS)) == {1: 3}

    def test_a_run_queued_behind_another_on_the_same_motor(
        self, opened: Robot, clock: VirtualClock
    ) -> None:
        lead = opened.lead_ns
        first = make_run(1, Motor.HAND, 1, first_ns=lead + MS, count=3)
        second = make_run(2, Motor.HAND, -1, first_ns=lead + 4 * MS, count=2)
        done = self.execute(opened, clock, [RunStarted(first), RunStarted(second)], 0)
        assert self.drive(opened, clock, lead + 3 * MS) == [RunDone(1, Motor.HAND, 1, 3)]
        done += self.drive(opened, clock, lead + 10 * MS)
        assert done == [RunDone(2, Motor.HAND, -1, 2)]
        self.check_made(opened, due(first) + due(second))

    # -- cuts ------------------------------------------------------------------

    def test_a_cut_ahead_of_time_ends_the_run_at_the_cut(
        self, opened: Robot, clock: VirtualClock
    ) -> None:
        lead = opened.lead_ns
        run = make_run(1, Motor.SHOULDER, -1, first_ns=lead + MS, count=None)
        self.execute(opened, clock, [RunStarted(run)], 0)
        now = lead + 2 * MS
        assert self.drive(opened, clock, now) == []
        keep = run.steps_until(now + lead)  # two made, the cut a lead ahead
        done = self.execute(opened, clock, [RunCut(1, Motor.SHOULDER, keep, now + lead)], now)
        done += self.drive(opened, clock, now + lead + 100 * MS)
        assert done == [RunDone(1, Motor.SHOULDER, -1, keep)]
        self.check_made(opened, due(run, keep))
        assert opened.next_wake_ns() is None

    def test_a_cut_shortens_a_bounded_run(self, opened: Robot, clock: VirtualClock) -> None:
        lead = opened.lead_ns
        run = make_run(1, first_ns=lead + MS, count=10)
        self.execute(opened, clock, [RunStarted(run)], 0)
        done = self.execute(opened, clock, [RunCut(1, Motor.BASE, 4, lead + 4 * MS)], MS // 2)
        done += self.drive(opened, clock, lead + 100 * MS)
        assert self.ends(done) == {1: 4}
        self.check_made(opened, due(run, 4))

    def test_a_cut_at_the_present_ends_the_run_at_once(
        self, opened: Robot, clock: VirtualClock
    ) -> None:
        # Late on purpose (a stall): the cut is at the present.
        lead = opened.lead_ns
        run = make_run(1, first_ns=lead + MS, count=None)
        self.execute(opened, clock, [RunStarted(run)], 0)
        now = lead + 3 * MS
        self.drive(opened, clock, now)
        done = self.stop_every_run(opened, clock, [RunCut(1, Motor.BASE, 3, now)], now)
        assert done == [RunDone(1, Motor.BASE, 1, 3)]
        self.check_made(opened, due(run, 3))

    def test_a_cut_before_the_first_step_makes_none(
        self, opened: Robot, clock: VirtualClock
    ) -> None:
        lead = opened.lead_ns
        run = make_run(1, Motor.PLIER, 1, first_ns=lead + MS, count=None)
        self.execute(opened, clock, [RunStarted(run)], 0)
        done = self.execute(opened, clock, [RunCut(1, Motor.PLIER, 0, lead + MS - 1)], MS // 2)
        done += self.drive(opened, clock, lead + 100 * MS)
        assert done == [RunDone(1, Motor.PLIER, 1, 0)]
        self.check_made(opened, [])

    def test_a_late_cut_ends_the_run_at_once_with_the_steps_made(
        self, opened: Robot, clock: VirtualClock
    ) -> None:
        lead = opened.lead_ns
        run = make_run(1, Motor.WRIST, -1, first_ns=lead + MS, count=None)
        self.execute(opened, clock, [RunStarted(run)], 0)
        # A little past the 8th step's instant: a board's step interrupt makes
        # it some microseconds after its tick (the 9th is 1 ms away).
        now = lead + 8 * MS + 50_000
        self.drive(opened, clock, now)
        made = self.made_count(opened)
        assert made in (None, 8)
        # Late on purpose (a stall): the cut says 5, but 8 steps are already
        # made: the run ends now, saying 8.
        cut = RunCut(1, Motor.WRIST, 5, lead + 5 * MS)
        done = self.stop_every_run(opened, clock, [cut], now + 1)
        assert done == [RunDone(1, Motor.WRIST, -1, 8)]
        self.check_made(opened, due(run, 8))

    def test_a_cut_of_a_run_already_over_changes_nothing(
        self, opened: Robot, clock: VirtualClock
    ) -> None:
        lead = opened.lead_ns
        run = make_run(1, first_ns=lead + MS, count=3)
        self.execute(opened, clock, [RunStarted(run)], 0)
        assert self.ends(self.drive(opened, clock, lead + 10 * MS)) == {1: 3}
        cut = RunCut(1, Motor.BASE, 2, lead + 2 * MS)
        assert self.execute(opened, clock, [cut], lead + 11 * MS) == []
        assert self.drive(opened, clock, lead + 100 * MS) == []
        self.check_made(opened, due(run))

    def test_a_queued_run_cut_before_it_starts(self, opened: Robot, clock: VirtualClock) -> None:
        lead = opened.lead_ns
        first = make_run(1, Motor.ELBOW, 1, first_ns=lead + MS, count=3)
        second = make_run(2, Motor.ELBOW, -1, first_ns=lead + 4 * MS, count=None)
        done = self.execute(opened, clock, [RunStarted(first), RunStarted(second)], 0)
        cut = RunCut(2, Motor.ELBOW, 0, lead + 3 * MS)
        done += self.execute(opened, clock, [cut], MS // 2)
        done += self.drive(opened, clock, lead + 100 * MS)
        assert self.ends(done) == {1: 3, 2: 0}
        self.check_made(opened, due(first))

    def test_cut_and_new_run_in_one_batch(self, opened: Robot, clock: VirtualClock) -> None:
        lead = opened.lead_ns
        old = make_run(1, Motor.BASE, 1, first_ns=lead + MS, count=None)
        self.execute(opened, clock, [RunStarted(old)], 0)
        now = lead + 4 * MS + 1
        self.drive(opened, clock, now - 1)
        keep = old.steps_until(now + lead)  # four made, the cut a lead ahead
        new = make_run(2, Motor.BASE, -1, first_ns=old.step_ns(keep) + MS, count=2)
        cut = RunCut(1, Motor.BASE, keep, now + lead)
        done = self.execute(opened, clock, [cut, RunStarted(new)], now)
        done += self.drive(opened, clock, now + lead + 100 * MS)
        assert self.ends(done) == {1: keep, 2: 2}
        self.check_made(opened, due(old, keep) + due(new))

    # -- stopping --------------------------------------------------------------

    def _three_runs_and_a_queued_one(self, robot: Robot, clock: VirtualClock) -> list[Run]:
        """Five runs from a lead on; at lead + 4 ms + 1 the third is over."""
        lead = robot.lead_ns
        runs = [
            make_run(1, Motor.BASE, 1, first_ns=lead + MS, count=None),
            make_run(2, Motor.SHOULDER, -1, first_ns=lead + MS, interval_ns=2 * MS, count=50),
            make_run(3, Motor.PLIER, 1, first_ns=lead + MS, count=4),
            make_run(4, Motor.PLIER, -1, first_ns=lead + 5 * MS, count=4),
            make_run(5, Motor.ELBOW, 1, first_ns=lead + 90 * MS, count=4),
        ]
        self.execute(robot, clock, [RunStarted(r) for r in runs], 0)
        assert self.ends(self.drive(robot, clock, lead + 4 * MS + 1)) == {3: 4}
        return runs

    def test_a_planned_halt_ends_every_run_with_the_steps_made(
        self, opened: Robot, clock: VirtualClock
    ) -> None:
        runs = self._three_runs_and_a_queued_one(opened, clock)
        done = self.stop_every_run(opened, clock, [Halt()], opened.lead_ns + 4 * MS + 2)
        assert self.ends(done) == {1: 4, 2: 2, 4: 0, 5: 0}
        self.check_made(opened, due(runs[0], 4) + due(runs[1], 2) + due(runs[2]))

    def test_a_planned_halt_then_a_new_run_in_one_batch(
        self, opened: Robot, clock: VirtualClock
    ) -> None:
        runs = self._three_runs_and_a_queued_one(opened, clock)
        lead = opened.lead_ns
        now = lead + 4 * MS + MS // 2  # between steps: none is due at that very instant
        new = make_run(9, Motor.BASE, -1, first_ns=now + lead + MS, count=2)
        done = self.execute(opened, clock, [Halt(), RunStarted(new)], now)
        if self.stops_reported_at_once:
            assert self.ends(done) == {1: 4, 2: 2, 4: 0, 5: 0}
            assert self.drive(opened, clock, now + lead + 100 * MS) == [
                RunDone(9, Motor.BASE, -1, 2)
            ]
        else:
            done += self.drive(opened, clock, now + lead + 100 * MS)
            assert self.ends(done) == {1: 4, 2: 2, 4: 0, 5: 0, 9: 2}
        self.check_made(opened, due(runs[0], 4) + due(runs[1], 2) + due(runs[2]) + due(new))

    def test_halt_now_ends_every_run_with_the_steps_made(
        self, opened: Robot, clock: VirtualClock
    ) -> None:
        runs = self._three_runs_and_a_queued_one(opened, clock)
        assert self.ends(opened.halt()) == {1: 4, 2: 2, 4: 0, 5: 0}
        assert opened.next_wake_ns() is None
        assert opened.halt() == []
        assert self.drive(opened, clock, opened.lead_ns + 100 * MS) == []
        self.check_made(opened, due(runs[0], 4) + due(runs[1], 2) + due(runs[2]))

    def test_halt_never_raises(self, opened: Robot, clock: VirtualClock) -> None:
        assert opened.halt() == []
        assert opened.halt() == []  # twice in a row
        lead = opened.lead_ns
        run = make_run(1, Motor.SHOULDER, first_ns=lead + MS)
        self.execute(opened, clock, [RunStarted(run)], 0)
        self.poll(opened, clock, lead + MS)
        assert self.ends(opened.halt()) == {1: 1}  # mid-move
        self._reinit(opened)
        assert opened.halt() == []  # after a re-init, whatever its outcome

    def test_runs_after_a_halt(self, opened: Robot, clock: VirtualClock) -> None:
        lead = opened.lead_ns
        first = make_run(1, first_ns=lead + MS, count=None)
        self.execute(opened, clock, [RunStarted(first)], 0)
        now = lead + 2 * MS
        self.drive(opened, clock, now)
        opened.halt()
        run = make_run(2, Motor.BASE, -1, first_ns=now + lead + MS, count=2)
        self.execute(opened, clock, [RunStarted(run)], now)
        assert self.ends(self.drive(opened, clock, now + lead + 100 * MS)) == {2: 2}
        self.check_made(opened, due(first, 2) + due(run))

    # -- bounded work --------------------------------------------------------------

    def test_poll_is_bounded_and_next_wake_says_when_to_come_back(
        self, opened: Robot, clock: VirtualClock
    ) -> None:
        # Late on purpose (a stall): every step is due when the runs come.
        runs = [
            make_run(m + 1, motor, 1, first_ns=US, interval_ns=US, count=200)
            for m, motor in enumerate(MOTORS[:4])
        ]
        self.execute(opened, clock, [RunStarted(r) for r in runs], 0)
        now = MS  # every step is due
        done: list[RunDone] = []
        polls = 0
        while True:
            before = self.made_count(opened)
            done += self.poll(opened, clock, now)
            polls += 1
            after = self.made_count(opened)
            if before is not None and after is not None:
                assert 0 < after - before <= self.steps_per_poll
            wake = opened.next_wake_ns()
            if wake is None:
                break
            # Come back at once, or (a driver that never bursts to catch up,
            # decisions.md 3) at the next step's shifted instant.
            assert wake <= now + US, "nothing asked for but the next step"
            now = max(now, wake)
            assert polls < 1000, "no progress"
        assert polls >= 800 // self.steps_per_poll
        assert self.ends(done) == {r.run_id: 200 for r in runs}
        self.check_made(opened, [s for r in runs for s in due(r)], on_time=False)

    # -- reinit ------------------------------------------------------------------

    def test_reinit_works_or_raises_robot_error(self, opened: Robot) -> None:
        for _ in range(3):
            self._reinit(opened)

    def test_runs_after_reinit(self, opened: Robot, clock: VirtualClock) -> None:
        lead = opened.lead_ns
        first = make_run(1, Motor.ELBOW, 1, first_ns=lead + MS, count=2)
        self.execute(opened, clock, [RunStarted(first)], 0)
        now = lead + 5 * MS
        assert self.ends(self.drive(opened, clock, now)) == {1: 2}
        if not self._reinit(opened):
            return
        second = make_run(2, Motor.ELBOW, -1, first_ns=now + lead + MS, count=2)
        self.execute(opened, clock, [RunStarted(second)], now)
        assert self.ends(self.drive(opened, clock, now + lead + 100 * MS)) == {2: 2}
        self.check_made(opened, due(first) + due(second))


class StepDriverContract:
    """What a ``StepTimer`` relies on of a per-step driver; implement ``make_driver``."""

    def make_driver(self) -> StepDriver:
        """A fresh driver, built but not opened."""
        raise NotImplementedError

    @pytest.fixture
    def driver(self) -> Iterator[StepDriver]:
        driver = self.make_driver()
        try:
            yield driver
        finally:
            driver.close()

    @pytest.fixture
    def opened(self, driver: StepDriver) -> StepDriver:
        driver.open()
        return driver

    def _reinit(self, driver: StepDriver) -> None:
        try:
            driver.reinit()
        except RobotError as error:
            assert str(error).strip(), "a RobotError says why"

    def test_is_a_step_driver(self, driver: StepDriver) -> None:
        assert isinstance(driver, StepDriver)

    def test_name_is_short_text(self, driver: StepDriver) -> None:
        assert isinstance(driver.name, str)
        assert 0 < len(driver.name) <= 20
        assert driver.name == driver.name.strip()

    def test_whole_life_in_documented_order(self, driver: StepDriver) -> None:
        driver.open()
        t_ns = 0
        for motor in MOTORS:
            for direction in (1, -1, 1):
                t_ns += MS
                driver.step(motor, direction, t_ns)
            driver.idle(motor)
        driver.idle_all()
        self._reinit(driver)
        driver.close()

    def test_step_accepts_any_due_time(self, opened: StepDriver) -> None:
        opened.step(MOTORS[0], 1, 0)
        opened.step(MOTORS[0], 1, 10**15)
        opened.step(MOTORS[0], -1, 10**15)

    def test_idle_of_a_motor_that_never_moved(self, opened: StepDriver) -> None:
        for motor in MOTORS:
            opened.idle(motor)
            opened.idle(motor)

    def test_idle_all_never_raises(self, opened: StepDriver) -> None:
        opened.idle_all()
        opened.idle_all()
        opened.step(MOTORS[1], 1, MS)
        opened.idle_all()
        self._reinit(opened)
        opened.idle_all()

    def test_close_twice_is_safe(self, driver: StepDriver) -> None:
        driver.open()
        driver.step(MOTORS[0], 1, MS)
        driver.close()
        driver.close()
