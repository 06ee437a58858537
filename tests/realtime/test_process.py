"""The step process for real: a child that runs the robot from the plan.

Noisy 2-core VM: bounds are generous, and what is asserted exactly is what
the clock does not decide (the counters against the positions the robot
really reached, read from a journal the child's robot writes). Lateness and
round trips are measured in bench/, not here.
"""

from __future__ import annotations

import asyncio
import logging
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from collections.abc import Awaitable, Callable
from decimal import Decimal
from pathlib import Path

import pytest

from halfstep.config import TimingSettings, parse_config
from halfstep.engine.plan import Halt, Run, RunStarted
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec
from halfstep.protocol.model import Motor
from halfstep.protocol.replies import OK, Counters, Error, Reply
from halfstep.realtime import CLOCK_STOPPED, RobotRecipe, StepClock, StepProcess, TimingMode
from halfstep.realtime import child as child_module
from halfstep.realtime.child import Child, Job, Outbox
from halfstep.realtime.host import Done, RobotHost
from halfstep.realtime.process import DEFAULT_TIMING, TERM_GRACE_S
from halfstep.realtime.wire import FrameReader, frame
from halfstep.robots import RobotError, SimRobot, StepTimer

from .robots import (
    journal_robot,
    last_positions,
    read_journal,
    refusing_robot,
    steps_in_journal,
)

DEADLINE_S = 15.0  # for what takes well under a second on an idle machine
TIMING = TimingSettings(realtime="off")


def run(test: Callable[[], Awaitable[None]]) -> None:
    asyncio.run(asyncio.wait_for(test(), 60))


async def answer(clock: StepClock, line: str) -> Reply:
    reply = clock.submit(line)
    clock.flush()
    return await reply if isinstance(reply, asyncio.Future) else reply


async def wait_for(predicate: Callable[[], bool], what: str, timeout_s: float = DEADLINE_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"waited {timeout_s} s for {what}")
        await asyncio.sleep(0.005)


def moving(clock: StepClock) -> bool:
    return clock.call(lambda planner, now: any(r is not None for r in planner.engine.plan()))


def started(factory: object, arm: ArmSpec = DEFAULT_ARM) -> tuple[StepProcess, StepClock]:
    process = StepProcess(factory, TIMING)  # type: ignore[arg-type]
    process.start()
    return process, StepClock(arm, process)


def fast_arm(interval: str) -> ArmSpec:
    data = {"motor": {str(m): {"interval": Decimal(interval)} for m in range(6)}}
    return parse_config(data, "test").arm


def test_runs_are_made_in_the_child_and_the_counters_are_its_positions(tmp_path: Path) -> None:
    journal = str(tmp_path / "journal")
    process, clock = started(journal_robot(journal))
    assert process.hello.robot == "sim"
    assert process.hello.mode is TimingMode.NORMAL

    async def test() -> None:
        clock.start()
        assert await answer(clock, "C!W!0,R,H,20,1|1,L,H,10,2|2,R,U,0,1") == OK
        await asyncio.sleep(0.05)
        assert await answer(clock, "M!W!2,N,H,0,1") == OK
        await wait_for(lambda: not moving(clock), "the moves to end")
        await asyncio.sleep(0.05)  # the engine is one lead ahead of the motors
        reply = await answer(clock, "I!!")
        await clock.close("test over")
        assert isinstance(reply, Counters)
        assert reply.values[:2] == (20, -10)
        assert last_positions(journal) == list(reply.values)
        # (A stall of the machine may shift motor 2's endless run, which then
        # makes fewer steps by its cut than planned: the counter is corrected
        # to them, so the counters are the journal's positions either way.)

    run(test)
    assert not _alive(process.pid)


def test_a_reinit_reply_waits_for_the_child(tmp_path: Path) -> None:
    journal = str(tmp_path / "journal")
    _, clock = started(journal_robot(journal, fail_reinit="bus timeout"))

    async def test() -> None:
        clock.start()
        pending = clock.submit("R!!")
        assert isinstance(pending, asyncio.Future)
        assert await pending == Error("re-init failed: bus timeout")
        assert clock.session.fault == "re-init failed: bus timeout"
        reply = await answer(clock, "C!W!0,R,H,1,1")
        assert isinstance(reply, Error)
        assert reply.message.startswith("robot fault: re-init failed: bus timeout")
        assert await answer(clock, "I!!") == Counters((0,) * 6)  # still answered
        await clock.close("test over")

    run(test)


