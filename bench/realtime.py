"""Real-time benchmarks of ``halfstep serve`` (docs/performance.md, "Real-time backend").

What is measured, each beside a baseline measured in the same run:

1. Step lateness (the robot's arrival time of a step minus its due time) with
   six motors stepping at about 1 kHz each (periods 1, 1.03, ... 1.17 of the
   default 1 ms, so steps are rarely coalesced), for ``--seconds``: p50, p99,
   p99.9, max, steps lost (due by the cancel that ends the run, by the plan,
   minus delivered) and the CPU of the server process. Idle, then while 50
   clients in another process send ``I!!`` as fast as they can. Both step
   clocks: the step process (``StepProcess``, the default) and the step
   thread (``StepThread``). Baseline: the
   same dispatcher woken by ``loop.call_at`` on the server's event loop (a
   plain asyncio-timer stepper), in the same process shape, under the same
   load. Two floors (not with ``--quick``): the same schedule stepped by the
   least code there is (``bench._load.bare_steps``), as a thread in a server
   process like ours, and in a process of its own.
2. ``I!!`` round trip (client send to reply received, client in another
   process) while six motors step; baseline: the asyncio-timer stepper.
3. Cancel to last step: the arrival time of the last step the robot got minus
   the time the server read the cancel line (0 if that step had arrived
   before); the read time is taken by a wrapper around the backend, at the
   call of ``submit``. Baseline: the asyncio-timer stepper.
4. Idle CPU of ``python -m halfstep serve`` with no motion, with each step
   clock (and its children); baseline: an asyncio TCP server (the same
   ``TcpServer``) with no step clock.

Every server runs in a process of its own (``--child``), started fresh for
each measurement; the clients run in yet another (``bench._load``), so their
CPU is not counted as the server's. Nothing is asserted: the targets are
printed beside the figures.

Machine stalls. On the VM this was written on, the whole machine stops now
and then for 5-100 ms (a 20-line SCHED_FIFO loop sees it too), which no
user-space design can hide. So each measurement also runs a watchdog per CPU
(``bench._load stalls``) and every figure is given twice: over everything,
and over what no stall touched.

    .venv/bin/python -m bench.realtime            # about 95 s
    .venv/bin/python -m bench.realtime --quick    # about 25 s
    .venv/bin/python -m bench.realtime --spin-us 100 --switch-interval-us 50
"""

from __future__ import annotations

import argparse
import asyncio
import bisect
import contextlib
import json
import logging
import math
import os
import platform
import resource
import subprocess
import sys
import threading
import time
from array import array
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from bench import heading, human_ns
from bench._load import bare_steps
from halfstep.config import ServerSettings, TimingSettings
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec
from halfstep.protocol.lines import Overlong
from halfstep.protocol.model import Motor
from halfstep.protocol.replies import OK, Reply
from halfstep.realtime.dispatcher import StepDispatcher
from halfstep.realtime.process import StepProcess
from halfstep.realtime.thread import StepThread
from halfstep.robots.sim import SimRobot
from halfstep.server.tcp import TcpServer

T = TypeVar("T")

ROOT = Path(__file__).resolve().parent.parent
PERIODS = ("1", "1.03", "1.07", "1.11", "1.13", "1.17")
MOTION = "C!W!" + "|".join(f"{motor},R,U,0,{period}" for motor, period in enumerate(PERIODS))
CANCEL = "C!W!A,N,U,0,1"
FLOOD_CLIENTS = 50
FLOOD_DEPTH = 1  # I!! lines each flooding client keeps in flight
FLOOD_SETTLE_S = 0.5  # flood running before the measurement starts

# Targets (the brief of this benchmark); printed, never asserted.
TARGET_P99_IDLE_NS = 100_000
TARGET_P99_LOAD_NS = 250_000
TARGET_RTT_P99_NS = 1_000_000
TARGET_CANCEL_P99_NS = 1_000_000
TARGET_IDLE_CPU = 0.01

KINDS = {
    "process": "step process",
    "thread": "step thread",
    "asyncio": "asyncio call_at (baseline)",
}
CLOCKS = ("process", "thread")  # the subjects; the rest are references
LATENESS_KINDS = {
    **KINDS,
    "bare-thread": "floor: bare thread, same process",
    "bare-process": "floor: bare loop, own process",
}


# -- the servers measured (run in the child processes) ----------------------


class _RecordingRobot(SimRobot):
    """The production ``SimRobot`` (recent steps only), plus every step's due
    and arrival times in two flat arrays: no object per step for the garbage
    collector to walk, which would show as lateness of its own."""

    def __init__(self) -> None:
        super().__init__(time.monotonic_ns)
        self.due = array("q")
        self.at = array("q")

    def step(self, motor: Motor, direction: int, due_ns: int) -> None:
        super().step(motor, direction, due_ns)
        record = self.steps[-1]
        self.due.append(record.due_ns)
        self.at.append(record.at_ns)


