"""Whose turn it is: the server's one queue of clients (src/halfstep/server/scheduler.py).

No sockets and no event loop: real ``Conversation``s on a fake backend whose
every line takes ``LINE_NS`` of a number the test owns, and the rounds run
when the test says. What is asserted is the order lines are handled and
replies written, never a time measured.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import pytest

from halfstep.logs import Summary
from halfstep.protocol.lines import Overlong
from halfstep.protocol.model import Command
from halfstep.protocol.parser import parse
from halfstep.protocol.replies import OK, Counters, Reply
from halfstep.server.conversation import TURN_NS, Conversation, Pause, Write
from halfstep.server.scheduler import Scheduler

LINE_NS = 40_000  # each line's work: a turn (0.1 ms) holds three
ROUND_NS = 1_000_000
ZEROS = "OK 0:0 1:0 2:0 3:0 4:0 5:0"


@dataclass
class Clock:
    now_ns: int = 1_000_000_000

    def __call__(self) -> int:
        return self.now_ns


@dataclass
class Backend:
    """Every client's lines, in the order they were handled, as ``name:line``."""

    clock: Clock
    line_ns: int = LINE_NS
    entered: list[str] = field(default_factory=list)
    # Lines that raise: a bug, for the failure test.
    broken: frozenset[bytes] = frozenset()

    def enter(self, line: bytes | str | Overlong) -> tuple[Command | None, Reply]:
        assert isinstance(line, bytes)
        self.clock.now_ns += self.line_ns
        if line in self.broken:
            raise RuntimeError("a bug")
        name, text = line.decode().split(" ", 1)
        self.entered.append(f"{name}:{text}")
        return parse(text), Counters((0,) * 6) if text == "I!!" else OK

    def flush(self) -> None:
        pass


class Talker:
    """A client as the scheduler sees it; each line is ``"<name> <command>"``."""

    def __init__(self, name: str, backend: Backend, written: list[str]) -> None:
        self.name = name
        self.conversation: Conversation[object] = Conversation(  # type: ignore[type-var]
            backend,
            name,
            Summary(logging.getLogger("halfstep.test.scheduler"), "lines rejected"),
            max_output_bytes=1 << 20,
            clock_ns=backend.clock,
        )
        self._written = written
        self._round: list[str] = []
        self.writes = 0  # end_round calls that wrote something
        self.aborted = False

    def feed(self, *commands: str) -> None:
        self.conversation.feed_all(f"{self.name} {c}".encode() for c in commands)

    def turn(self, new: bool) -> bool:
        conversation = self.conversation
        conversation.begin_turn(1 if new else 0)
        while True:
            step = conversation.next_step()
            if not isinstance(step, Write):
                return step is Pause.YIELD
            self._round.append(f"{self.name}:{step.text}")
            if step.last:
                return False

    def end_round(self) -> None:
        assert not self.aborted, "told to write after it was dropped"
        if self._round:
            self.writes += 1
            self._written.extend(self._round)
            self._round.clear()

    def abort(self) -> None:
        self.aborted = True
        self.conversation.stop()


@dataclass
class Rig:
    clock: Clock
    backend: Backend
    scheduler: Scheduler
    calls: list[Callable[[], None]]  # rounds asked for and not run yet
    written: list[str]

    def client(self, name: str) -> Talker:
        return Talker(name, self.backend, self.written)

    def round(self) -> list[str]:
        """Run the round asked for; the lines it handled."""
        assert len(self.calls) == 1, "exactly one round is asked for"
        start = len(self.backend.entered)
        self.calls.pop()()
        return self.backend.entered[start:]


def make(line_ns: int = LINE_NS) -> Rig:
    clock = Clock()
    backend = Backend(clock, line_ns)
    calls: list[Callable[[], None]] = []
    scheduler = Scheduler(round_ns=ROUND_NS, clock_ns=clock, call_soon=calls.append)
    return Rig(clock, backend, scheduler, calls, [])


def test_the_turns_are_what_the_tests_assume() -> None:
    assert TURN_NS == 100_000  # three lines of LINE_NS, the third past the turn


def test_a_lone_line_goes_before_a_busy_clients_next_queued_line() -> None:
    rig = make()
    busy, lone = rig.client("busy"), rig.client("lone")
    busy.feed(*["I!!"] * 200)
    rig.scheduler.ready(busy)
    first = rig.round()
    assert first and set(first) == {"busy:I!!"}
    lone.feed("C!!")
    rig.scheduler.ready(lone)
    second = rig.round()
    assert second[0] == "lone:C!!"
    assert second[1:] and set(second[1:]) == {"busy:I!!"}
    # Its reply is written at once, before the busy client's of this round.
    assert rig.written[len(first)] == "lone:OK"
    assert rig.written[len(first) + 1 :] == ["busy:" + ZEROS] * (len(second) - 1)


def test_many_lone_clients_each_go_before_the_busy_ones() -> None:
    rig = make()
    busy = [rig.client(f"busy{k}") for k in range(20)]
    for client in busy:
        client.feed(*["I!!"] * 100)
        rig.scheduler.ready(client)
    # Two rounds: each busy client has had its first line (new ones take at
    # most half a round while others wait).
    handled = rig.round() + rig.round()
    assert {line.split(":")[0] for line in handled} == {c.name for c in busy}
    lone = [rig.client(f"lone{k}") for k in range(4)]
    for client in lone:
        client.feed("C!!")
        rig.scheduler.ready(client)
    assert rig.round()[:4] == [f"lone{k}:C!!" for k in range(4)]


