"""Scale independence of the engine: costs must not grow with the numbers.

- A move of 10**9 half-steps against one of 10: ``apply`` of the move, then
  ``advance`` past its end (the per-command cost; commands parsed beforehand).
- A cancel (``C!W!...``) with 100,000 sets queued against one with a single
  set queued: the ``apply`` alone. The dropped queue is released by the later
  ``advance`` calls, a slice at a time; their cost is reported separately,
  beside an ``advance`` with nothing to release. Both cases queue 100,000 sets
  in all (the single-set case on a second engine), and just before each timed
  cancel the same cancel runs on a small engine, so both start from the same
  memory and cache state.
"""

from __future__ import annotations

import time

from bench import Timing, count_calls, heading, human_ns, measure, measure_each, ratio_row, row
from halfstep.engine.engine import Engine
from halfstep.protocol.model import Command
from halfstep.protocol.parser import parse

MOVES = 2_000
REPEAT = 7
QUEUED = 100_000
CANCEL_REPEAT = 7
INTERVAL_NS = 1_000_000  # the default motor: 1 ms per half-step at period 1


def _moves(command: Command, steps: int) -> None:
    engine = Engine()
    now = 0
    for _ in range(MOVES):
        engine.apply(command, now)
        now += steps * INTERVAL_NS + 1
        engine.advance(now)


def bench_moves() -> None:
    small = parse("C!W!0,R,H,10,1")
    large = parse("C!W!0,R,H,1000000000,1")
    print(f"  {MOVES:,} moves in a row, each: apply, then advance past its end")
    t_small = measure(lambda: _moves(small, 10), MOVES, REPEAT)
    t_large = measure(lambda: _moves(large, 10**9), MOVES, REPEAT)
    print(row("C!W!0,R,H,10,1", t_small, "move"))
    print(row("C!W!0,R,H,1000000000,1", t_large, "move"))
    print(ratio_row("10**9 steps / 10 steps", t_large.median / t_small.median, "target ~1x"))
    calls = [_calls_per_move(command, steps) for command, steps in ((small, 10), (large, 10**9))]
    print(f"  function calls for one move: {calls[0]} (10 steps), {calls[1]} (10**9 steps)")


def _calls_per_move(command: Command, steps: int) -> int:
    engine = Engine()
    engine.apply(command, 0)  # a first move, so the counted one replaces it as in the loop
    engine.advance(steps * INTERVAL_NS + 1)
    now = steps * INTERVAL_NS + 1

    def move() -> None:
        engine.apply(command, now)
        engine.advance(now + steps * INTERVAL_NS + 1)

    return count_calls(move)


class _Cancel:
    """An engine with ``queued`` sets waiting behind an endless jog.

    Both cases are built alike: with one set queued, the other 99,999 are
    queued on a second engine kept alive beside it, so the two cases have the
    same memory in use and the same history of CPU caches, and differ only in
    the length of the queue the cancel drops.
    """

    def __init__(self, queued: int) -> None:
        self.queued = queued
        self.jog = parse("C!W!0,R,U,0,1")
        self.append = parse("A!W!1,R,H,10,1")
        self.cancel = parse("C!W!2,L,H,10,1")
        self.engine = Engine()
        self.ballast = Engine()
        self.now = 0

    def setup(self) -> None:
        self.engine = Engine()
        self.ballast = Engine()
        self.now = 1_000
        self.engine.apply(self.jog, 0)
        self.ballast.apply(self.jog, 0)
        for _ in range(self.queued):
            self.engine.apply(self.append, self.now)
        for _ in range(QUEUED - self.queued):
            self.ballast.apply(self.append, self.now)
        assert self.engine.queue_length == self.queued
        # Queueing leaves the CPU caches full of other things; a cancel on a
        # small engine first brings the code back into them.
        warm = Engine()
        warm.apply(self.jog, 0)
        warm.apply(self.append, 1)
        warm.apply(self.cancel, 2)

    def run(self) -> None:
        self.engine.apply(self.cancel, self.now)

    def release(self) -> tuple[int, Timing]:
        """Advance a nanosecond at a time until the dropped queue is freed."""
        engine = self.engine
        samples = []
        calls = 0
        # The dropped queues are private; reading them only tells when to stop.
        while engine._dropped or calls == 0:
            self.now += 1
            start = time.perf_counter_ns()
            engine.advance(self.now)
            samples.append(float(time.perf_counter_ns() - start))
            calls += 1
        return calls, Timing(tuple(samples))


def bench_cancel() -> None:
    print(f"  C!W!... with sets queued behind an endless jog; {CANCEL_REPEAT} runs each")
    one = _Cancel(1)
    many = _Cancel(QUEUED)
    t_one = measure_each(one.run, one.setup, CANCEL_REPEAT)
    t_many = measure_each(many.run, many.setup, CANCEL_REPEAT)
    print(row("cancel, 1 set queued", t_one, "cancel"))
    print(row(f"cancel, {QUEUED:,} sets queued", t_many, "cancel"))
    print(ratio_row(f"{QUEUED:,} queued / 1 queued", t_many.median / t_one.median, "target ~1x"))
    one.setup()
    many.setup()
    calls = (count_calls(one.run), count_calls(many.run))
    print(f"  function calls for the cancel: {calls[0]} (1 queued), {calls[1]} ({QUEUED:,} queued)")

    calls, slices = many.release()
    idle = _Cancel(0)
    idle.setup()
    quiet = measure(lambda: _advance_by_one(idle), 1_000, REPEAT)
    total = sum(slices.samples)
    worst = max(slices.samples)
    print(
        f"  then {calls} advance calls release the {QUEUED:,} dropped sets:"
        f" {human_ns(total)} in all, {human_ns(slices.median)} median,"
        f" {human_ns(worst)} at worst per call"
    )
    print(row("advance with nothing to release", quiet, "call"))
    print(ratio_row("releasing advance / plain advance", slices.median / quiet.median))


def _advance_by_one(state: _Cancel) -> None:
    engine = state.engine
    now = state.now
    for _ in range(1_000):
        now += 1
        engine.advance(now)
    state.now = now


def main() -> None:
    heading("engine: costs that must not grow with the numbers (ratios of medians)")
    bench_moves()
    bench_cancel()


if __name__ == "__main__":
    main()