class _MarkingDispatcher(StepDispatcher):
    """Notes the time each motion and cancel line was applied at (its ``now``)."""

    watched = frozenset({MOTION, CANCEL, MOTION.encode(), CANCEL.encode()})

    def __init__(self, arm: ArmSpec, robot: _RecordingRobot, now_ns: int) -> None:
        super().__init__(arm, robot, now_ns)
        self.marks: list[tuple[str, int]] = []

    def command(self, line: bytes | str | Overlong, now_ns: int) -> Reply:
        reply = super().command(line, now_ns)
        if not isinstance(line, Overlong) and line in self.watched:
            text = line.decode() if isinstance(line, bytes) else line
            self.marks.append((text, now_ns))
        return reply


class _Thread(StepThread):
    """The production step thread, with the marking dispatcher."""

    def __init__(self, arm: ArmSpec, robot: _RecordingRobot, settings: TimingSettings) -> None:
        super().__init__(arm, robot, settings)
        self.dispatcher = _MarkingDispatcher(arm, robot, time.monotonic_ns())

    def cpu_ns(self) -> int | None:
        for thread in threading.enumerate():
            if thread.name == "halfstep-steps" and thread.ident is not None:
                return time.clock_gettime_ns(time.pthread_getcpuclockid(thread.ident))
        return None

    def sync(self) -> None:
        """The robot and the marks are here already."""


# -- the step process: robot and dispatcher live in its child ---------------


def _recording_robot(clock_ns: Callable[[], int]) -> _RecordingRobot:
    """Built in the step process's child (a module-level function: it is pickled)."""
    return _RecordingRobot()


def _install_marks(dispatcher: StepDispatcher, now_ns: int) -> None:
    """In the child: note the ``now`` of each motion and cancel line, as
    ``_MarkingDispatcher`` does (the child builds a plain ``StepDispatcher``)."""
    marks: list[tuple[str, int]] = []
    command = dispatcher.command

    def marking(line: bytes | str | Overlong, now: int) -> Reply:
        reply = command(line, now)
        if not isinstance(line, Overlong) and line in _MarkingDispatcher.watched:
            marks.append((line.decode() if isinstance(line, bytes) else line, now))
        return reply

    dispatcher.command = marking  # type: ignore[method-assign]
    dispatcher.marks = marks  # type: ignore[attr-defined]


def _fetch(dispatcher: StepDispatcher, now_ns: int) -> tuple[Any, ...]:
    robot = dispatcher.robot
    assert isinstance(robot, _RecordingRobot)
    marks = dispatcher.marks  # type: ignore[attr-defined]
    return robot.due, robot.at, robot.steps_made, list(marks)


def _child_cpu_ns(dispatcher: StepDispatcher, now_ns: int) -> int:
    return time.process_time_ns()  # the child has one thread: the step loop


def _plan(dispatcher: StepDispatcher, now_ns: int) -> Any:
    return dispatcher.engine.plan()


class _Marks:
    def __init__(self) -> None:
        self.marks: list[tuple[str, int]] = []


class _Process:
    """The production step process; ``sync`` copies what its child's robot
    recorded into ``robot`` here, and the marks into ``dispatcher.marks``."""

    def __init__(self, robot: _RecordingRobot, settings: TimingSettings) -> None:
        self._robot = robot
        self._steps = StepProcess(DEFAULT_ARM, _recording_robot, settings)
        self.dispatcher = _Marks()

    def start(self) -> None:
        self._steps.start()
        self._steps.call(_install_marks)

    @property
    def mode(self) -> Any:
        return self._steps.mode

    def submit(self, line: bytes | str | Overlong) -> Reply:
        return self._steps.submit(line)

    def submit_many(self, lines: Sequence[bytes | str | Overlong]) -> list[Reply]:
        return self._steps.submit_many(lines)

    def call(self, function: Callable[[StepDispatcher, int], T]) -> T:
        return self._steps.call(function)

    def stop(self, why: str = "shutting down") -> None:
        self._steps.stop(why)

    def cpu_ns(self) -> int | None:
        return self._steps.call(_child_cpu_ns)

    def sync(self) -> None:
        due, at, made, marks = self._steps.call(_fetch)
        self._robot.due, self._robot.at = due, at
        self._robot.steps_made = made
        self.dispatcher.marks = marks


