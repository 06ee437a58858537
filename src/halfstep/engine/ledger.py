"""The ledger: the engine's step counts beside the driver's (docs/architecture.md).

Every run ends in the driver with a ``RunDone`` giving the steps the motor
really made. The ``Ledger`` pairs that with the count the engine gave the run
when it stopped it, and the difference goes into the motor's counter
(``Engine.correct``, through the ``Session``), so the counters never diverge
from the steps the motors made. In the normal path the two are equal and
nothing is corrected.

Invariant: after the ledger has both ends of a run, the motor's counter
counts the steps the driver reported, not the steps planned.

Engine-internal: drivers see only ``engine/plan.py``. Pure: no clock.
"""

from __future__ import annotations

from dataclasses import dataclass

from halfstep.engine.plan import Run, RunDone
from halfstep.protocol.model import Motor


@dataclass(frozen=True, slots=True)
class Correction:
    """A motor's counter moved to match the steps its driver really made."""

    run: Run  # as the engine ended it
    planned: int  # the steps the engine counted for the run
    made: int  # the steps the driver reported
    expected: bool = False  # the driver was told to stop at once (Halt)

    @property
    def motor(self) -> Motor:
        return self.run.motor

    @property
    def run_id(self) -> int:
        return self.run.run_id

    @property
    def delta(self) -> int:
        return self.made - self.planned

    def counted_delta(self, reset_ns: int | None) -> int:
        """The change to the counter: of the steps in question (``planned`` and
        ``made`` differ by them), those due after the last counter reset; a
        step due by the reset counts no more, made or not (``C!!``)."""
        low, high = sorted((self.planned, self.made))  # steps low+1 .. high differ
        run = self.run
        if reset_ns is not None and reset_ns >= run.first_ns:
            if run.motion is not None:  # a ramped run: its motion times its steps
                due_by_reset = run.motion.steps_by(reset_ns)
            else:
                due_by_reset = (reset_ns - run.first_ns) // run.interval_ns + 1
            low = max(low, due_by_reset)
        counted = max(0, high - low)
        return counted if self.made > self.planned else -counted


class Ledger:
    """Pairs each run's count in the engine with its count in the driver.

    ``engine_final`` is called when the engine stops a run (it then counts
    ``steps`` of it); ``driver_final`` when the driver reports the run over.
    Either may come first. Once both are known the pair is forgotten, so the
    ledger holds only runs that are live on one side: at most a few per
    motor.
    """

    def __init__(self) -> None:
        self._engine: dict[int, tuple[Run, int]] = {}  # run_id -> the run, its steps
        self._driver: dict[int, RunDone] = {}

    def __len__(self) -> int:
        return len(self._engine) + len(self._driver)

    def engine_final(self, run: Run, steps: int) -> Correction | None:
        done = self._driver.pop(run.run_id, None)
        if done is None:
            self._engine[run.run_id] = (run, steps)
            return None
        return _compare(run, steps, done.steps)

    def driver_final(self, done: RunDone) -> Correction | None:
        known = self._engine.pop(done.run_id, None)
        if known is None:
            self._driver[done.run_id] = done
            return None
        run, steps = known
        return _compare(run, steps, done.steps)

    def engine_count(self, run_id: int) -> int | None:
        """The steps the engine counted for a run it ended, whose driver's end
        is still to come (``None``: not such a run)."""
        known = self._engine.get(run_id)
        return None if known is None else known[1]

    def clear(self) -> None:
        self._engine.clear()
        self._driver.clear()


def _compare(run: Run, planned: int, made: int) -> Correction | None:
    return None if planned == made else Correction(run, planned, made)


__all__ = ["Correction", "Ledger"]
