"""StepTimer follows ramps (decisions.md 8): each step at its exact instant, in virtual time.

The runs are built as the engine builds them for a motor with ``accel``
(``engine.ramp`` describes the motion, ``plan.Run(..., motion=...)`` carries
it); the step timer only asks ``run.step_ns(k)``. Where a closed form exists
(from rest, section 8: ``isqrt(2 * k * 10**18 / A)``), the instants are
checked against it, computed here independently of ``engine.ramp``.
"""

from __future__ import annotations

import itertools
import math
from fractions import Fraction

from halfstep.engine import ramp
from halfstep.engine.plan import Run, RunCut, RunDone, RunStarted
from halfstep.engine.ramp_phase import State
from halfstep.protocol.model import Motor

from .contract import MS
from .test_steps import Rig

S = 1_000_000_000


def run_of(run_id: int, motor: Motor, motion: ramp.RampRun, interval_ns: int) -> Run:
    """The plan's run for ``motion`` (as the engine makes one)."""
    first = motion.time_of_step(1) if motion.count != 0 else math.ceil(motion.t0)
    return Run(run_id, motor, motion.direction, first, interval_ns, motion.count, motion)


def from_rest(run_id: int, motor: Motor, count: int | None, interval_ns: int, accel: int) -> Run:
    a = ramp.accel_per_ns2(accel)
    if count is None:
        (motion,) = ramp.keep_rate(ramp.at_rest(0), 1, interval_ns, a)
    else:
        (motion,) = ramp.move(ramp.at_rest(0), 1, count, interval_ns, a)
    return run_of(run_id, motor, motion, interval_ns)


def moving(interval_ns: int = MS) -> tuple[Rig, Fraction, Run]:
    """A rig whose base is on its way from rest at 0 (A = 2,000, ``interval_ns``
    at full speed, no end), its acceleration (per ns^2) and the run."""
    rig = Rig()
    old = from_rest(1, Motor.BASE, None, interval_ns, 2000)
    rig.start(old)
    return rig, ramp.accel_per_ns2(2000), old


def cut_at(run: Run, at_ns: int) -> tuple[int, State]:
    """The steps ``run``'s motion keeps if cut at ``at_ns``, and its state then."""
    assert run.motion is not None
    return run.motion.cut(at_ns)


def ceil_sqrt(n: int) -> int:
    root = math.isqrt(n)
    return root if root * root == n else root + 1