class _AsyncioStepper:
    """The baseline: the same dispatcher, woken by ``loop.call_at`` per due step."""

    def __init__(self, arm: ArmSpec, robot: _RecordingRobot) -> None:
        self._loop = asyncio.get_running_loop()
        self.dispatcher = _MarkingDispatcher(arm, robot, time.monotonic_ns())
        self._handle: asyncio.TimerHandle | None = None
        self._when: int | None = None

    def submit(self, line: bytes | str | Overlong) -> Reply:
        reply = self.dispatcher.command(line, time.monotonic_ns())
        self._plan()
        return reply

    def call(self, function: Callable[[StepDispatcher, int], T]) -> T:
        now = time.monotonic_ns()
        self.dispatcher.poll(now)
        return function(self.dispatcher, now)

    def stop(self, why: str = "shutting down") -> None:
        if self._handle is not None:
            self._handle.cancel()
        self.dispatcher.halt(time.monotonic_ns(), why)

    def cpu_ns(self) -> int | None:
        return None

    def sync(self) -> None:
        """The robot and the marks are here already."""

    def _tick(self) -> None:
        self._handle = None
        self._when = None
        self.dispatcher.poll(time.monotonic_ns())
        self._plan()

    def _plan(self) -> None:
        wake = self.dispatcher.next_wake_ns()
        if wake == self._when:
            return
        if self._handle is not None:
            self._handle.cancel()
        self._when = wake
        # loop.time() is time.monotonic(): the same clock as monotonic_ns.
        self._handle = None if wake is None else self._loop.call_at(wake / 1e9, self._tick)


Backend = _Thread | _Process | _AsyncioStepper


class _Direct:
    """Lines answered by a dispatcher on the event loop, with no motion: the
    server's work for ``I!!`` without any step clock (for the floor rows)."""

    def __init__(self, robot: _RecordingRobot) -> None:
        self.dispatcher = _MarkingDispatcher(DEFAULT_ARM, robot, time.monotonic_ns())

    def submit(self, line: bytes | str | Overlong) -> Reply:
        return self.dispatcher.command(line, time.monotonic_ns())


class _Timed:
    """Wraps a backend: when each motion and cancel line was read and answered."""

    def __init__(self, inner: Backend) -> None:
        self.inner = inner
        self.events: list[tuple[str, int, int]] = []  # (line, read_ns, replied_ns)
        self._motion = MOTION.encode()
        self._cancel = CANCEL.encode()

    def submit(self, line: bytes | str | Overlong) -> Reply:
        read = time.monotonic_ns()
        reply = self.inner.submit(line)
        if line in (self._cancel, self._motion):
            assert isinstance(line, bytes)
            self.events.append((line.decode(), read, time.monotonic_ns()))
        return reply


def _start_backend(kind: str, robot: _RecordingRobot, timing: dict[str, Any]) -> Backend:
    if kind == "thread":
        thread = _Thread(DEFAULT_ARM, robot, TimingSettings(**timing))
        thread.start()
        return thread
    if kind == "process":
        process = _Process(robot, TimingSettings(**timing))
        process.start()
        return process
    return _AsyncioStepper(DEFAULT_ARM, robot)


def _mode(backend: Backend) -> str:
    if isinstance(backend, _Thread | _Process):
        return str(backend.mode.value)
    return "asyncio event loop"


async def _client(mode: str, port: int, *args: str) -> asyncio.subprocess.Process:
    return await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "bench._load",
        mode,
        "127.0.0.1",
        str(port),
        *args,
        stdin=asyncio.subprocess.PIPE,
        stdout=asyncio.subprocess.PIPE,
        cwd=ROOT,
        limit=1 << 28,  # the bare loop prints every step on one line
    )


async def _result(process: asyncio.subprocess.Process) -> dict[str, Any]:
    assert process.stdout is not None
    line = await process.stdout.readline()
    await process.wait()
    if not line:
        raise RuntimeError(f"client process ended with status {process.returncode}, no result")
    result: dict[str, Any] = json.loads(line)
    return result


def _process_cpu_ns() -> int:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return round((usage.ru_utime + usage.ru_stime) * 1e9)


def _steps(robot: _RecordingRobot) -> list[tuple[int, int]]:
    return list(zip(robot.due, robot.at, strict=True))


class _Watchdogs:
    """One ``bench._load stalls`` process per CPU: when the machine ran nothing of ours."""

    def __init__(self) -> None:
        self._processes: list[asyncio.subprocess.Process] = []

    async def start(self) -> None:
        for cpu in sorted(os.sched_getaffinity(0)):
            process = await _client("stalls", 0, "--cpu", str(cpu))
            assert process.stdout is not None
            if await process.stdout.readline() != b"ready\n":
                raise RuntimeError("a watchdog did not start")
            self._processes.append(process)

    async def stop(self) -> list[list[int]]:
        gaps: list[list[int]] = []
        for process in self._processes:
            assert process.stdin is not None
            process.stdin.close()
            gaps.extend((await _result(process))["gaps"])
        return gaps