def test_a_fault_in_the_child_stops_everything_and_r_recovers(tmp_path: Path) -> None:
    journal = str(tmp_path / "journal")
    _, clock = started(journal_robot(journal, fail_at_step=5))

    async def test() -> None:
        clock.start()
        assert await answer(clock, "C!W!0,R,U,0,1|1,R,U,0,1") == OK
        await wait_for(lambda: clock.session.fault is not None, "the fault")
        assert clock.session.fault == "the driver board stopped answering"
        await wait_for(lambda: sum(clock.session.engine.counters()) == 5, "corrected counters")
        assert not moving(clock)
        assert isinstance(await answer(clock, "C!W!0,R,H,1,1"), Error)
        assert await answer(clock, "R!!") == OK
        assert await answer(clock, "C!W!0,R,H,3,1") == OK
        await wait_for(lambda: not moving(clock), "the move to end")
        await asyncio.sleep(0.05)  # the engine is one lead ahead of the motors
        values = (await answer(clock, "I!!")).values  # type: ignore[union-attr]
        await clock.close("test over")
        assert last_positions(journal) == list(values)

    run(test)


def test_a_killed_child_is_noticed_at_once(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    process, clock = started(journal_robot(str(tmp_path / "journal")))

    async def test() -> None:
        clock.start()
        assert await answer(clock, "C!W!0,R,U,0,1") == OK
        assert process.pid is not None
        await asyncio.sleep(0.2)  # a heartbeat or two: what it made so far
        os.kill(process.pid, signal.SIGKILL)
        await wait_for(lambda: clock.dead is not None, "the death to be noticed", 5)
        # Its jog counts what it last reported, uncertain by what it may have made since.
        marks = clock.session.uncertainty()
        assert set(marks) == {Motor.BASE}
        assert marks[Motor.BASE] is not None and marks[Motor.BASE] > 0
        assert await answer(clock, "I!!") == CLOCK_STOPPED
        assert await answer(clock, "R!!") == CLOCK_STOPPED
        await clock.close("test over")

    with caplog.at_level(logging.CRITICAL, logger="halfstep"):
        run(test)
    assert any("the step process stopped" in r.getMessage() for r in caplog.records)


def test_a_child_stopped_by_sigterm_alone_is_a_fault_said_once_its_grace_is_over(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """SIGTERM to the step process alone: it stops every motor and says so;
    the server refuses commands at once and, as no SIGTERM of its own came
    within ``TERM_GRACE_S``, logs the CRITICAL with the reason."""
    process, clock = started(journal_robot(str(tmp_path / "journal")))

    async def test() -> None:
        await jog_then_sigterm(process, clock)
        await wait_for(lambda: clock.dead is not None, "the stop to be noticed", 5)
        assert clock.dead == "it received SIGTERM"
        assert await answer(clock, "I!!") == CLOCK_STOPPED
        assert not _critical(caplog)  # not yet: the server's own SIGTERM may follow
        await wait_for(lambda: bool(_critical(caplog)), "the CRITICAL", 5)
        await clock.close("test over")

    with caplog.at_level(logging.DEBUG, logger="halfstep"):
        run(test)
    (said,) = _critical(caplog)
    assert "the step process stopped (it received SIGTERM)" in said
    assert "all motors stopped: SIGTERM received" in caplog.text  # the child's own line


def test_a_sigterm_to_the_whole_group_is_a_shutdown_not_a_fault(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """``systemctl stop`` and ``timeout`` send SIGTERM to the server and the
    step process alike: the child may stop first, and the server, shutting
    down a moment later, logs no CRITICAL for it (its socket's end closed, or
    a write to it failed: either way its last words say SIGTERM)."""
    process, clock = started(journal_robot(str(tmp_path / "journal")))

    async def test() -> None:
        await jog_then_sigterm(process, clock)
        await wait_for(lambda: clock.dead is not None, "the stop to be noticed", 5)
        await shut_down_on_sigterm(clock)

    with caplog.at_level(logging.DEBUG, logger="halfstep"):
        run(test)
    assert not _critical(caplog)
    assert "the step process is gone (it received SIGTERM)" in caplog.text
    assert not _alive(process.pid)


def test_a_write_to_a_child_stopped_by_sigterm_reads_its_last_words_first(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """The server's next write, not its reader, may be the first to find the
    child gone (a broken pipe): what the child said before it went (that it
    stopped on SIGTERM) is read first, so the reason and the log are the same."""
    process, clock = started(journal_robot(str(tmp_path / "journal")))

    async def test() -> None:
        await jog_then_sigterm(process, clock)
        gone_while_held(process)  # the event loop held: its reader sees nothing yet
        assert clock.dead is None
        clock.submit("C!W!1,R,D,10,1")  # a plan change to send: the write fails
        clock.flush()
        assert clock.dead == "it received SIGTERM"
        await shut_down_on_sigterm(clock)

    with caplog.at_level(logging.DEBUG, logger="halfstep"):
        run(test)
    assert not _critical(caplog)


def test_a_write_made_while_reading_the_childs_last_words_waits_for_the_rest(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The child's last reports (the runs its halt ended) come with its
    ``terminated``, then its end closes. Handling those reports brings the
    engine up to now, and the moves of a chain still due go out: that write
    fails (the child is gone) while the reader is still on its way to
    ``terminated``. The reason is still SIGTERM, the CRITICAL still waits out
    the grace, and the server's own SIGTERM just after it is a shutdown."""
    process, clock = started(journal_robot(str(tmp_path / "journal")))
    sent: list[object] = []
    original = process.send

    def send(changes: list[object]) -> None:
        sent.append(changes)
        original(changes)  # type: ignore[arg-type]

    monkeypatch.setattr(process, "send", send)

    async def test() -> None:
        clock.start()
        # Ten seconds of moves of 10 ms, each planned one lead ahead as it comes.
        assert await answer(clock, "C!W!0,R,H,10,1") == OK
        for _ in range(1000):
            assert await answer(clock, "A!W!0,R,H,10,1") == OK
        await asyncio.sleep(0.1)
        assert process.pid is not None
        os.kill(process.pid, signal.SIGTERM)
        gone_while_held(process)  # all it said, and its end, wait together
        time.sleep(0.1)  # and the next moves are due
        sent.clear()
        await wait_for(lambda: clock.dead is not None, "the stop to be noticed", 5)
        assert sent, "no plan change went out to find the child gone"
        assert clock.dead == "it received SIGTERM"
        await shut_down_on_sigterm(clock)

    with caplog.at_level(logging.DEBUG, logger="halfstep"):
        run(test)
    assert not _critical(caplog)
    assert "the step process is gone (it received SIGTERM)" in caplog.text


async def jog_then_sigterm(process: StepProcess, clock: StepClock) -> None:
    """Start the clock, jog the base, and send the step process SIGTERM."""
    clock.start()
    assert await answer(clock, "C!W!0,R,U,0,1") == OK
    assert process.pid is not None
    os.kill(process.pid, signal.SIGTERM)


def gone_while_held(process: StepProcess) -> None:
    """Wait, the event loop held (nothing read), until the child has exited."""
    deadline = time.monotonic() + DEADLINE_S
    while _alive(process.pid) and time.monotonic() < deadline:
        time.sleep(0.01)


async def shut_down_on_sigterm(clock: StepClock) -> None:
    """The server's own SIGTERM, as serve's handler takes it, and the grace after."""
    clock.halt("SIGTERM received")
    await clock.close("shutting down")
    await asyncio.sleep(2 * TERM_GRACE_S)


def _critical(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno >= logging.CRITICAL]


def test_a_hung_child_gets_clients_an_err_within_a_second(tmp_path: Path) -> None:
    process, clock = started(journal_robot(str(tmp_path / "journal")))

    async def test() -> None:
        clock.start()
        assert await answer(clock, "C!W!0,R,U,0,1") == OK
        assert process.pid is not None
        os.kill(process.pid, signal.SIGSTOP)
        stopped_at = time.monotonic()
        replies: list[Reply] = []
        while time.monotonic() - stopped_at < 3:
            replies.append(await answer(clock, "I!!"))  # never blocks the loop
            if replies[-1] == CLOCK_STOPPED:
                break
            await asyncio.sleep(0.01)
        took = time.monotonic() - stopped_at
        assert replies[-1] == CLOCK_STOPPED
        assert took < 1.0, f"{took:.2f} s"
        await clock.close("test over")

    run(test)
    assert not _alive(process.pid)


def test_a_frozen_child_is_counted_no_further_than_it_said_and_marked_uncertain(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Issue 22: while a frozen step process waited to be killed, I!! counted
    steps it did not make. Now, silent for 0.3 s, the plan stops and the
    counters go back to what it last reported; once it is killed, each
    moving motor is uncertain with a bound that holds the true count."""
    journal = str(tmp_path / "journal")
    process, clock = started(journal_robot(journal, log_steps=True))
    replies: list[tuple[int, ...]] = []

    async def test() -> None:
        clock.start()
        assert await answer(clock, "C!W!0,R,U,0,1|1,L,U,0,2") == OK
        await asyncio.sleep(0.3)
        assert process.pid is not None
        os.kill(process.pid, signal.SIGSTOP)
        stopped_at = time.monotonic()
        while time.monotonic() - stopped_at < 5:
            reply = await answer(clock, "I!!")
            if reply == CLOCK_STOPPED:
                break
            assert isinstance(reply, Counters)
            replies.append(reply.values)
            await asyncio.sleep(0.01)
        assert clock.dead is not None
        await clock.close("test over")

    with caplog.at_level(logging.WARNING, logger="halfstep"):
        run(test)
    made = steps_in_journal(journal)
    counters = clock.session.engine.counters()
    marks = clock.session.uncertainty()
    assert made[0] > 0 and made[1] < 0
    # The counters stopped running on before the kill: the last replies are
    # all the same, and are the counters left after it.
    assert len(set(replies[-5:])) == 1, replies[-8:]
    assert replies[-1] == counters
    for motor, true in enumerate(made[:2]):
        bound = marks[Motor(motor)]
        assert bound is not None
        counted = counters[motor]
        assert abs(counted) <= abs(true), "counted steps it did not make"
        assert abs(true - counted) <= bound, (
            f"motor {motor}: {true} not within {counted} +- {bound}"
        )
    assert set(marks) == {Motor.BASE, Motor.SHOULDER}
    assert any("position is uncertain" in r.getMessage() for r in caplog.records)


def test_a_slow_robot_runs_slower_never_in_bursts_and_the_counters_follow_it(
    tmp_path: Path,
) -> None:
    # 6 motors x 10,000 half-steps a second is within the declared limit, but
    # this robot takes 0.2 ms a step: it cannot keep up. No step is made in a
    # burst to catch up (decisions.md 3): its runs fall behind their plan, and
    # the stop ends them with the steps really made, which the counters count.
    journal = str(tmp_path / "journal")
    _, clock = started(journal_robot(journal, step_cost_s=0.0002), fast_arm("0.0001"))

    async def test() -> None:
        clock.start()
        assert await answer(clock, "C!W!A,R,U,0,1") == OK
        await asyncio.sleep(0.5)
        assert await answer(clock, "C!W!A,N,H,0,1") == OK
        await wait_for(lambda: not moving(clock), "every motor to stop")
        await wait_for(lambda: clock.session.unpaired == 0, "the driver's reports")
        values = (await answer(clock, "I!!")).values  # type: ignore[union-attr]
        assert clock.session.fault is None
        assert clock.corrections > 0  # the plan counted far more than was made
        assert 0 < sum(values) < 6 * 10_000 * 0.5 / 2
        await clock.close("test over")
        assert last_positions(journal) == list(values)

    run(test)


def test_too_fast_a_command_is_refused_before_anything_moves(tmp_path: Path) -> None:
    _, clock = started(journal_robot(str(tmp_path / "journal")), fast_arm("0.00001"))

    async def test() -> None:
        clock.start()
        reply = await answer(clock, "C!W!A,R,U,0,1")
        assert isinstance(reply, Error)
        assert "too fast: this would make 600,000 half-steps a second" in reply.message
        assert await answer(clock, "C!W!0,R,U,0,1") == OK  # 100,000 a second: at the limit
        assert await answer(clock, "I!!") != CLOCK_STOPPED
        await clock.close("test over")

    run(test)


_ORPHAN = """
import sys, time
sys.path[:0] = {path!r}
from halfstep.config import TimingSettings
from halfstep.engine.plan import Run
from halfstep.engine.plan import RunStarted
from halfstep.protocol.model import MOTORS
from halfstep.realtime import StepProcess
from realtime.robots import journal_robot

process = StepProcess(
    journal_robot({journal!r}, step_cost_s=0.0001), TimingSettings(realtime="off")
)
process.start()
now = time.monotonic_ns()
# Far more than it can do: the child is behind at once, and stays behind.
process.send([RunStarted(Run(i + 1, m, 1, now, 20_000, None)) for i, m in enumerate(MOTORS)])
print(process.pid, flush=True)
time.sleep(60)
"""


def test_the_child_stops_and_exits_when_its_server_is_killed_while_behind(
    tmp_path: Path,
) -> None:
    journal = str(tmp_path / "journal")
    script = _ORPHAN.format(path=sys.path, journal=journal)
    with subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(script)], stdout=subprocess.PIPE, text=True
    ) as parent:
        try:
            assert parent.stdout is not None
            child = int(parent.stdout.readline())
            time.sleep(0.5)  # behind by now
            parent.kill()
            parent.wait(DEADLINE_S)
            killed = time.monotonic()
            while _alive(child) and time.monotonic() - killed < 5:
                time.sleep(0.01)
            took = time.monotonic() - killed
        finally:
            parent.kill()
    assert not _alive(child)
    assert took < 1.0, f"the child outlived its server by {took:.2f} s"
    assert any(line.startswith("halt") for line in read_journal(journal))


def test_a_robot_that_will_not_open_fails_start() -> None:
    process = StepProcess(refusing_robot, TIMING)
    with pytest.raises(RobotError, match="cannot open /dev/gpiochip9: no such device"):
        process.start()
    assert not _alive(process.pid)


def test_an_unknown_driver_fails_start() -> None:
    process = StepProcess(RobotRecipe("nope"), TIMING)
    with pytest.raises(RobotError, match="no robot driver called 'nope'"):
        process.start()


def test_describe_says_the_timing_and_the_lead(tmp_path: Path) -> None:
    _, clock = started(journal_robot(str(tmp_path / "journal")))
    assert clock.describe() == "step process with normal scheduling, spin 60 us, lead 5 ms"
    run(lambda: clock.close("test over"))


def _alive(pid: int | None) -> bool:
    if pid is None:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as file:
            return file.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_the_child_reports_the_runs_a_halt_ended_before_it_exits() -> None:
    """A shutdown sends [Halt, cuts] then "halt"; both usually arrive in one read.

    The Done reports the Halt made are gathered in ``Child``'s reports and
    the "halt" branch returns without sending them, so the server never hears
    the real step counts (docs/server.md 3.2 promises the correction, at INFO,
    on a shutdown too).
    """
    ours, theirs = socket.socketpair()
    timer = StepTimer(SimRobot(record=True), work_clock_ns=lambda: 0)
    child = Child(
        theirs, Outbox(theirs), RobotHost(timer), Job(None, DEFAULT_TIMING, 0, 0), lambda: 0
    )  # type: ignore[arg-type]
    ms = 1_000_000
    run = Run(1, Motor.BASE, 1, ms, ms, None)
    ours.sendall(frame(("plan", [RunStarted(run)])))
    assert child.read()
    for k in range(1, 6):
        timer.poll(k * ms)  # five steps made, each on time
    ours.sendall(frame(("plan", [Halt()])) + frame(("halt", "shutting down")))
    assert not child.read()
    child.out.flush()
    ours.setblocking(False)
    messages = FrameReader().feed(ours.recv(1 << 20))
    ours.close()
    theirs.close()
    runs = [
        r
        for kind, *rest in messages
        if kind in ("reports", "halted")
        for report in rest[0]
        if isinstance(report, Done)
        for r in report.runs
    ]
    assert [(r.run_id, r.steps) for r in runs] == [(1, 5)]


def test_a_sigterm_just_after_hello_still_halts_says_so_and_closes_the_robot(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The server takes commands once it has the child's ``hello``; a SIGTERM
    from then on (``systemctl stop`` right after the start) is one to the step
    loop: every motor stopped, ``terminated`` said (else the server logs a
    CRITICAL for an ordinary stop), the robot closed."""
    ours, theirs = socket.socketpair()
    closed: list[bool] = []

    class Closing(SimRobot):
        def close(self) -> None:
            closed.append(True)
            super().close()

    child = Child(
        theirs,
        Outbox(theirs),
        RobotHost(StepTimer(Closing(record=True), work_clock_ns=lambda: 0)),
        Job(None, DEFAULT_TIMING, 0, 0),  # type: ignore[arg-type]
        lambda: 0,
    )

    def sigterm() -> None:  # what _on_sigterm raises, as the signal comes here
        raise child_module._Terminated

    monkeypatch.setattr(child_module.gc, "freeze", sigterm)
    child.run(TimingMode.NORMAL)
    ours.setblocking(False)
    kinds = [message[0] for message in FrameReader().feed(ours.recv(1 << 20))]
    ours.close()
    theirs.close()
    assert kinds[0] == "hello"
    assert kinds[-1] == "terminated"
    assert closed
