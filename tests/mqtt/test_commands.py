"""The bridge's commands as one client's conversation (src/halfstep/mqtt/commands.py).

No broker and no sockets: requests go in as paho would hand them over, the
replies come out through the callback, in an event loop of their own; the
backend is a fake step clock whose ``R!!`` answers when the test says.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any

import pytest

from halfstep.mqtt.commands import Commands, Request
from halfstep.protocol.lines import Overlong
from halfstep.protocol.model import Command
from halfstep.protocol.parser import MAX_LINE_BYTES, ProtocolError, parse
from halfstep.protocol.replies import OK, Counters, Error, Reply
from halfstep.server.scheduler import Scheduler

ZEROS = "OK 0:0 1:0 2:0 3:0 4:0 5:0"


@dataclass
class FakeClock:
    """The step clock as the conversation uses it; ``R!!`` answers on ``reinit_done``."""

    log: list[str] = field(default_factory=list)  # each line entered, and "flush"
    reinit: list[asyncio.Future[Reply]] = field(default_factory=list)

    def enter(
        self, line: bytes | str | Overlong
    ) -> tuple[Command | None, Reply | asyncio.Future[Reply]]:
        if isinstance(line, Overlong):
            self.log.append("<over-long>")
            return None, Error("the line is too long")
        assert isinstance(line, bytes)
        self.log.append(line.decode())
        if line == b"R!!":
            later: asyncio.Future[Reply] = asyncio.get_running_loop().create_future()
            self.reinit.append(later)
            return parse("R!!"), later
        try:
            command = parse(line.decode())
        except ProtocolError as error:
            return None, Error(str(error))
        return command, Counters((0,) * 6) if line == b"I!!" else OK

    def flush(self) -> None:
        self.log.append("flush")


@dataclass
class Bench:
    clock: FakeClock
    commands: Commands
    sent: list[tuple[Request, str]]

    def take(self, payload: bytes, response: str | None = None, tag: bytes | None = None) -> None:
        self.commands.take(Request(payload, response, tag))

    def replies(self) -> list[str]:
        return [text for _request, text in self.sent]


def within(test: Callable[[Bench], Coroutine[Any, Any, None]], **options: Any) -> Bench:
    """Run ``test`` in an event loop (the commands' turns come from a
    scheduler of their own, on it), then stop the commands."""
    sent: list[tuple[Request, str]] = []

    async def main() -> Bench:
        clock = FakeClock()
        bench = Bench(
            clock,
            Commands(clock, lambda r, t: sent.append((r, t)), clock_ns=lambda: 0, **options),
            sent,
        )
        try:
            await test(bench)
        finally:
            bench.commands.stop()
        return bench

    return asyncio.run(main())


async def settle() -> None:
    for _ in range(10):
        await asyncio.sleep(0)


def test_replies_go_in_order_each_to_its_request_and_each_turn_is_flushed_once() -> None:
    async def test(bench: Bench) -> None:
        bench.take(b"C!W!0,L,H,10,1", "a/replies", b"1")
        bench.take(b"I!!\n", "b/replies", b"2")  # one trailing newline, as a TCP line
        bench.take(b"I!!\r\n", None, b"3")
        await settle()

    bench = within(test)
    assert bench.replies() == ["OK", ZEROS, ZEROS]
    assert [(r.response_topic, r.correlation) for r, _ in bench.sent] == [
        ("a/replies", b"1"),
        ("b/replies", b"2"),
        (None, b"3"),
    ]
    # A client new to the scheduler has one line first (so it goes before
    # the busy ones), then a turn for the rest: one message of plan changes
    # a turn, not one a command.
    assert bench.clock.log == ["C!W!0,L,H,10,1", "flush", "I!!", "I!!", "flush"]
    assert bench.commands.answered == 3


def test_commands_behind_a_reinit_wait_for_its_reply() -> None:
    async def test(bench: Bench) -> None:
        bench.take(b"R!!")
        bench.take(b"I!!")
        await settle()
        assert bench.replies() == []
        assert bench.clock.log == ["R!!", "flush"]  # sent before waiting; I!! not entered
        bench.clock.reinit[0].set_result(OK)
        await settle()

    bench = within(test)
    assert bench.replies() == ["OK", ZEROS]
    assert bench.clock.log == ["R!!", "flush", "I!!", "flush"]


def test_what_cannot_run_is_answered_in_order_without_the_engine() -> None:
    async def test(bench: Bench) -> None:
        bench.take(b"I!!")
        bench.take(b"")
        bench.take(b"C!W!0,L,H,10,1", "replies/+")
        bench.take(b"I" * (MAX_LINE_BYTES + 1))
        bench.take(b"I!!")
        await settle()

    bench = within(test)
    replies = bench.replies()
    assert replies[0] == ZEROS
    assert replies[1] == "ERR empty message: send one command per message"
    assert replies[2].startswith("ERR the response topic has a wildcard")
    assert replies[3] == "ERR the line is too long"  # the engine's answer to an over-long line
    assert replies[4] == ZEROS
    # The move never ran (the first line was a turn of its own: see above).
    assert bench.clock.log == ["I!!", "flush", "<over-long>", "I!!", "flush"]


def test_past_max_pending_a_command_is_answered_at_once_and_never_run() -> None:
    async def test(bench: Bench) -> None:
        bench.take(b"R!!")  # holds the rest
        await settle()
        bench.take(b"I!!", tag=b"kept")
        bench.take(b"C!W!0,L,H,10,1", tag=b"dropped")
        assert [r.correlation for r, _ in bench.sent] == [b"dropped"]
        assert bench.replies()[0].startswith("ERR too many commands waiting over MQTT")
        bench.clock.reinit[0].set_result(OK)
        await settle()

    bench = within(test, max_pending=2)
    assert [r.correlation for r, _ in bench.sent] == [b"dropped", None, b"kept"]
    assert bench.clock.log == ["R!!", "flush", "I!!", "flush"]


def test_a_rejected_command_is_logged_as_a_tcp_clients_line_is(
    caplog: pytest.LogCaptureFixture,
) -> None:
    async def test(bench: Bench) -> None:
        bench.take(b"C!W!9,L,H,10,1")
        await settle()

    with caplog.at_level(logging.INFO, logger="halfstep.mqtt"):
        bench = within(test)
    assert bench.replies()[0].startswith("ERR ")
    rejected = [r.getMessage() for r in caplog.records if "rejected" in r.getMessage()]
    assert rejected == [f"mqtt: rejected 'C!W!9,L,H,10,1': {bench.replies()[0][4:]}"]


class Broken(FakeClock):
    """A step clock with a bug: ``X!!`` raises."""

    def enter(
        self, line: bytes | str | Overlong
    ) -> tuple[Command | None, Reply | asyncio.Future[Reply]]:
        if line == b"X!!":
            raise RuntimeError("a bug")
        return super().enter(line)


def test_a_failing_command_is_answered_and_the_ones_after_it_still_run(
    caplog: pytest.LogCaptureFixture,
) -> None:
    sent: list[tuple[Request, str]] = []

    async def main() -> list[str]:
        commands = Commands(Broken(), lambda r, t: sent.append((r, t)), clock_ns=lambda: 0)
        for payload in (b"I!!", b"X!!", b"I!!"):
            commands.take(Request(payload, None, None))
        await settle()
        commands.take(Request(b"I!!", None, b"later"))
        await settle()
        return [text for _request, text in sent]

    with caplog.at_level(logging.CRITICAL):
        replies = asyncio.run(main())
    failed = "ERR internal error; the command may not have run, and was dropped (see the log)"
    assert replies == [ZEROS, failed, failed, ZEROS]
    assert "a client's turn failed; dropping it" in caplog.text


def test_a_reinit_that_fails_answers_its_commands_and_the_later_ones_run(
    caplog: pytest.LogCaptureFixture,
) -> None:
    async def test(bench: Bench) -> None:
        bench.take(b"R!!")
        bench.take(b"I!!")
        await settle()
        bench.clock.reinit[0].set_exception(RuntimeError("the robot is gone"))
        await settle()
        bench.take(b"I!!", tag=b"later")
        await settle()

    with caplog.at_level(logging.CRITICAL, logger="halfstep.mqtt"):
        bench = within(test)
    failed = "ERR internal error; the command may not have run, and was dropped (see the log)"
    assert bench.replies() == [failed, failed, ZEROS]
    assert bench.sent[-1][0].correlation == b"later"
    assert "MQTT: an R!! failed" in caplog.text


def test_after_stop_no_command_is_entered_nor_answered() -> None:
    async def test(bench: Bench) -> None:
        bench.commands.stop()
        bench.take(b"I!!")
        await settle()

    bench = within(test)
    assert bench.replies() == []
    assert bench.clock.log == []


@dataclass
class Lone:
    """A TCP client as the scheduler sees it: one line, one turn."""

    turns: list[str]

    def turn(self, new: bool) -> bool:
        self.turns.append("tcp")
        return False

    def end_round(self) -> None:
        pass

    def abort(self) -> None:
        raise AssertionError("never aborted")

    def __hash__(self) -> int:
        return id(self)


def test_commands_take_turns_in_the_shared_scheduler_and_a_lone_line_goes_first() -> None:
    """serve's one Scheduler: a flood of MQTT commands is answered 16 to a
    turn, and a client that becomes ready meanwhile has its line answered
    before the flood's next turn, in the same round (docs/server.md 4)."""
    turns: list[str] = []
    calls: list[Callable[[], None]] = []
    sent: list[tuple[Request, str]] = []
    scheduler = Scheduler(clock_ns=lambda: 0, call_soon=calls.append)
    clock = FakeClock()

    def send(request: Request, text: str) -> None:
        sent.append((request, text))
        if len(sent) % 16 == 0:
            turns.append(f"mqtt {len(sent)}")

    commands = Commands(clock, send, clock_ns=lambda: 0, scheduler=scheduler)
    for _ in range(40):
        commands.take(Request(b"I!!", None, None))
    assert len(calls) == 1  # one round called, nothing answered yet
    assert sent == []
    lone = Lone(turns)
    # The first round: the flood's first line (new), then its turns; the
    # lone client, ready before the round runs, goes after that one line.
    scheduler.ready(lone)
    calls.pop()()
    assert len(sent) == 40
    assert turns[0] == "tcp"
    assert turns[1:] == ["mqtt 16", "mqtt 32"]
    assert [text for _, text in sent] == [ZEROS] * 40
    assert clock.log.count("I!!") == 40