def test_a_new_client_with_many_lines_has_one_first_then_waits_its_turn() -> None:
    rig = make()
    old, new = rig.client("old"), rig.client("new")
    old.feed(*["I!!"] * 200)
    rig.scheduler.ready(old)
    rig.round()
    new.feed(*["C!!"] * 50)
    rig.scheduler.ready(new)
    # Its first line at once; the rest, turn by turn with the busy one
    # (three lines a turn here), fair by lines, not by who came last.
    assert rig.round()[:13] == [
        "new:C!!",
        *["old:I!!"] * 3,
        *["new:C!!"] * 3,
        *["old:I!!"] * 3,
        *["new:C!!"] * 3,
    ]


def test_busy_clients_share_the_rounds_turn_by_turn() -> None:
    rig = make()
    clients = [rig.client(f"c{k}") for k in range(3)]
    for client in clients:
        client.feed(*["I!!"] * 60)
        rig.scheduler.ready(client)
    handled: list[str] = []
    for _ in range(6):
        handled += rig.round()
    counts = [handled.count(f"c{k}:I!!") for k in range(3)]
    assert max(counts) - min(counts) <= 3, counts  # at most one turn apart
    # And every line of each was handled in its own order, replies in order.
    assert [w for w in rig.written if w.startswith("c0:")] == ["c0:" + ZEROS] * counts[0]


def test_new_clients_take_at_most_half_a_round_while_busy_ones_wait() -> None:
    rig = make(line_ns=100_000)  # a round: ten lines
    busy = rig.client("busy")
    busy.feed(*["I!!"] * 100)
    rig.scheduler.ready(busy)
    rig.round()
    sparse = [rig.client(f"s{k:02}") for k in range(30)]
    for client in sparse:
        client.feed("C!!")
        rig.scheduler.ready(client)
    handled = rig.round()
    assert handled[:5] == [f"s{k:02}:C!!" for k in range(5)]
    assert set(handled[5:]) == {"busy:I!!"}, "the busy client had the rest of the round"
    assert rig.round()[:5] == [f"s{k:02}:C!!" for k in range(5, 10)], "then the next five"


def test_a_round_ends_after_its_time_with_at_least_one_turn() -> None:
    rig = make(line_ns=5 * ROUND_NS)  # one line takes five rounds' time
    slow, other = rig.client("slow"), rig.client("other")
    slow.feed("I!!", "I!!")
    other.feed("I!!")
    rig.scheduler.ready(slow)
    rig.scheduler.ready(other)
    assert rig.round() == ["slow:I!!"]
    assert rig.round() == ["other:I!!"]  # the new one first, the busy one after
    assert rig.round() == ["slow:I!!"]
    assert rig.calls == [] and not rig.scheduler.busy, "all answered: no round asked for"


def test_a_client_writes_once_a_round_its_replies_in_order() -> None:
    rig = make()
    client = rig.client("a")
    client.feed(*[c for _ in range(10) for c in ("I!!", "C!!")])
    rig.scheduler.ready(client)
    rig.round()  # alone, it has every turn of the round: 20 lines, 7 turns
    assert client.writes == 1
    assert rig.written == [f"a:{r}" for _ in range(10) for r in (ZEROS, "OK")]


def test_ready_twice_is_one_place_in_the_queue() -> None:
    rig = make()
    a, b = rig.client("a"), rig.client("b")
    a.feed("C!!")
    b.feed("C!!")
    for client in (a, b, a, a):
        rig.scheduler.ready(client)
    assert rig.round() == ["a:C!!", "b:C!!"]
    assert rig.calls == []


def test_a_turn_that_raises_drops_that_client_alone(caplog: pytest.LogCaptureFixture) -> None:
    rig = make()
    rig.backend.broken = frozenset({b"bad I!!"})
    bad, good = rig.client("bad"), rig.client("good")
    bad.feed("I!!", "I!!")
    good.feed("C!!")
    with caplog.at_level(logging.CRITICAL, "halfstep.server.scheduler"):
        rig.scheduler.ready(bad)
        rig.scheduler.ready(good)
        assert rig.round() == ["good:C!!"]
    # never told to write after it was dropped (end_round asserts it, and
    # an end_round that raised would show as a second CRITICAL)
    assert caplog.text.count("CRITICAL") == 1
    assert bad.aborted and not good.aborted
    assert "a client's turn failed; dropping it" in caplog.text
    assert rig.written == ["good:OK"]
    assert not rig.scheduler.busy


class FailsToWrite(Talker):
    """A client whose writes raise (a bug)."""

    def end_round(self) -> None:
        assert not self.aborted, "told to write after it was dropped"
        raise RuntimeError("a bug")


def test_a_busy_client_whose_write_raises_is_dropped_and_has_no_turn_after(
    caplog: pytest.LogCaptureFixture,
) -> None:
    rig = make()
    bad = FailsToWrite("bad", rig.backend, rig.written)
    good = rig.client("good")
    bad.feed(*["I!!"] * 200)  # lines left at the round's end: it writes then
    rig.scheduler.ready(bad)
    with caplog.at_level(logging.CRITICAL, "halfstep.server.scheduler"):
        handled = rig.round()
        assert handled and set(handled) == {"bad:I!!"}
        assert bad.aborted
        good.feed("C!!")
        rig.scheduler.ready(good)
        assert rig.round() == ["good:C!!"]
    # Dropped once, and neither asked for a turn nor told to write after that
    # (its end_round asserts it, and would show as a second CRITICAL).
    assert caplog.text.count("CRITICAL") == 1
    assert "writing a client's replies failed; dropping it" in caplog.text
    assert rig.written == ["good:OK"]
    assert rig.calls == [] and not rig.scheduler.busy