async def _serving(kind: str, timing: dict[str, Any]) -> tuple[_RecordingRobot, Backend, TcpServer]:
    robot = _RecordingRobot()
    backend = _start_backend(kind, robot, timing)
    server = TcpServer(backend, ServerSettings(port=0, max_clients=FLOOD_CLIENTS + 8))
    await server.start()
    return robot, backend, server


async def _flood(port: int, rate: float) -> asyncio.subprocess.Process:
    flood = await _client(
        "flood",
        port,
        "--clients",
        str(FLOOD_CLIENTS),
        "--depth",
        str(FLOOD_DEPTH),
        "--rate",
        str(rate),
    )
    assert flood.stdout is not None
    if await flood.stdout.readline() != b"ready\n":
        raise RuntimeError("the flood clients did not start")
    await asyncio.sleep(FLOOD_SETTLE_S)
    return flood


async def _step_halfstep(
    backend: Backend, robot: _RecordingRobot, seconds: float
) -> dict[str, Any]:
    """Six motors through ``backend`` for ``seconds``, then the cancel."""
    thread0 = backend.cpu_ns()
    backend.submit(MOTION)
    plan = backend.call(_plan)
    await asyncio.sleep(seconds)
    backend.submit(CANCEL)
    thread1 = backend.cpu_ns()
    backend.sync()
    cancel_ns = next(now for text, now in reversed(backend.dispatcher.marks) if text == CANCEL)
    return {
        "steps": _steps(robot),
        "expected": sum(run.steps_until(cancel_ns) for run in plan if run is not None),
        "delivered": robot.steps_made,
        "thread_cpu_ns": None if thread0 is None or thread1 is None else thread1 - thread0,
    }


async def _step_bare(kind: str, seconds: float, spin_us: int) -> dict[str, Any]:
    """The same schedule by ``bench._load.bare_steps``: a thread here, or a process."""
    if kind == "bare-thread":
        found: dict[str, Any] = {}
        worker = threading.Thread(
            target=lambda: found.update(bare_steps(seconds, spin_us)), name="bare-steps"
        )
        worker.start()
        while worker.is_alive():
            await asyncio.sleep(0.05)
    else:
        process = await _client("bare", 0, "--seconds", str(seconds), "--spin-us", str(spin_us))
        assert process.stdout is not None
        await process.stdout.readline()  # ready
        found = await _result(process)
    return {
        "steps": list(zip(found["due"], found["at"], strict=True)),
        "expected": found["expected"],
        "delivered": len(found["due"]),
        "thread_cpu_ns": found["cpu_ns"],
        "mode": "SCHED_FIFO" if found["fifo"] else "normal scheduling",
    }


async def _lateness(
    kind: str, load: bool, seconds: float, timing: dict[str, Any], rate: float = 0.0
) -> dict[str, Any]:
    robot = _RecordingRobot()
    backend: Backend | _Direct
    if kind.startswith("bare"):
        backend = _Direct(robot)
        sys.setswitchinterval(TimingSettings(**timing).switch_interval_us / 1e6)
    else:
        backend = _start_backend(kind, robot, timing)
    server = TcpServer(backend, ServerSettings(port=0, max_clients=FLOOD_CLIENTS + 8))
    await server.start()
    flood = await _flood(server.address[1], rate) if load else None
    watchdogs = _Watchdogs()
    await watchdogs.start()
    wall0, cpu0 = time.monotonic_ns(), _process_cpu_ns()
    if isinstance(backend, _Direct):
        result = await _step_bare(kind, seconds, TimingSettings(**timing).spin_us)
    else:
        result = await _step_halfstep(backend, robot, seconds)
        result["mode"] = _mode(backend)
    wall, cpu = time.monotonic_ns() - wall0, _process_cpu_ns() - cpu0
    result["gaps"] = await watchdogs.stop()
    result["flood"] = None
    if flood is not None:
        assert flood.stdin is not None
        flood.stdin.close()
        result["flood"] = await _result(flood)
    thread_cpu = result.pop("thread_cpu_ns")
    if kind in {"bare-process", "process"}:
        cpu += thread_cpu  # the step process's CPU is the backend's too
    result["cpu"] = cpu / wall
    result["thread_cpu"] = None if thread_cpu is None else thread_cpu / wall
    result["wall_ns"] = wall
    if not isinstance(backend, _Direct):
        backend.stop()
    await server.close()
    return result


async def _round_trips(
    kind: str, requests: int, warmup: int, timing: dict[str, Any]
) -> dict[str, Any]:
    robot, backend, server = await _serving(kind, timing)
    watchdogs = _Watchdogs()
    await watchdogs.start()
    backend.submit(MOTION)
    probe = await _client(
        "rtt", server.address[1], "--requests", str(requests), "--warmup", str(warmup)
    )
    result = await _result(probe)
    backend.submit(CANCEL)
    backend.sync()
    result["gaps"] = await watchdogs.stop()
    result["steps"] = _steps(robot)
    result["mode"] = _mode(backend)
    backend.stop()
    await server.close()
    return result