def reference_2000() -> list[int]:
    """Issue 21's move: 2,000 half-steps at 1 ms (1,000 a second) with A = 2,000.

    It speeds up for 0.5 s (250 half-steps), cruises, and slows down for the
    last 0.5 s, resting on step 2,000 at 2.5 s. With A = 2,000,
    ``2 * k * 10**18 / A`` is ``k * 10**15``: whole, so exact in integers.
    """
    times = []
    for k in range(1, 2001):
        if k <= 250:
            times.append(math.isqrt(k * 10**15))
        elif k <= 1750:
            times.append(S // 2 + (k - 250) * MS)
        else:  # the mirror image of the speed-up, before the rest at 2.5 s
            times.append(5 * S // 2 - ceil_sqrt((2000 - k) * 10**15))
    return times


def step_times(rig: Rig, motor: Motor) -> list[tuple[int, int]]:
    return [(s.due_ns, s.at_ns) for s in rig.robot.steps if s.motor is motor]


def test_a_ramped_move_is_stepped_at_each_exact_instant() -> None:
    rig = Rig()
    ramped = from_rest(1, Motor.BASE, 2000, MS, 2000)
    steady = Run(2, Motor.SHOULDER, -1, MS, MS, 2500)  # alongside, no ramp
    rig.start(ramped, steady)
    rig.run_to(3 * S)
    reference = reference_2000()
    assert step_times(rig, Motor.BASE) == [(t, t) for t in reference]
    assert reference[249] == S // 2 and reference[-1] == 5 * S // 2
    assert step_times(rig, Motor.SHOULDER) == [(k * MS, k * MS) for k in range(1, 2501)]
    assert rig.ends() == {1: 2000, 2: 2500}
    assert rig.robot.positions[Motor.BASE] == 2000
    assert rig.timer.next_wake_ns() is None


def test_a_triangle_move_is_stepped_at_its_instants() -> None:
    # 10 half-steps with A = 2,000 never reach 1,000 a second: speed up, slow down.
    rig = Rig()
    run = from_rest(1, Motor.ELBOW, 10, MS, 2000)
    rig.start(run)
    rig.run_to(S)
    times = [at for _, at in step_times(rig, Motor.ELBOW)]
    assert times == [run.step_ns(k) for k in range(1, 11)]
    # From rest the first five follow the closed form; the spacing shrinks, then grows.
    assert times[:5] == [math.isqrt(k * 10**15) for k in range(1, 6)]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert gaps[:4] == sorted(gaps[:4], reverse=True) and gaps[5:] == sorted(gaps[5:])
    assert rig.ends() == {1: 10}


def test_a_cut_ramped_run_keeps_its_steps_and_the_slow_down_follows() -> None:
    """A cancel at 0.3 s: the jog keeps the steps due by then, and the slow-down
    the engine plans from that exact state follows on the same motor."""
    a = ramp.accel_per_ns2(2000)
    rig = Rig()
    (jog,) = ramp.keep_rate(ramp.at_rest(0), 1, MS, a)
    rig.start(run_of(1, Motor.WRIST, jog, MS))
    cut_ns = 3 * S // 10
    kept, state = jog.cut(cut_ns)
    slow = ramp.slow_to_rest(state, a)
    rig.run_to(cut_ns - 5 * MS)  # the cut arrives one lead ahead
    rig.execute(
        [RunCut(1, Motor.WRIST, kept, cut_ns), RunStarted(run_of(2, Motor.WRIST, slow, MS))],
        cut_ns - 5 * MS,
    )
    rig.run_to(2 * S)
    assert kept == 90  # 0.5 * 2000 * 0.3**2 = 90 half-steps by 0.3 s
    assert slow.count is not None and slow.count > 0
    expected = [jog.time_of_step(k) for k in range(1, kept + 1)]
    expected += [slow.time_of_step(k) for k in range(1, slow.count + 1)]
    assert [at for _, at in step_times(rig, Motor.WRIST)] == expected
    assert all(due == at for due, at in step_times(rig, Motor.WRIST))
    assert expected[kept - 1] <= cut_ns < expected[kept]
    assert rig.ends() == {1: kept, 2: slow.count}
    assert rig.robot.positions[Motor.WRIST] == kept + slow.count


def test_a_reversal_is_runs_queued_on_one_motor_each_at_its_instants() -> None:
    """Moving right at 0.3 s, told to go 50 half-steps left: it slows to rest
    (right), then goes left: two runs, queued behind the cut jog."""
    a = ramp.accel_per_ns2(2000)
    rig = Rig()
    (jog,) = ramp.keep_rate(ramp.at_rest(0), 1, MS, a)
    rig.start(run_of(1, Motor.HAND, jog, MS))
    cut_ns = 3 * S // 10
    kept, state = jog.cut(cut_ns)
    motions = ramp.move(state, -1, 50, MS, a)
    assert [m.direction for m in motions] == [1, -1]
    runs = [run_of(2 + i, Motor.HAND, m, MS) for i, m in enumerate(motions)]
    rig.run_to(cut_ns - 5 * MS)
    rig.execute(
        [RunCut(1, Motor.HAND, kept, cut_ns), *(RunStarted(r) for r in runs)], cut_ns - 5 * MS
    )
    rig.run_to(3 * S)
    expected = [(1, jog.time_of_step(k)) for k in range(1, kept + 1)]
    for run in runs:
        assert run.count is not None
        expected += [(run.direction, run.step_ns(k)) for k in range(1, run.count + 1)]
    made = [(s.direction, s.at_ns) for s in rig.robot.steps]
    assert made == expected
    assert all(s.at_ns == s.due_ns for s in rig.robot.steps)
    assert rig.robot.positions[Motor.HAND] == kept + sum(r.direction * (r.count or 0) for r in runs)
    assert rig.ends() == {1: kept, 2: runs[0].count, 3: runs[1].count}


def test_a_stall_in_a_ramp_shifts_the_rest_keeping_the_ramps_spacing() -> None:
    rig = Rig()
    run = from_rest(1, Motor.BASE, 2000, MS, 2000)
    rig.start(run)
    rig.run_to(run.step_ns(100))  # on time to step 100, speeding up
    stall = 20 * MS
    rig.poll(run.step_ns(101) + stall)
    rig.run_to(3 * S)
    reference = reference_2000()
    made = step_times(rig, Motor.BASE)
    assert made[:100] == [(t, t) for t in reference[:100]]
    assert made[100] == (reference[100], reference[100] + stall)  # late, as it came
    # Every later step keeps the ramp's own spacing from the one made: the
    # rest of the move is the plan, 20 ms later; nothing in a burst.
    assert made[101:] == [(t + stall, t + stall) for t in reference[101:]]
    assert rig.done == [RunDone(1, Motor.BASE, 1, 2000)]


def test_a_stalled_ramp_cut_ends_at_the_cut_instant() -> None:
    a = ramp.accel_per_ns2(2000)
    rig = Rig()
    (jog,) = ramp.keep_rate(ramp.at_rest(0), 1, MS, a)
    run = run_of(1, Motor.SHOULDER, jog, MS)
    rig.start(run)
    rig.run_to(run.step_ns(40))
    stall = 30 * MS
    rig.poll(run.step_ns(41) + stall)
    cut_ns = 4 * S // 10
    kept = run.steps_until(cut_ns)
    rig.execute([RunCut(1, Motor.SHOULDER, kept, cut_ns)], rig.clock.now)
    rig.run_to(S)
    # Made on the shifted time line up to the cut's instant: fewer than the
    # plan counted, every one of them at the ramp's spacing.
    made = [at for _, at in step_times(rig, Motor.SHOULDER)]
    shifted = run.steps_until(cut_ns - stall)
    assert made == [run.step_ns(k) for k in range(1, 41)] + [
        run.step_ns(k) + stall for k in range(41, shifted + 1)
    ]
    assert rig.done == [RunDone(1, Motor.SHOULDER, 1, shifted)]
    assert shifted < kept


def test_a_motion_planned_again_after_a_shifted_run_keeps_its_spacing() -> None:
    """A ramped run at full speed (1 ms) is shifted by a stall, then cut by
    count 0.9 ms after a step (a motion planned again to rest on a soft
    limit: the new plan goes on from that instant, its first step 0.1 ms
    after its start). The new plan's first step follows the shifted run's
    last at the plan's spacing, 1 ms, not 0.1 ms (a burst)."""
    rig, a, old = moving()
    rig.run_to(S)  # cruising: a step each whole ms from 0.5 s
    rig.poll(S + 5 * MS + MS // 10)  # a stall: the rest of the run follows 4.1 ms late
    at = S + 10 * MS + 9 * MS // 10
    kept, state = cut_at(old, at)
    (motion,) = ramp.keep_rate(state, 1, MS, a)
    new = run_of(2, Motor.BASE, motion, MS)
    assert new.first_ns == S + 11 * MS  # 0.1 ms after the new plan's start
    cut = RunCut(1, Motor.BASE, kept, at, by_count=True)
    rig.execute([cut, RunStarted(new)], S + 5 * MS + MS // 10 + 1)
    rig.run_to(S + 40 * MS)
    times = [s.at_ns for s in rig.robot.steps if s.motor is Motor.BASE]
    assert rig.ends()[1] == kept
    last_old = times[kept - 1]
    assert last_old == S + 10 * MS + 4 * MS + MS // 10  # by count, shifted
    assert times[kept] - last_old == MS
    assert min(b - a for a, b in itertools.pairwise(times)) >= MS // 2


def test_a_one_step_motion_planned_again_after_a_shifted_run_keeps_its_spacing() -> None:
    """As above, for a slow motor (100 ms a step) whose motion planned again
    is one step to rest: the run's own spacing is then only the time from
    its start (the cut, 90 ms after a step) to that step, 15 ms. The step
    follows the shifted run's last at the motion's spacing, 102.5 ms, where
    it came at its plan, 40 ms after that step (a burst)."""
    rig, a, old = moving(100 * MS)
    rig.run_to(S)  # a step at each 2.5 ms past a tenth of a second
    rig.poll(S + 65 * MS)  # a stall: the rest of the run follows 62.5 ms late
    at = S + 190 * MS
    kept, state = cut_at(old, at)
    (motion,) = ramp.move(state, 1, 1, 100 * MS, a)
    new = run_of(2, Motor.BASE, motion, 100 * MS)
    assert new.first_ns == at + 15 * MS
    rig.execute([RunCut(1, Motor.BASE, kept, at, by_count=True), RunStarted(new)], S + 65 * MS + 1)
    rig.run_to(3 * S)
    times = [s.at_ns for s in rig.robot.steps if s.motor is Motor.BASE]
    assert len(times) == kept + 1
    assert times[-2:] == [S + 165 * MS, S + 267_500_000]
    assert new.first_ns - old.step_ns(kept) == 102_500_000  # the motion's spacing


def test_a_motion_planned_again_after_a_shifted_run_cut_at_its_instant_keeps_its_spacing() -> None:
    """As the first of these, but cut at its instant (a replace, a cancel's
    slow-down: the chain's cut, not a limit's): the shifted run ends there
    without the steps it could not make by then (7 to 10 ms), and the new
    plan's first step follows its last made at the motion's spacing from the
    plan's last step before the cut (1 ms), not from the last made's plan
    (5 ms: a 5 ms pause at full speed, and the whole shift kept on)."""
    rig, a, old = moving()
    rig.run_to(S)
    rig.poll(S + 5 * MS + MS // 10)  # a stall: the rest of the run follows 4.1 ms late
    at = S + 10 * MS + 9 * MS // 10
    kept, state = cut_at(old, at)
    (motion,) = ramp.keep_rate(state, 1, MS, a)
    new = run_of(2, Motor.BASE, motion, MS)
    assert new.first_ns == S + 11 * MS
    rig.execute([RunCut(1, Motor.BASE, kept, at), RunStarted(new)], S + 5 * MS + MS // 10 + 1)
    rig.run_to(S + 40 * MS)
    times = [s.at_ns for s in rig.robot.steps if s.motor is Motor.BASE]
    made = rig.ends()[1]
    assert made == kept - 4  # up to the one planned at 6 ms, made at 10.1 ms
    assert [t - S for t in times[made - 1 : made + 3]] == [
        10 * MS + MS // 10,
        11 * MS + MS // 10,  # the new plan's first, 0.1 ms behind it
        12 * MS + MS // 10,
        13 * MS + MS // 10,
    ]


def test_a_one_step_motion_planned_again_after_a_run_cut_at_its_instant_keeps_its_spacing() -> None:
    """The slow motor's one step to rest, after a stall that loses the
    shifted run's last planned step (at 102.5 ms) to a cut at its instant:
    the step follows the last made (at 165 ms) at the motion's spacing,
    102.5 ms, not a part of it (15 ms, a burst) nor that plus the steps lost
    (202.5 ms, a pause)."""
    rig, a, old = moving(100 * MS)
    rig.run_to(S)
    rig.poll(S + 165 * MS)  # a stall: the rest of the run follows 162.5 ms late
    at = S + 190 * MS
    kept, state = cut_at(old, at)
    (motion,) = ramp.move(state, 1, 1, 100 * MS, a)
    new = run_of(2, Motor.BASE, motion, 100 * MS)
    rig.execute([RunCut(1, Motor.BASE, kept, at), RunStarted(new)], S + 165 * MS + 1)
    rig.run_to(3 * S)
    times = [s.at_ns for s in rig.robot.steps if s.motor is Motor.BASE]
    assert rig.ends() == {1: kept - 1, 2: 1}
    assert times[-2:] == [S + 165 * MS, S + 267_500_000]
    assert new.first_ns - old.step_ns(kept) == 102_500_000


def test_a_slow_down_after_a_late_cut_keeps_its_spacing() -> None:
    """A cut that comes late (the run made its step at 11 ms, past the cut
    at 10.9 ms) and the slow-down planned from the cut's instant: the
    slow-down's first step (planned 9 ns after that step) follows it at
    the motion's spacing from the plan's last step before the cut (at 10 ms),
    not 0.1 ms after it (a burst)."""
    rig, a, old = moving()
    at = S + 10 * MS + 9 * MS // 10
    kept, state = cut_at(old, at)
    new = run_of(2, Motor.BASE, ramp.slow_to_rest(state, a, MS), MS)
    assert new.first_ns == S + 11 * MS + 9
    rig.run_to(S + 11 * MS)  # the step at 11 ms made: past the cut
    rig.execute([RunCut(1, Motor.BASE, kept, at), RunStarted(new)], S + 11 * MS + 1)
    rig.run_to(S + 600 * MS)
    times = [s.at_ns for s in rig.robot.steps if s.motor is Motor.BASE]
    assert rig.ends() == {1: kept + 1, 2: new.count}
    assert [t - S for t in times[kept - 1 : kept + 3]] == [
        10 * MS,
        11 * MS,
        12 * MS + 9,
        13_001_212,
    ]
    assert min(b - a for a, b in itertools.pairwise(times)) >= MS // 2


def test_a_motion_planned_again_after_a_run_that_lost_all_its_steps_keeps_its_spacing() -> None:
    """Three parts of one motion at full speed (1 ms): the first shifted by a
    stall (4.1 ms) and ended by count at 3.5 ms, the second (planned from
    there) follows it so late that it makes none of its steps (4 to 6 ms)
    before its cut at 6.5 ms, the third goes on from that instant. The third
    follows the first's last step (3 ms, made at 7.1 ms) at the motion's
    spacing from the plan's last step before its cut, the second's at 6 ms:
    1 ms, not 4 (a pause at speed)."""
    rig, a, old = moving()
    rig.run_to(S)
    at = S + 3 * MS + MS // 2
    kept, state = cut_at(old, at)
    (motion,) = ramp.keep_rate(state, 1, MS, a)
    second = run_of(2, Motor.BASE, motion, MS)
    rig.execute([RunCut(1, Motor.BASE, kept, at, by_count=True), RunStarted(second)], S + 1)
    rig.poll(S + 5 * MS + MS // 10)  # a stall: the rest of the first follows 4.1 ms late
    at = S + 6 * MS + MS // 2
    lost, state = motion.cut(at)
    assert lost == 3
    (motion,) = ramp.keep_rate(state, 1, MS, a)
    third = run_of(3, Motor.BASE, motion, MS)
    assert third.first_ns == S + 7 * MS
    rig.execute([RunCut(2, Motor.BASE, lost, at), RunStarted(third)], S + 5 * MS + MS // 10 + 1)
    rig.run_to(S + 40 * MS)
    times = [s.at_ns for s in rig.robot.steps if s.motor is Motor.BASE]
    assert rig.ends() == {1: kept, 2: 0}
    assert [t - S for t in times[kept - 1 : kept + 3]] == [
        7 * MS + MS // 10,  # the first's last, planned at 3 ms
        8 * MS + MS // 10,  # the third's first, planned at 7 ms
        9 * MS + MS // 10,
        10 * MS + MS // 10,
    ]


def test_a_slow_down_after_a_late_cut_that_kept_no_step_keeps_its_spacing() -> None:
    """A motion planned again at 10.5 ms (its first step at 11 ms) is cut at
    10.8 ms, before that step, but the cut comes late: the step was made.
    The slow-down planned from 10.8 ms follows it at the motion's spacing
    from the plan's last step before the cut (the first run's, at 10 ms),
    not 0.2 ms after it (a burst)."""
    rig, a, old = moving()
    rig.run_to(S + 10 * MS)
    at = S + 10 * MS + MS // 2
    kept, state = cut_at(old, at)
    (motion,) = ramp.keep_rate(state, 1, MS, a)
    second = run_of(2, Motor.BASE, motion, MS)
    rig.execute(
        [RunCut(1, Motor.BASE, kept, at, by_count=True), RunStarted(second)], S + 10 * MS + 1
    )
    rig.run_to(S + 11 * MS)  # the second's first step
    at = S + 10 * MS + 8 * MS // 10
    none, state = motion.cut(at)
    assert none == 0
    third = run_of(3, Motor.BASE, ramp.slow_to_rest(state, a, MS), MS)
    assert third.first_ns == S + 11 * MS + 39
    rig.execute([RunCut(2, Motor.BASE, 0, at), RunStarted(third)], S + 11 * MS + 1)
    rig.run_to(S + 700 * MS)
    times = [s.at_ns for s in rig.robot.steps if s.motor is Motor.BASE]
    assert rig.ends() == {1: kept, 2: 1, 3: third.count}
    assert [t - S for t in times[kept - 1 : kept + 3]] == [
        10 * MS,
        11 * MS,
        12 * MS + 39,
        13_001_442,
    ]
    assert min(b - a for a, b in itertools.pairwise(times)) >= MS // 2