def test_a_turn_that_fails_midway_sends_its_replies_so_far_then_the_errs_in_order(
    caplog: pytest.LogCaptureFixture,
) -> None:
    sent: list[tuple[Request, str]] = []

    async def main() -> None:
        commands = Commands(Broken(), lambda r, t: sent.append((r, t)), clock_ns=lambda: 0)
        for tag in (b"1", b"2", b"3", b"4", b"5"):
            payload = b"X!!" if tag == b"4" else b"I!!"
            commands.take(Request(payload, None, tag))
        await settle()

    with caplog.at_level(logging.CRITICAL):
        asyncio.run(main())
    failed = "ERR internal error; the command may not have run, and was dropped (see the log)"
    # 1 is a turn of its own (new to the scheduler); 2 and 3 were answered in
    # the turn that 4 broke, before it broke.
    assert [(r.correlation, t) for r, t in sent] == [
        (b"1", ZEROS),
        (b"2", ZEROS),
        (b"3", ZEROS),
        (b"4", failed),
        (b"5", failed),
    ]


def test_a_reply_that_cannot_be_sent_does_not_lose_the_ones_after_it(
    caplog: pytest.LogCaptureFixture,
) -> None:
    sent: list[bytes | None] = []

    def send(request: Request, text: str) -> None:
        if request.correlation == b"2":
            raise RuntimeError("publish failed")
        sent.append(request.correlation)

    async def main() -> None:
        commands = Commands(FakeClock(), send, clock_ns=lambda: 0)
        for tag in (b"1", b"2", b"3"):
            commands.take(Request(b"I!!", None, tag))
        await settle()

    with caplog.at_level(logging.CRITICAL, logger="halfstep.mqtt"):
        asyncio.run(main())
    assert sent == [b"1", b"3"]
    assert "MQTT: a reply could not be sent" in caplog.text


def test_commands_taken_before_stop_are_not_run_by_a_round_after_it() -> None:
    calls: list[Callable[[], None]] = []
    sent: list[tuple[Request, str]] = []
    scheduler = Scheduler(clock_ns=lambda: 0, call_soon=calls.append)
    clock = FakeClock()
    commands = Commands(
        clock, lambda r, t: sent.append((r, t)), clock_ns=lambda: 0, scheduler=scheduler
    )
    for _ in range(3):
        commands.take(Request(b"C!W!0,L,H,10,1", None, None))
    commands.stop()  # the bridge closing: before the round that was called runs
    calls.pop()()
    assert clock.log == []
    assert sent == []
