"""``halfstep serve`` with a robot that records every step (run by the harness).

    python -m bench.realtime.recording OUT serve --port 0 ...

runs the real ``halfstep serve`` of whichever tree is first on ``PYTHONPATH``
(this one, or the baseline's worktree), with one change: the robot factory
that ``serve`` hands its step process (``halfstep.cli.serve.RobotRecipe``;
``RobotSpec`` in the baseline, before the rename) is
replaced by ``RecordingRecipe``. That builds, in the step process, the GPIO
driver (``GpioRobot``, the real code, on the fake chip of ``bench.gpio``)
wrapped in ``Recorder``, which notes each step's due time, the clock when it
arrived and the motor's net position. The new design's step process wraps it
in its ``StepTimer`` (the same as ``make_robot("sim")`` does for the
simulated driver); the baseline's calls it per step directly.

When the step process closes the robot (shutdown, SIGTERM), the recorder
writes its arrays to ``OUT``: a small binary file read by
``harness.read_record``; with them, for the new design, when each batch of
plan changes holding a cut reached the step process. The server process
also notes when it handed each cancel line (``CANCEL_LINE``) to its step
clock, in ``OUT.marks`` (JSON), as the cancel's arrival for ``cancel``. Both
designs call the robot only from the step process's one thread, and both
close it on the way out.

Nothing but the standard library and ``halfstep`` is imported here: the step
process unpickles ``RecordingRecipe`` and so imports this module.
"""

from __future__ import annotations

import json
import os
import sys
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

ENV = "HALFSTEP_BENCH_RECORD"
# The lines whose hand-over to the step clock is noted (the cancel's arrival).
CANCEL_LINE = "C!W!A,N,U,0,1"
MARKED = frozenset({CANCEL_LINE, CANCEL_LINE.encode()})
MAGIC = b"HSREC1\n"


class Recorder:
    """A per-step driver that records each step, then does what ``inner`` does."""

    def __init__(self, inner: Any, path: str, clock_ns: Callable[[], int]) -> None:
        self._inner = inner
        self._path = path
        self._clock = clock_ns
        self.motor = array("b")
        self.due = array("q")
        self.at = array("q")
        self.positions = [0] * 6
        self.idle_all_calls = 0
        self.cuts: list[int] = []  # the new design: when cuts reached the step process
        self._written = False

    @property
    def name(self) -> str:
        return "sim"  # what the server's start-up line and replies name

    def open(self) -> None:
        self._inner.open()

    def step(self, motor: Any, direction: int, due_ns: int) -> None:
        self._inner.step(motor, direction, due_ns)
        self.at.append(self._clock())
        self.due.append(due_ns)
        self.motor.append(int(motor))
        self.positions[int(motor)] += direction

    def idle(self, motor: Any) -> None:
        self._inner.idle(motor)

    def idle_all(self) -> None:
        self.idle_all_calls += 1
        self._inner.idle_all()

    def stop(self) -> None:
        """``idle_all`` as the baseline (59c482f, before the rename) calls it."""
        self.idle_all_calls += 1
        self._inner.stop()

    def reinit(self) -> None:
        self._inner.reinit()

    def close(self) -> None:
        try:
            self._inner.close()
        finally:
            if not self._written:
                self._written = True
                self._write()

    def _write(self) -> None:
        head = json.dumps(
            {
                "n": len(self.due),
                "positions": self.positions,
                "stops": self.idle_all_calls,
                "cuts": self.cuts,
            }
        ).encode()
        temporary = self._path + ".part"
        with open(temporary, "wb") as out:
            out.write(MAGIC)
            out.write(len(head).to_bytes(4, "little"))
            out.write(head)
            self.motor.tofile(out)
            self.due.tofile(out)
            self.at.tofile(out)
        os.replace(temporary, self._path)


def _gpio_driver() -> Any:
    from bench.fakechip import gpio_robot  # the driver's own cost per step

    return gpio_robot(opened=False)


@dataclass(frozen=True, slots=True)
class RecordingRecipe:
    """Stands in for ``halfstep.realtime.process.RobotRecipe`` (same fields)."""

    name: str
    settings: Any = None  # the baseline passes its gpio settings here

    def __call__(self, clock_ns: Callable[[], int]) -> Any:
        recorder = Recorder(_gpio_driver(), os.environ[ENV], clock_ns)
        try:
            from halfstep.engine.plan import RunCut
            from halfstep.robots.steps import StepTimer  # the new design's step timing
        except ImportError:
            return recorder  # the baseline: the robot is called per step

        class NotingTimer(StepTimer):
            """Notes when each batch of plan changes holding a cut reached the step process."""

            def execute(self, changes: Any, now_ns: int) -> Any:
                if any(isinstance(change, RunCut) for change in changes):
                    recorder.cuts.append(clock_ns())
                return super().execute(changes, now_ns)

        return NotingTimer(recorder)


def replace_recipe(serve: Any) -> None:
    """Make ``serve`` build ``RecordingRecipe``: its ``RobotRecipe``, or the
    baseline's ``RobotSpec`` (59c482f, before the rename)."""
    for name in ("RobotRecipe", "RobotSpec"):
        if hasattr(serve, name):
            setattr(serve, name, RecordingRecipe)
            return
    raise RuntimeError("halfstep.cli.serve has no RobotRecipe (nor RobotSpec) to replace")


def _mark_lines(marks: list[int]) -> None:
    """Note when the server hands each ``MARKED`` line to its step clock.

    The new design's ``StepClock.submit`` (its ``submit_many`` calls it), or
    the baseline's ``StepProcess.submit`` and ``submit_many``: in both, the
    call the TCP server makes in the turn that read the line.
    """
    try:
        from halfstep.realtime.clock import StepClock
    except ImportError:
        from halfstep.realtime.process import StepProcess

        _wrap_many(StepProcess, marks)
        _wrap_one(StepProcess, marks)
        return
    _wrap_one(StepClock, marks)


def _wrap_one(backend: Any, marks: list[int]) -> None:
    submit = backend.submit

    def marked(self: Any, line: Any) -> Any:
        if line in MARKED:
            marks.append(time.monotonic_ns())
        return submit(self, line)

    backend.submit = marked


def _wrap_many(backend: Any, marks: list[int]) -> None:
    submit_many = backend.submit_many

    def marked(self: Any, lines: Any) -> Any:
        now = time.monotonic_ns()
        marks.extend(now for line in lines if line in MARKED)
        return submit_many(self, lines)

    backend.submit_many = marked


def main() -> int:
    path = os.path.abspath(sys.argv[1])
    os.environ[ENV] = path  # the step process inherits it
    from halfstep.cli import serve
    from halfstep.cli.main import main as halfstep_main

    replace_recipe(serve)
    marks: list[int] = []
    _mark_lines(marks)
    started = time.monotonic_ns()
    try:
        status = halfstep_main(sys.argv[2:])
    finally:
        with open(path + ".marks", "w") as out:
            json.dump(marks, out)
    print(f"recording: serve ran {(time.monotonic_ns() - started) / 1e9:.1f} s", file=sys.stderr)
    return status


if __name__ == "__main__":
    raise SystemExit(main())
