"""After an MCU shutdown or a lost MCU, every run ends with a count that is exact or bounded.

The fake MCU knows the true count (the steps it made). A loaded MCU falls
behind (``stalled``: steps due are not made) and then shuts down ("Timer too
close"): the steps scheduled by the shutdown are more than those made, so
counting by the ticks would be wrong. The driver clears the shutdown, reads
each stepper's position and shuts the MCU down again: exact counts
(``error_bound == 0``). When the MCU cannot answer (mute, or gone), each run
ends with an estimate and a bound that holds.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from halfstep.engine.plan import Run, RunDone
from halfstep.engine.ramp import accel_per_ns2, at_rest, keep_rate
from halfstep.protocol.model import Motor
from halfstep.robots import RobotError

from .rig import MS, Rig


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    rig = Rig.make(tmp_path)
    yield rig
    rig.robot.close()
    rig.mcu.close()


def _runs(rig: Rig) -> list[Run]:
    runs = [rig.run(m, None, interval_ns=(300 + 111 * m) * 1000) for m in range(3)]
    (motion,) = keep_rate(at_rest(rig.clock.now + 10 * MS), -1, 250_000, accel_per_ns2(20_000))
    runs.append(Run(rig.next_id, Motor(3), -1, motion.time_of_step(1), 250_000, None, motion))
    rig.next_id += 1
    return runs


def _fault(rig: Rig) -> str:
    with pytest.raises(RobotError) as caught:
        rig.advance(20 * MS)
    return str(caught.value)


def _halt(rig: Rig) -> dict[int, RunDone]:
    with rig.mcu.serving():
        return {d.run_id: d for d in rig.robot.halt()}


def test_a_shutdown_after_the_mcu_fell_behind_is_counted_exactly(rig: Rig) -> None:
    runs = _runs(rig)
    rig.start(*runs)
    rig.advance(60 * MS)
    rig.mcu.stalled = True  # behind by 4 ms: the steps due meanwhile are not made
    rig.advance(4 * MS)
    rig.mcu.inject_shutdown("Timer too close")
    assert "the MCU shut down: Timer too close" in _fault(rig)
    true = [len(rig.steps(m)) for m in range(4)]
    done = _halt(rig)
    assert [(done[r.run_id].steps, done[r.run_id].error_bound) for r in runs] == [
        (n, 0) for n in true
    ]
    # Counting by the ticks would have been wrong by the steps of the stall.
    assert all(run.steps_until(rig.clock.now) > n for run, n in zip(runs, true, strict=True))
    # The MCU was shut down again after the question: R!! restarts it, as always.
    assert rig.mcu.shutdown_reason == "Command request"
    assert rig.mcu.sent("clear_shutdown") and rig.mcu.sent("stepper_get_position")
    with rig.mcu.serving():
        rig.robot.reinit()
    assert rig.robot.connector.restarts == 1
    assert rig.mcu.shutdown_reason is None
    rig.runs_again(2, 12, 40 * MS)
    rig.assert_healthy()


def test_a_shutdown_the_mcu_cannot_answer_after_is_an_estimate_with_a_bound(rig: Rig) -> None:
    runs = _runs(rig)
    rig.start(*runs)
    rig.advance(150 * MS)
    rig.mcu.stalled = True
    rig.advance(3 * MS)
    rig.mcu.inject_shutdown("Stepper too far in past")
    _fault(rig)
    rig.mcu.mute = True  # and then it answers nothing
    true = [len(rig.steps(m)) for m in range(4)]
    done = _halt(rig)
    for run, made in zip(runs, true, strict=True):
        ended = done[run.run_id]
        assert ended.error_bound is not None and ended.error_bound > 0
        assert abs(ended.steps - made) <= ended.error_bound, (ended, made)


def test_a_vanished_mcu_leaves_every_count_within_its_bound(rig: Rig) -> None:
    runs = _runs(rig)
    rig.start(*runs)
    rig.advance(200 * MS)
    rig.mcu.unplug()  # a killed MCU: its steps end here
    true = [len(rig.steps(m)) for m in range(4)]
    fault = _fault(rig)
    assert "went away" in fault or "closed" in fault
    done = _halt(rig)
    for run, made in zip(runs, true, strict=True):
        ended = done[run.run_id]
        assert ended.error_bound is not None and ended.error_bound > 0
        assert abs(ended.steps - made) <= ended.error_bound, (ended, made)
        # Bounded by what the MCU acknowledged: about 0.1 s of steps.
        assert ended.error_bound <= 150 * MS // run.interval_ns


def test_runs_that_end_normally_are_exact(rig: Rig) -> None:
    runs = [rig.run(m, 40) for m in range(2)]
    rig.start(*runs)
    rig.advance(100 * MS)
    assert sorted((d.run_id, d.steps, d.error_bound) for d in rig.done) == [
        (r.run_id, 40, 0) for r in runs
    ]