async def _cancel_latency(kind: str, cycles: int, timing: dict[str, Any]) -> dict[str, Any]:
    robot = _RecordingRobot()
    backend = _start_backend(kind, robot, timing)
    timed = _Timed(backend)
    server = TcpServer(timed, ServerSettings(port=0))
    await server.start()
    watchdogs = _Watchdogs()
    await watchdogs.start()
    probe = await _client(
        "cancels",
        server.address[1],
        "--cycles",
        str(cycles),
        "--motion",
        MOTION,
        "--cancel",
        CANCEL,
    )
    await _result(probe)
    gaps = await watchdogs.stop()
    backend.sync()
    backend.stop()
    await server.close()
    motions = [event for event in timed.events if event[0] == MOTION]
    cancels = [event for event in timed.events if event[0] == CANCEL]
    applied = [now for text, now in backend.dispatcher.marks if text == CANCEL]
    arrivals, dues = robot.at, robot.due
    found = []  # (read_ns, last arrival or None, replied_ns)
    after_cancel = 0  # steps due after the cancel's time that still arrived
    for i, (_, read_ns, replied_ns) in enumerate(cancels):
        end = motions[i + 1][1] if i + 1 < len(motions) else sys.maxsize
        first = bisect.bisect_left(arrivals, motions[i][1])
        last = bisect.bisect_left(arrivals, end) - 1
        found.append((read_ns, arrivals[last] if last >= first else None, replied_ns))
        after_cancel += sum(1 for k in range(first, last + 1) if dues[k] > applied[i])
    return {
        "mode": _mode(backend),
        "cancels": found,
        "after_cancel": after_cancel,
        "steps": robot.steps_made,
        "gaps": gaps,
    }


class _Answer:
    """A backend that answers every line ``OK`` at once."""

    def submit(self, line: bytes | str | Overlong) -> Reply:
        return OK


async def _idle_server() -> dict[str, Any]:
    server = TcpServer(_Answer(), ServerSettings(port=0))
    await server.start()
    print("ready", flush=True)
    loop = asyncio.get_running_loop()
    await loop.run_in_executor(None, sys.stdin.read)
    await server.close()
    return {}


CHILDREN: dict[str, Callable[..., Any]] = {
    "lateness": _lateness,
    "round_trips": _round_trips,
    "cancel_latency": _cancel_latency,
    "idle_server": _idle_server,
}


def _child(name: str, arguments: str) -> None:
    logging.disable(logging.WARNING)  # "all motors stopped" at each end of a run
    result = asyncio.run(CHILDREN[name](**json.loads(arguments)))
    print(json.dumps(result), flush=True)


# -- the orchestrator ---------------------------------------------------------


def _in_child(name: str, **arguments: Any) -> dict[str, Any]:
    """Run ``name`` in a fresh process of its own; return what it found."""
    done = subprocess.run(
        [sys.executable, "-m", "bench.realtime", "--child", name, json.dumps(arguments)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        check=True,
    )
    result: dict[str, Any] = json.loads(done.stdout.splitlines()[-1])
    return result


class Stalls:
    """The times the watchdogs saw the machine run nothing of ours (merged)."""

    # A step due this soon after a stall ends still waits for the steps the
    # stall held up: it is counted as hit by it.
    RECOVERY_NS = 1_000_000

    def __init__(self, gaps: Sequence[Sequence[int]]) -> None:
        merged: list[list[int]] = []
        for start, end in sorted(gaps):
            if merged and start <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], end)
            else:
                merged.append([start, end])
        self.windows = merged
        self._starts = [start for start, _ in merged]

    @property
    def total_ns(self) -> int:
        return sum(end - start for start, end in self.windows)

    @property
    def longest_ns(self) -> int:
        return max((end - start for start, end in self.windows), default=0)

    def hits(self, low: int, high: int) -> bool:
        """Whether ``[low, high]`` overlaps a stall (or its recovery)."""
        i = bisect.bisect_left(self._starts, high)  # windows starting before high
        return any(self.windows[k][1] + self.RECOVERY_NS > low for k in range(max(0, i - 2), i))

    def within(self, low: int, high: int) -> Stalls:
        """The stalls between ``low`` and ``high``, cut to them."""
        return Stalls(
            [
                (max(start, low), min(end, high))
                for start, end in self.windows
                if start < high and end > low
            ]
        )


def _pct(ordered: Sequence[int], q: float) -> int:
    """The nearest-rank ``q``-quantile of sorted values."""
    if not ordered:
        return 0
    return ordered[min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))]


