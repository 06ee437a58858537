"""A re-init that takes seconds (a board reconnecting), through the real step process.

The child says nothing while its driver re-initialises. The robot declares how
long that may take (``reinit_timeout_ns``), and the server waits that long
before taking the child for hung; meanwhile motion is refused with a clear
``ERR`` (nothing sent then could be on time), ``I!!`` and ``C!!`` are answered.
"""

from __future__ import annotations

import asyncio
import time

from halfstep.engine.plan import REINITIALISING
from halfstep.protocol.replies import OK, Counters, Error
from halfstep.realtime import CLOCK_STOPPED
from halfstep.realtime.process import HANG_S

from .robots import slow_reinit_robot
from .test_process import answer, run, started

SLOW_S = HANG_S + 0.9  # far past the silence that counts as hung otherwise


def test_a_slow_reinit_within_its_timeout_is_waited_for_and_motion_waits() -> None:
    process, clock = started(slow_reinit_robot(SLOW_S, timeout_s=10))
    assert process.hello.reinit_timeout_ns == 10 * 10**9

    async def test() -> None:
        clock.start()
        began = time.monotonic()
        pending = clock.submit("R!!")
        assert isinstance(pending, asyncio.Future)
        await asyncio.sleep(0.05)
        assert clock.planner.reiniting
        assert await answer(clock, "C!W!0,R,H,5,1") == REINITIALISING
        assert await answer(clock, "I!!") == Counters((0,) * 6)
        assert await answer(clock, "C!!") == OK
        assert await pending == OK
        assert time.monotonic() - began >= SLOW_S
        assert process.dead is None
        assert not clock.planner.reiniting
        assert await answer(clock, "C!W!0,R,H,5,1") == OK  # motion again
        await clock.close("test over")

    run(test)


def test_a_reinit_past_its_timeout_is_a_hung_step_process() -> None:
    process, clock = started(slow_reinit_robot(30.0, timeout_s=0.5))

    async def test() -> None:
        clock.start()
        pending = clock.submit("R!!")
        assert isinstance(pending, asyncio.Future)
        reply = await asyncio.wait_for(pending, 20)
        assert isinstance(reply, Error)
        assert reply.message.startswith("re-init failed: the step clock stopped")
        assert process.dead is not None and "said nothing" in process.dead
        assert await answer(clock, "I!!") == CLOCK_STOPPED
        await clock.close("test over")

    run(test)
