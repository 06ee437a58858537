"""The dead man's switch stops what a lost socket left turning, even when its check fails."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import TypeVar

import pytest

from halfstep.config import HttpSettings, ServerSettings
from halfstep.engine.session import Session
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.lines import Overlong
from halfstep.protocol.model import Command, Motor
from halfstep.protocol.replies import Reply
from halfstep.realtime import StepClock
from halfstep.web import make_app

from .conftest import replies, run, started

T = TypeVar("T")


class _CheckFails:
    """The step clock, but the dead man's switch check raises (a bug)."""

    def __init__(self, step_clock: StepClock) -> None:
        self._step_clock = step_clock
        self.failing = False

    def submit(self, line: bytes | str | Overlong) -> Reply | asyncio.Future[Reply]:
        return self._step_clock.submit(line)

    def enter(
        self, line: bytes | str | Overlong
    ) -> tuple[Command | None, Reply | asyncio.Future[Reply]]:
        return self._step_clock.enter(line)

    def flush(self) -> None:
        self._step_clock.flush()

    def call(self, function: Callable[[Session, int], T]) -> T:
        if self.failing:
            raise RuntimeError("a bug in the check")
        return self._step_clock.call(function)


def _turning(step_clock: StepClock, motor: int) -> bool:
    def look(session: Session, now_ns: int) -> bool:
        return session.engine.plan()[Motor(motor)] is not None

    return step_clock.call(look)


def test_a_failing_dead_mans_check_still_stops_the_motor_and_cleans_up(
    step_clock: StepClock, caplog: pytest.LogCaptureFixture
) -> None:
    # Before the fix the exception escaped the handler's finally: the motor
    # kept turning, and the client stayed counted with its writer task pending.
    from aiohttp.test_utils import TestClient, TestServer

    backend = _CheckFails(step_clock)

    async def test() -> None:
        started(step_clock)
        app = make_app(backend, DEFAULT_ARM, HttpSettings(), ServerSettings())
        async with TestClient(TestServer(app, host="127.0.0.1")) as client:
            async with client.ws_connect("/ws?status=0&deadman=1") as ws:
                await ws.send_str("M!D!0,R,U,0,1")
                assert await replies(ws, 1) == ["OK"]
                assert _turning(step_clock, 0)
                backend.failing = True
            for _ in range(500):
                if not _turning(step_clock, 0):
                    break
                await asyncio.sleep(0.01)
            assert not _turning(step_clock, 0), "the dead man's switch let the motor turn"
            backend.failing = False
            async with client.ws_connect("/ws?status=0") as ws:
                await ws.send_str("I!!")
                assert len(await replies(ws, 1)) == 1

    with caplog.at_level(logging.WARNING):
        run(test)
    assert any(
        r.levelno == logging.CRITICAL and "dead man's switch" in r.getMessage()
        for r in caplog.records
    )


class _FailsMidTurn:
    """The step clock, but the first line's reply waits for ``answer()`` and
    ``I!!`` raises (a bug): the turn that writes the one fails on the other."""

    def __init__(self, step_clock: StepClock) -> None:
        self._step_clock = step_clock
        self._held: tuple[asyncio.Future[Reply], Reply] | None = None

    def submit(self, line: bytes | str | Overlong) -> Reply | asyncio.Future[Reply]:
        return self._step_clock.submit(line)

    def enter(
        self, line: bytes | str | Overlong
    ) -> tuple[Command | None, Reply | asyncio.Future[Reply]]:
        if line == b"I!!":
            raise RuntimeError("a bug in a turn")
        command, reply = self._step_clock.enter(line)
        if self._held is None and not isinstance(reply, asyncio.Future):
            held: asyncio.Future[Reply] = asyncio.get_running_loop().create_future()
            self._held = (held, reply)
            return command, held
        return command, reply

    def answer(self) -> None:
        assert self._held is not None, "no line held"
        held, reply = self._held
        held.set_result(reply)

    def flush(self) -> None:
        self._step_clock.flush()

    def call(self, function: Callable[[Session, int], T]) -> T:
        return self._step_clock.call(function)


def test_a_turn_that_fails_after_an_endless_move_still_stops_it(step_clock: StepClock) -> None:
    # The move's reply and the failing I!! come in one turn: the move was
    # accepted before the turn raised, so the drop stops the motor.
    from aiohttp.test_utils import TestClient, TestServer

    backend = _FailsMidTurn(step_clock)

    async def test() -> None:
        started(step_clock)
        app = make_app(backend, DEFAULT_ARM, HttpSettings(), ServerSettings())
        async with (
            TestClient(TestServer(app, host="127.0.0.1")) as client,
            client.ws_connect("/ws?status=0&deadman=1") as ws,
        ):
            await ws.send_str("M!D!0,R,U,0,1")
            await ws.send_str("I!!")  # read while the move's reply waits
            await asyncio.sleep(0.5)
            assert _turning(step_clock, 0)
            backend.answer()
            for _ in range(500):
                if not _turning(step_clock, 0):
                    break
                await asyncio.sleep(0.01)
            assert not _turning(step_clock, 0), "the dead man's switch let the motor turn"

    run(test)
