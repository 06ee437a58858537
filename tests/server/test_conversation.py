"""The per-client conversation both servers feed (src/halfstep/server/conversation.py).

No sockets and no event loop: lines go in, steps come out, and time is a
number the fake backend moves on. Everything is exact.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.logs import Summary
from halfstep.protocol.lines import Overlong
from halfstep.protocol.model import Command
from halfstep.protocol.parser import ProtocolError, parse
from halfstep.protocol.replies import OK, Counters, Error, Reply, Status, format_reply
from halfstep.server.conversation import (
    LINES_PER_TURN,
    TURN_NS,
    Conversation,
    Drop,
    Pause,
    Seats,
    Step,
    Wait,
    Write,
    over_cap,
)

ZEROS = "OK 0:0 1:0 2:0 3:0 4:0 5:0"


@dataclass
class Later:
    """A reply still to come (what a future is to the servers)."""

    line: bytes

    def done(self) -> bool:
        return False


@dataclass
class Clock:
    now_ns: int = 0

    def __call__(self) -> int:
        return self.now_ns


@dataclass
class FakeBackend:
    """Answers like the step clock, but ``R!!`` always comes later; each line
    entered takes ``line_ns`` of the clock."""

    clock: Clock
    line_ns: int = 0
    entered: list[bytes] = field(default_factory=list)
    # What happened, in order: each line entered, and "flush".
    log: list[str] = field(default_factory=list)

    def enter(self, line: bytes | str | Overlong) -> tuple[Command | None, Reply | Later]:
        assert isinstance(line, bytes)
        self.entered.append(line)
        self.log.append(line.decode())
        self.clock.now_ns += self.line_ns
        if line == b"R!!":
            return parse("R!!"), Later(line)
        if line == b"STATUS":
            return None, Status((("chain", "0"), ("fault", "false")))
        try:
            command = parse(line.decode())
        except ProtocolError as error:
            return None, Error(str(error))
        if line == b"I!!":
            return command, Counters((0,) * 6)
        return command, OK

    def flush(self) -> None:
        self.log.append("flush")


def make(
    *, line_ns: int = 0, max_output_bytes: int = 1 << 20, rejected: Summary | None = None
) -> tuple[Conversation[Later], FakeBackend, Clock]:
    clock = Clock(1_000_000)
    backend = FakeBackend(clock, line_ns)
    summary = rejected or Summary(logging.getLogger("halfstep.test.conv"), "lines rejected")
    conversation = Conversation(
        backend,
        "127.0.0.1:5000",
        summary,
        max_output_bytes=max_output_bytes,
        clock_ns=clock,
    )
    return conversation, backend, clock


def run(conversation: Conversation[Later], unread_bytes: int = 0) -> list[Step[Later]]:
    """Steps until one that is not a ``Write`` (a transport's turn)."""
    steps: list[Step[Later]] = []
    while True:
        step = conversation.next_step(unread_bytes)
        steps.append(step)
        if not isinstance(step, Write):
            return steps


def texts(steps: list[Step[Later]]) -> list[str]:
    return [step.text if isinstance(step, Write) else repr(step) for step in steps]


def test_each_line_gets_its_reply_in_order_and_the_turn_is_flushed_once() -> None:
    conversation, backend, _ = make()
    conversation.feed_all([b"I!!", b"C!!", b"X1", b"C!W!0,N,S,0,1"])
    steps = run(conversation)
    assert texts(steps[:-1]) == [
        ZEROS,
        "OK",
        "ERR column 1: motor must be one of 0, 1, 2, 3, 4, 5, A, got 'X1'",
        "OK",
    ]
    assert steps[-1] is Pause.IDLE
    assert backend.log == ["I!!", "C!!", "X1", "C!W!0,N,S,0,1", "flush"]
    assert conversation.idle


def test_an_accepted_line_carries_its_command_a_rejected_one_none() -> None:
    conversation, _, _ = make()
    conversation.feed_all([b"C!!", b"X1"])
    accepted, rejected, _idle = run(conversation)
    assert isinstance(accepted, Write) and accepted.command == parse("C!!")
    assert isinstance(rejected, Write) and rejected.command is None
    assert isinstance(rejected.reply, Error)


def test_a_turn_ends_after_16_lines_with_the_rest_left_for_the_next() -> None:
    assert LINES_PER_TURN == 16
    conversation, backend, _ = make()
    conversation.feed_all([b"C!!"] * 40)
    first = run(conversation)
    assert texts(first) == ["OK"] * 16 + ["<Pause.YIELD: 'yield'>"]
    assert backend.log == ["C!!"] * 16 + ["flush"]
    assert not conversation.idle
    second = run(conversation)
    assert texts(second) == ["OK"] * 16 + ["<Pause.YIELD: 'yield'>"]
    third = run(conversation)
    assert texts(third) == ["OK"] * 8 + ["<Pause.IDLE: 'idle'>"]
    assert backend.log.count("flush") == 3 and len(backend.entered) == 40


def test_a_turn_ends_once_its_time_is_spent() -> None:
    # 30 us a line, 100 us a turn: after the 4th line (120 us) the turn is over.
    assert TURN_NS == 100_000
    conversation, _, _ = make(line_ns=30_000)
    conversation.feed_all([b"C!!"] * 10)
    assert texts(run(conversation)) == ["OK"] * 4 + ["<Pause.YIELD: 'yield'>"]
    assert texts(run(conversation)) == ["OK"] * 4 + ["<Pause.YIELD: 'yield'>"]
    assert texts(run(conversation)) == ["OK"] * 2 + ["<Pause.IDLE: 'idle'>"]


def test_a_turn_exactly_at_its_budget_still_takes_a_line() -> None:
    conversation, _, _ = make(line_ns=50_000)
    conversation.feed_all([b"C!!"] * 4)
    # 50 us, 100 us (not past the budget yet: one more), 150 us: over.
    assert texts(run(conversation)) == ["OK", "OK", "OK", "<Pause.YIELD: 'yield'>"]


def test_the_turn_goes_on_across_feeds_until_the_transport_begins_another() -> None:
    conversation, _, _ = make()
    conversation.feed_all([b"C!!"] * 10)
    assert texts(run(conversation)) == ["OK"] * 10 + ["<Pause.IDLE: 'idle'>"]
    # A WebSocket's next message: the same turn (the loop may not have run).
    conversation.feed_all([b"C!!"] * 10)
    assert texts(run(conversation)) == ["OK"] * 6 + ["<Pause.YIELD: 'yield'>"]
    assert texts(run(conversation)) == ["OK"] * 4 + ["<Pause.IDLE: 'idle'>"]
    # TCP: every data_received is a loop callback of its own, a turn of its own.
    conversation.begin_turn()
    conversation.feed_all([b"C!!"] * 16)
    assert texts(run(conversation)) == ["OK"] * 16 + ["<Pause.IDLE: 'idle'>"]


def test_the_time_of_a_turn_counts_from_its_first_step_not_from_the_yield() -> None:
    conversation, _, clock = make(line_ns=30_000)
    conversation.feed_all([b"C!!"] * 8)
    assert texts(run(conversation)) == ["OK"] * 4 + ["<Pause.YIELD: 'yield'>"]
    clock.now_ns += 5_000_000  # the other clients' turns
    assert texts(run(conversation)) == ["OK"] * 4 + ["<Pause.IDLE: 'idle'>"]


def test_lines_after_a_reply_that_comes_later_wait_for_it() -> None:
    conversation, backend, _ = make()
    conversation.feed_all([b"C!!", b"R!!", b"I!!", b"X1"])
    steps = run(conversation)
    assert texts(steps[:1]) == ["OK"]
    wait = steps[1]
    assert isinstance(wait, Wait) and wait.pending == Later(b"R!!")
    # The R!! is flushed at once; nothing after it has reached the backend.
    assert backend.log == ["C!!", "R!!", "flush"]
    assert conversation.waiting and not conversation.idle
    # Asked again meanwhile (a transport woken for another reason): still waiting.
    assert conversation.next_step() == wait
    assert backend.entered == [b"C!!", b"R!!"]
    conversation.answered(Error("the robot did not answer"))
    assert texts(run(conversation)) == [
        "ERR the robot did not answer",
        ZEROS,
        "ERR column 1: motor must be one of 0, 1, 2, 3, 4, 5, A, got 'X1'",
        "<Pause.IDLE: 'idle'>",
    ]
    assert backend.entered == [b"C!!", b"R!!", b"I!!", b"X1"]
    assert conversation.idle


def test_an_answer_that_came_later_begins_a_new_turn() -> None:
    conversation, _, _ = make()
    conversation.feed_all([b"C!!"] * 15 + [b"R!!"] + [b"C!!"] * 20)
    steps = run(conversation)
    assert len(steps) == 16 and isinstance(steps[-1], Wait)
    conversation.answered(OK)
    # The answer, then 16 lines (a fresh budget), then the turn is over.
    assert texts(run(conversation)) == ["OK"] * 17 + ["<Pause.YIELD: 'yield'>"]


def test_the_accepted_command_of_a_reply_that_came_later_is_kept() -> None:
    conversation, _, _ = make()
    conversation.feed(b"R!!")
    (wait,) = run(conversation)
    assert isinstance(wait, Wait)
    conversation.answered(OK)
    write = conversation.next_step()
    assert isinstance(write, Write) and write.command == parse("R!!")


def test_a_client_past_the_reply_cap_is_dropped_and_nothing_more_is_entered() -> None:
    conversation, backend, _ = make(max_output_bytes=100)
    conversation.feed_all([b"I!!", b"I!!", b"I!!"])
    assert isinstance(conversation.next_step(0), Write)
    # Exactly the cap is still fine.
    assert isinstance(conversation.next_step(100), Write)
    drop = conversation.next_step(101)
    assert drop == Drop("more than 100 bytes of replies left unread")
    assert backend.log == ["I!!", "I!!", "flush"]


def test_the_cap_is_checked_after_a_write_only() -> None:
    # Before the first reply the client's unread bytes are not this session's.
    conversation, _, _ = make(max_output_bytes=10)
    conversation.feed(b"C!!")
    assert isinstance(conversation.next_step(500), Write)
    assert conversation.next_step(3) is Pause.IDLE


def test_a_reply_given_with_the_line_answers_it_without_the_backend(
    caplog: pytest.LogCaptureFixture,
) -> None:
    conversation, backend, _ = make()
    conversation.feed(b"", Error("empty message: send one command per message"))
    conversation.feed(b"C!!")
    with caplog.at_level(logging.INFO, "halfstep.test.conv"):
        steps = run(conversation)
    assert texts(steps) == [
        "ERR empty message: send one command per message",
        "OK",
        "<Pause.IDLE: 'idle'>",
    ]
    assert backend.entered == [b"C!!"]
    assert caplog.messages == [
        "127.0.0.1:5000: rejected '': empty message: send one command per message"
    ]


def test_stop_forgets_the_lines_and_flushes_what_the_turn_changed() -> None:
    conversation, backend, _ = make()
    conversation.feed_all([b"C!!"] * 5)
    assert isinstance(conversation.next_step(), Write)
    conversation.stop()
    assert backend.log == ["C!!", "flush"]
    assert conversation.idle


def test_rejects_are_summed_per_host_and_never_show_a_token(
    caplog: pytest.LogCaptureFixture,
) -> None:
    clock = Clock(0)
    logger = logging.getLogger("halfstep.test.conv")
    summary = Summary(logger, "lines rejected", 10, lambda: clock.now_ns / 1e9)
    token = "hs_" + "a" * 40

    def client(peer: str) -> Conversation[Later]:
        return Conversation(
            FakeBackend(clock), peer, summary, max_output_bytes=1 << 20, clock_ns=clock
        )

    one, two = client("10.0.0.1:1000"), client("10.0.0.1:2000")
    other = client("[::1]:3000")
    with caplog.at_level(logging.INFO, "halfstep.test.conv"):
        one.feed_all([b"X1", b"X2"])
        run(one)
        two.feed_all([b"X3", f"AUTH {token}".encode(), token.encode()])
        run(two)
        other.feed_all([f"C!W!{token},N,S,0,1".encode(), b"X4"])
        replies = run(other)
        clock.now_ns = 11 * 10**9
        one.feed(b"X5")
        # The turn began 11 s ago: it is over before the line.
        assert texts(run(one)) == ["<Pause.YIELD: 'yield'>"]
        run(one)
    bad = "motor must be one of 0, 1, 2, 3, 4, 5, A, got"
    assert caplog.messages == [
        f"10.0.0.1:1000: rejected 'X1': column 1: {bad} 'X1'",
        "[::1]:3000: rejected a line that looks like a token: (the reason is not logged either)",
        "4 more lines rejected from 10.0.0.1 in the last 11 s",
        "1 more lines rejected from [::1] in the last 11 s",
        f"10.0.0.1:1000: rejected 'X5': column 1: {bad} 'X5'",
    ]
    assert "hs_" not in caplog.text
    # The client itself is told where its line is wrong, quoting it: it sent it.
    assert texts(replies)[0] == f"ERR column 5: {bad} 'hs_aaaaaaaaaaaaaaaaa'..."


def test_an_over_long_line_is_named_as_the_transport_says(
    caplog: pytest.LogCaptureFixture,
) -> None:
    class Long(FakeBackend):
        def enter(self, line: bytes | str | Overlong) -> tuple[Command | None, Reply | Later]:
            return None, Error("line is longer than 4096 bytes")

    summary = Summary(logging.getLogger("halfstep.test.conv"), "messages rejected")
    clock = Clock()
    conversation: Conversation[Later] = Conversation(
        Long(clock),
        "ws 127.0.0.1:9",
        summary,
        max_output_bytes=100,
        overlong="a long one",
        clock_ns=clock,
    )
    conversation.feed(Overlong())
    with caplog.at_level(logging.INFO, "halfstep.test.conv"):
        (write, _idle) = run(conversation)
    assert isinstance(write, Write) and write.text == format_reply(
        Error("line is longer than 4096 bytes")
    )
    assert caplog.messages == [
        "ws 127.0.0.1:9: rejected a long one: line is longer than 4096 bytes"
    ]


def test_seats_let_in_at_most_max_clients_and_a_leaver_frees_one() -> None:
    seats: Seats[str] = Seats(2)
    assert seats.take("a") and seats.take("b")
    assert seats.full and not seats.take("c")
    assert sorted(seats) == ["a", "b"] and len(seats) == 2
    seats.leave("a")
    seats.leave("a")  # twice: nothing more
    assert not seats.full and seats.take("c")
    assert sorted(seats) == ["b", "c"]


def test_the_backend_is_flushed_only_if_a_line_reached_it_since_the_last_flush() -> None:
    conversation, backend, clock = make()
    conversation.feed_all([b"C!!"] * 3)
    run(conversation)
    assert backend.log == ["C!!", "C!!", "C!!", "flush"]
    # Nothing new: idle again, no flush; a line answered by the transport: none either.
    assert conversation.next_step() is Pause.IDLE
    conversation.feed(b"", Error("empty message: send one command per message"))
    run(conversation)
    # The turn's time is spent: the yield before the next line flushes nothing.
    clock.now_ns += TURN_NS + 1
    conversation.feed(b"I!!")
    assert conversation.next_step() is Pause.YIELD
    assert backend.log == ["C!!", "C!!", "C!!", "flush"]
    assert texts(run(conversation)) == [ZEROS, "<Pause.IDLE: 'idle'>"]
    assert backend.log[-2:] == ["I!!", "flush"]


def test_the_last_write_of_what_was_fed_says_so_and_the_backend_is_flushed_already() -> None:
    conversation, backend, _ = make()
    conversation.feed_all([b"C!!", b"I!!"])
    first, second = conversation.next_step(), conversation.next_step()
    assert isinstance(first, Write) and not first.last
    assert backend.log == ["C!!", "I!!", "flush"]
    assert isinstance(second, Write) and second.last
    # Asked anyway (TCP does): idle, with no second flush.
    assert conversation.next_step() is Pause.IDLE
    assert backend.log == ["C!!", "I!!", "flush"]


def test_a_status_reply_is_written_at_once_like_any_other() -> None:
    conversation, _, _ = make()
    conversation.feed_all([b"STATUS", b"I!!"])
    steps = run(conversation)
    assert texts(steps[:-1]) == ["OK chain=0 fault=false", ZEROS]
    assert steps[-1] is Pause.IDLE


def test_a_busy_clients_replies_are_held_until_a_turns_worth_is_ready() -> None:
    from halfstep.server.conversation import HELD_REPLIES

    conversation, _, _ = make()
    assert HELD_REPLIES == LINES_PER_TURN
    assert not conversation.holds(1), "nothing left to answer: write at once"
    conversation.feed_all([b"I!!", b"I!!", b"R!!", b"I!!"])
    assert conversation.holds(0) and conversation.holds(HELD_REPLIES - 1)
    assert not conversation.holds(HELD_REPLIES), "a turn's worth: write"
    steps = run(conversation)
    assert isinstance(steps[-1], Wait)
    assert not conversation.holds(2), "waiting for a reply: the ones before it go now"


# -- answer_turn: a transport's turn in one call ------------------------------------


def reference_turn(
    conversation: Conversation[Later],
    new: bool,
    *,
    replies: list[str],
    unread: int,
    framing: int,
    eager: bool,
    limit: int,
) -> tuple[Step[Later], int]:
    """A turn as the TCP and ``/ws`` transports ran it before ``answer_turn``."""
    conversation.begin_turn(1 if new else 0)
    while True:
        step = conversation.next_step(unread)
        if not isinstance(step, Write):
            return step, unread
        replies.append(step.text)
        unread += len(step.text) + framing
        if eager and unread > limit:
            return Drop(f"more than {limit} bytes of replies left unread"), unread
        if step.last:
            return Pause.IDLE, unread


LINES = [b"I!!", b"C!!", b"X1", b"R!!", b"STATUS", b"C!W!0,N,S,0,1"]


@settings(max_examples=200, deadline=None)
@given(
    lines=st.lists(st.sampled_from(LINES), max_size=40),
    line_ns=st.sampled_from([0, 7_000, 30_000]),
    limit=st.integers(20, 400),
    unread=st.integers(0, 100),
    framing=st.sampled_from([0, 1]),
    eager=st.booleans(),
    news=st.lists(st.booleans(), min_size=6, max_size=6),
)
def test_answer_turn_is_the_transports_loop_of_next_step(
    *,
    lines: list[bytes],
    line_ns: int,
    limit: int,
    unread: int,
    framing: int,
    eager: bool,
    news: list[bool],
) -> None:
    ours, our_backend, our_clock = make(line_ns=line_ns, max_output_bytes=limit)
    theirs, their_backend, their_clock = make(line_ns=line_ns, max_output_bytes=limit)
    ours.feed_all(lines)
    theirs.feed_all(lines)
    our_unread = their_unread = unread
    for new in news:  # turns, each after the others ran (and the clock moved on)
        our_replies: list[str] = []
        their_replies: list[str] = []
        step, our_unread = ours.answer_turn(
            new, our_replies, our_unread, framing=framing, eager=eager
        )
        expected, their_unread = reference_turn(
            theirs,
            new,
            replies=their_replies,
            unread=their_unread,
            framing=framing,
            eager=eager,
            limit=limit,
        )
        assert (step, our_replies, our_unread) == (expected, their_replies, their_unread)
        assert our_backend.log == their_backend.log
        if isinstance(step, Drop):
            return
        if isinstance(step, Wait):
            ours.answered(OK)
            theirs.answered(OK)
        our_clock.now_ns += 200_000
        their_clock.now_ns += 200_000


def test_answer_turn_appends_each_reply_and_says_how_the_turn_ended() -> None:
    conversation, backend, _ = make()
    conversation.feed_all([b"I!!", b"X1", b"C!!", b"R!!", b"I!!"])
    replies = ["before"]
    accepted: list[Command | None] = []
    step, unread = conversation.answer_turn(False, replies, 10, framing=1, accepted=accepted)
    assert isinstance(step, Wait) and step.pending == Later(b"R!!")
    assert replies[:2] == ["before", ZEROS] and replies[3:] == ["OK"]
    assert replies[2].startswith("ERR column 1: motor must be one of")
    assert unread == 10 + len(ZEROS) + 1 + len(replies[2]) + 1 + len("OK") + 1
    assert accepted == [parse("I!!"), parse("C!!")], "the ERR's command is not accepted"
    assert backend.log == ["I!!", "X1", "C!!", "R!!", "flush"]
    conversation.answered(OK)
    step, unread = conversation.answer_turn(True, replies, 0, accepted=accepted)
    assert step is Pause.IDLE and replies[-2:] == ["OK", ZEROS]
    assert unread == len("OK") + len(ZEROS)
    assert accepted[2:] == [parse("R!!"), parse("I!!")]


def test_answer_turn_past_the_cap_drops_at_once_if_eager_else_before_the_next_line() -> None:
    eager, eager_backend, _ = make(max_output_bytes=30)
    eager.feed_all([b"I!!", b"I!!", b"I!!"])
    step, unread = eager.answer_turn(False, [], 0, eager=True)
    assert step == Drop("more than 30 bytes of replies left unread")
    assert unread == 2 * len(ZEROS)
    assert eager_backend.log == ["I!!", "I!!"], "not flushed yet: the transport stops it"
    lazy, lazy_backend, _ = make(max_output_bytes=30)
    lazy.feed_all([b"I!!", b"I!!", b"I!!"])
    step, unread = lazy.answer_turn(False, [], 0)
    assert step == Drop("more than 30 bytes of replies left unread")
    assert lazy_backend.log == ["I!!", "I!!", "flush"], "the third line is never entered"
    # The last reply of what was fed is checked at the next turn, with the
    # transport's figure then (the client may have read meanwhile).
    for read, ended in ((True, Pause.IDLE), (False, Drop(over_cap(30)))):
        last, _, _ = make(max_output_bytes=30)
        last.feed_all([b"I!!", b"I!!"])
        assert last.answer_turn(False, [], 0) == (Pause.IDLE, 2 * len(ZEROS))
        last.feed(b"I!!")
        assert last.answer_turn(False, [], 0 if read else 2 * len(ZEROS))[0] == ended