def _stats(values: Sequence[int]) -> dict[str, int]:
    ordered = sorted(values)
    return {
        "n": len(ordered),
        "p50": _pct(ordered, 0.50),
        "p99": _pct(ordered, 0.99),
        "p999": _pct(ordered, 0.999),
        "max": ordered[-1] if ordered else 0,
    }


def _verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def _late(steps: Sequence[Sequence[int]], stalls: Stalls | None = None) -> list[int]:
    """Lateness of each step; with ``stalls``, of those clear of every stall."""
    return [at - due for due, at in steps if stalls is None or not stalls.hits(due, at)]


def _u(ns: float) -> str:
    """Microseconds, with a decimal only where it means something."""
    us = ns / 1000
    return f"{us:.1f}" if us < 100 else f"{us:,.0f}"


def _lateness_section(
    seconds: float, timing: dict[str, Any], floors: bool, rate: float
) -> dict[str, Any]:
    heading(
        f"1. Step lateness, us: 6 motors at ~1 kHz (periods {', '.join(PERIODS)} ms), "
        f"{seconds:g} s a row ({seconds / 2:g} s for the floors)"
    )
    print(
        f"  {'':<36}{'------------ all steps ------------':>36} |"
        f"{'-- clear of machine stalls --':>31} |"
    )
    print(
        f"  {'':<36}{'p50':>7}{'p99':>8}{'p99.9':>8}{'max':>8}{'lost':>5} |"
        f"{'p50':>7}{'p99':>8}{'p99.9':>8}{'max':>8} |{'CPU':>5}{'step':>5}{'stall':>6}"
        f"{'I!!/s':>8}"
    )
    figures: dict[str, Any] = {}
    for load in (False, True):
        paced = f", at most {rate:,.0f} a second in all" if rate > 0 else ""
        print(f"  {f'50 clients flooding I!!{paced}' if load else 'idle'}")
        for kind, name in (LATENESS_KINDS if floors else KINDS).items():
            # The floors are references, not the subject: half as long.
            length = seconds / 2 if kind.startswith("bare") else seconds
            found = _in_child(
                "lateness", kind=kind, load=load, seconds=length, timing=timing, rate=rate
            )
            stalls = Stalls(found["gaps"])
            every = _stats(_late(found["steps"]))
            clear = _stats(_late(found["steps"], stalls))
            lost = found["expected"] - found["delivered"]
            thread_cpu = found["thread_cpu"]
            flood = found["flood"]
            print(
                f"    {name:<34}{_u(every['p50']):>7}{_u(every['p99']):>8}{_u(every['p999']):>8}"
                f"{_u(every['max']):>8}{lost:>5} |{_u(clear['p50']):>7}{_u(clear['p99']):>8}"
                f"{_u(clear['p999']):>8}{_u(clear['max']):>8} |{found['cpu']:>5.0%}"
                f"{'-' if thread_cpu is None else format(thread_cpu, '.0%'):>5}"
                f"{stalls.total_ns / found['wall_ns']:>6.1%}"
                f"{'' if flood is None else format(flood['replies'] / flood['seconds'], ',.0f'):>8}"
            )
            figures[f"{kind}-{'load' if load else 'idle'}"] = {
                "every": every,
                "clear": clear,
                "lost": lost,
                "mode": found["mode"],
                "stalls": stalls,
            }
    print(
        "  lost: steps due by the cancel (from the plan) minus steps delivered. CPU: the server\n"
        "  process, % of one core (for the step process and the own-process floor, with their\n"
        "  child); step: the step loop alone (the thread, or the child). stall: time the\n"
        "  per-CPU watchdogs saw the machine run nothing of ours for over 3 ms; 'clear'\n"
        "  leaves out steps whose due-to-arrival span\n"
        f"  overlaps a stall or the {Stalls.RECOVERY_NS // 1_000_000} ms after it. "
        "I!!/s: replies the flooding clients got."
    )
    for clock in CLOCKS:
        for load, target in ((False, TARGET_P99_IDLE_NS), (True, TARGET_P99_LOAD_NS)):
            which = "load" if load else "idle"
            ours, base = figures[f"{clock}-{which}"], figures[f"asyncio-{which}"]
            for part in ("every", "clear"):
                ratio = base[part]["p99"] / max(1, ours[part]["p99"])
                ok = ours[part]["p99"] <= target and ours["lost"] == 0
                print(
                    f"  {KINDS[clock]}, {which}, "
                    f"{'all steps' if part == 'every' else 'clear of stalls'}: "
                    f"baseline p99 / ours = {ratio:.1f}x; "
                    f"target p99 <= {human_ns(target)}, no step lost: {_verdict(ok)}"
                )
    for clock in CLOCKS:
        print(f"  ({KINDS[clock]} timing: {figures[f'{clock}-idle']['mode']})")
    if not floors:
        print("  (the floor rows are left out with --quick)")
    return figures


