"""``halfstep serve`` with a robot that records every step (run by the harness).

    python -m bench.realtime.recording OUT serve --port 0 ...

runs the real ``halfstep serve`` of whichever tree is first on ``PYTHONPATH``
(this one, or the baseline's worktree), with one change: the robot its step
process builds is ``RecordingRecipe``'s. That builds, in the step process, the
GPIO driver (``GpioRobot``, the real code, on the fake chip of ``bench.gpio``)
wrapped in ``Recorder``, which notes each step's due time, the clock when it
arrived and the motor's net position. The new design's step process wraps it
in its ``StepTimer`` (the same as ``make_robot("sim")`` does for the
simulated driver); the baseline's calls it per step directly.

This tree's serve takes the recipe through its hook for benchmarks
(``halfstep.cli.serve.run(argv, Hooks(robot=..., entered=...))``). The
baseline (59c482f) has no such hook: for it alone, ``baseline_patch``
replaces its ``halfstep.cli.serve.RobotSpec`` and wraps its
``StepProcess.submit`` and ``submit_many``, as the benchmark always did.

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


def baseline_patch(serve: Any, step_process: Any, marks: list[int]) -> None:
    """The baseline's serve (59c482f), which has no hooks: its ``RobotSpec``
    replaced by ``RecordingRecipe``, and the cancel lines it hands its
    ``StepProcess`` (``submit``, ``submit_many`` of ``step_process``, its class)
    noted in ``marks``."""
    if not hasattr(serve, "RobotSpec"):
        raise RuntimeError(
            "halfstep.cli.serve has neither Hooks nor the baseline's RobotSpec: which tree is this?"
        )
    serve.RobotSpec = RecordingRecipe
    submit, submit_many = step_process.submit, step_process.submit_many

    def marked(self: Any, line: Any) -> Any:
        if line in MARKED:
            marks.append(time.monotonic_ns())
        return submit(self, line)

    def marked_many(self: Any, lines: Any) -> Any:
        now = time.monotonic_ns()
        marks.extend(now for line in lines if line in MARKED)
        return submit_many(self, lines)

    step_process.submit = marked
    step_process.submit_many = marked_many


def _serve(argv: list[str], marks: list[int]) -> int:
    """This tree's serve through its hooks, or the baseline's patched."""
    from halfstep.cli import serve

    hooks = getattr(serve, "Hooks", None)
    if hooks is None:
        from halfstep.cli.main import main as halfstep_main
        from halfstep.realtime.process import StepProcess

        baseline_patch(serve, StepProcess, marks)
        return halfstep_main(argv)

    def entered(line: Any) -> None:
        if line in MARKED:
            marks.append(time.monotonic_ns())

    assert argv[0] == "serve", argv
    status: int = serve.run(argv[1:], hooks(robot=RecordingRecipe("sim"), entered=entered))
    return status


def main() -> int:
    path = os.path.abspath(sys.argv[1])
    os.environ[ENV] = path  # the step process inherits it
    marks: list[int] = []
    started = time.monotonic_ns()
    try:
        status = _serve(sys.argv[2:], marks)
    finally:
        with open(path + ".marks", "w") as out:
            json.dump(marks, out)
    print(f"recording: serve ran {(time.monotonic_ns() - started) / 1e9:.1f} s", file=sys.stderr)
    return status


if __name__ == "__main__":
    raise SystemExit(main())