def _four(stats: dict[str, int]) -> str:
    return f"{_u(stats['p50']):>7}{_u(stats['p99']):>8}{_u(stats['p999']):>8}{_u(stats['max']):>8}"


_FOUR = f"{'p50':>7}{'p99':>8}{'p99.9':>8}{'max':>8}"


def _round_trip_section(requests: int, timing: dict[str, Any]) -> None:
    heading(f"2. I!! round trip while 6 motors step, us: {requests:,} requests, one at a time")
    print(f"  {'':<36}{'--------- all ---------':>31} |{'--- clear of stalls ---':>31} |")
    print(f"  {'':<36}{_FOUR} |{_FOUR} |{'stall':>6}{'step p99':>9}")
    p99 = {}
    for kind, name in KINDS.items():
        found = _in_child("round_trips", kind=kind, requests=requests, warmup=200, timing=timing)
        pairs = list(zip(found["start_ns"], found["rtt_ns"], strict=True))
        low, high = pairs[0][0], pairs[-1][0] + pairs[-1][1]
        stalls = Stalls(found["gaps"]).within(low, high)
        every = _stats([rtt for _, rtt in pairs])
        clear = _stats([rtt for start, rtt in pairs if not stalls.hits(start, start + rtt)])
        late = _stats(_late(found["steps"], stalls))
        p99[kind] = (every["p99"], clear["p99"])
        print(
            f"    {name:<34}{_four(every)} |{_four(clear)} |"
            f"{stalls.total_ns / (high - low):>6.1%}{_u(late['p99']):>9}"
        )
    print(
        "  client in another process, blocking socket, TCP_NODELAY; send to reply received.\n"
        "  stall: share of the probe's time the machine stalled; step p99: lateness of the\n"
        "  steps meanwhile, clear of stalls."
    )
    for clock in CLOCKS:
        for i, part in enumerate(("all requests", "clear of stalls")):
            ratio = p99[clock][i] / max(1, p99["asyncio"][i])
            ok = p99[clock][i] <= TARGET_RTT_P99_NS
            print(
                f"  {KINDS[clock]}, {part}: p99 / baseline p99 = {ratio:.2f}x; "
                f"target p99 <= {human_ns(TARGET_RTT_P99_NS)}: {_verdict(ok)}"
            )


def _cancel_section(cycles: int, timing: dict[str, Any]) -> None:
    heading(f"3. Cancel to last step, us: {cycles} cancels of 6 stepping motors")
    print(f"  {'':<36}{'--------- all ---------':>31} |{'--- clear of stalls ---':>31} |")
    print(f"  {'':<36}{_FOUR} |{_FOUR} |{'reply p99':>10}{'after':>6}")
    p99 = {}
    for kind, name in KINDS.items():
        found = _in_child("cancel_latency", kind=kind, cycles=cycles, timing=timing)
        stalls = Stalls(found["gaps"])
        rows = [
            (read, 0 if last is None else max(0, last - read), replied)
            for read, last, replied in found["cancels"]
        ]
        every = _stats([latency for _, latency, _ in rows])
        clear_rows = [row for row in rows if not stalls.hits(row[0], max(row[0] + row[1], row[2]))]
        clear = _stats([latency for _, latency, _ in clear_rows])
        reply = _stats([replied - read for read, _, replied in clear_rows])
        p99[kind] = (every["p99"], clear["p99"])
        print(
            f"    {name:<34}{_four(every)} |{_four(clear)} |"
            f"{_u(reply['p99']):>10}{found['after_cancel']:>6}"
        )
    print(
        "  from the server's call of submit for the cancel line to the arrival of the last\n"
        "  step at the robot (0 when it had arrived before). reply p99: that submit call,\n"
        "  clear of stalls. after: steps due after the cancel's instant that still arrived."
    )
    for clock in CLOCKS:
        for i, part in enumerate(("all cancels", "clear of stalls")):
            ok = p99[clock][i] <= TARGET_CANCEL_P99_NS
            print(
                f"  {KINDS[clock]}, {part}: target p99 <= {human_ns(TARGET_CANCEL_P99_NS)}: "
                f"{_verdict(ok)}"
            )


def _task_cpu_ns(pid: int) -> int:
    """CPU time of every thread of ``pid`` so far (``/proc/PID/task/*/schedstat``)."""
    total = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError, ValueError, IndexError):  # the thread ended
            total += int((task / "schedstat").read_text().split()[0])
    return total


def _wait_for(stream: Any, marker: str) -> str:
    while True:
        line = stream.readline()
        if not line:
            raise RuntimeError(f"process ended before printing {marker!r}")
        if marker in line:
            return str(line)


def _children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            with contextlib.suppress(OSError, ValueError, IndexError):
                # the fields after the command's closing parenthesis: state, ppid, ...
                if int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    found.append(int(entry.name))
    return found


def _tree_cpu_ns(pid: int) -> int:
    """CPU time of ``pid`` and of its children (the step process, for one)."""
    return _task_cpu_ns(pid) + sum(_task_cpu_ns(child) for child in _children(pid))


def _idle_section(seconds: float) -> None:
    heading(f"4. Idle CPU, no motion, no client, {seconds:g} s (all measured at once)")
    command = [sys.executable, "-m", "halfstep", "serve", "--port", "0", "--http-port", "0"]
    serves = {
        clock: subprocess.Popen(
            [*command, "--step-clock", clock],
            cwd=ROOT,
            stderr=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            text=True,
        )
        for clock in CLOCKS
    }
    base = subprocess.Popen(
        [sys.executable, "-m", "bench.realtime", "--child", "idle_server", "{}"],
        cwd=ROOT,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    everyone = [*serves.values(), base]
    try:
        started = {clock: _wait_for(p.stderr, "serving on") for clock, p in serves.items()}
        _wait_for(base.stdout, "ready")
        time.sleep(0.5)
        wall0 = time.monotonic_ns()
        cpu0 = {p.pid: _tree_cpu_ns(p.pid) for p in everyone}
        time.sleep(seconds)
        wall = time.monotonic_ns() - wall0
        share = {p.pid: (_tree_cpu_ns(p.pid) - cpu0[p.pid]) / wall for p in everyone}
    finally:
        for serve in serves.values():
            serve.terminate()
        assert base.stdin is not None
        base.stdin.close()
        for process in everyone:
            process.wait(10)
    for clock, serve in serves.items():
        name = f"halfstep serve --step-clock {clock}"
        print(f"  {name:<44} {share[serve.pid]:8.3%} of a core")
    print(f"  {'asyncio TcpServer, no step clock (baseline)':<44} {share[base.pid]:8.3%} of a core")
    for clock in CLOCKS:
        timing = started[clock].split("timing: ", 1)[-1].split(";")[0]
        print(f"  ({timing}; with its children)")
        ok = share[serves[clock].pid] <= TARGET_IDLE_CPU
        print(f"  {KINDS[clock]}: target <= {TARGET_IDLE_CPU:.0%} of a core: {_verdict(ok)}")


def describe_machine() -> str:
    return (
        f"{os.cpu_count()} CPUs (nproc {len(os.sched_getaffinity(0))}), "
        f"Linux {platform.release()}, Python {platform.python_version()}, "
        f"uid {os.getuid()}, load average {os.getloadavg()[0]:.2f}"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m bench.realtime", description="Real-time benchmarks of halfstep serve."
    )
    parser.add_argument(
        "--seconds", type=float, help="length of each lateness run and of the idle CPU run"
    )
    parser.add_argument(
        "--quick", action="store_true", help="short runs, no floor rows (about 25 s in all)"
    )
    parser.add_argument(
        "--flood-rate",
        type=float,
        default=0.0,
        metavar="R",
        help="cap the flooding clients at R I!! a second in all (default: as fast as they can)",
    )
    parser.add_argument("--spin-us", type=int, help="TimingSettings.spin_us (default 60)")
    parser.add_argument(
        "--switch-interval-us", type=int, help="TimingSettings.switch_interval_us (default 100)"
    )
    parser.add_argument(
        "--realtime", choices=("auto", "fifo", "off"), help="TimingSettings.realtime (auto)"
    )
    parser.add_argument("--child", nargs=2, metavar=("NAME", "JSON"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child is not None:
        _child(*args.child)
        return
    seconds = args.seconds if args.seconds is not None else (2.0 if args.quick else 10.0)
    requests = 1_000 if args.quick else 3_000
    cycles = 100 if args.quick else 300
    start = time.monotonic()
    heading("Real-time backend")
    print(f"  {describe_machine()}")
    timing = {
        key: value
        for key, value in (
            ("spin_us", args.spin_us),
            ("switch_interval_us", args.switch_interval_us),
            ("realtime", args.realtime),
        )
        if value is not None
    }
    if timing:
        print(f"  step clock timing changed from the defaults: {timing}")
    sections: list[Callable[[], object]] = [
        lambda: _lateness_section(seconds, timing, not args.quick, args.flood_rate),
        lambda: _round_trip_section(requests, timing),
        lambda: _cancel_section(cycles, timing),
        lambda: _idle_section(seconds),
    ]
    for section in sections:
        began = time.monotonic()
        section()
        print(f"  ({time.monotonic() - began:.1f} s)")
    print(f"\nreal-time benchmarks: {time.monotonic() - start:.1f} s")


if __name__ == "__main__":
    main()
