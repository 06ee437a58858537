"""A session: every line's life, in one pure object (docs/architecture.md, "The session").

How this works. ``Session`` owns the engine and is the one place a line
becomes an outcome (engine/outcomes.py), whoever runs it: ``serve`` and the
web panel (through ``realtime/clock.py``), ``simulate``, ``play --dry-run``
and ``plot``. The time is passed in, nothing is awaited, and it says when it
next needs to be woken (``next_timer_ns``; the shell calls ``handle_timer``
then). Beside it: each line read once (engine/reading.py), the step-rate
limit (engine/rates.py), the driver's side, plan changes out and reports in
(engine/relay.py), the honest counters (engine/uncertainty.py, decisions.md
9) and homing (engine/home_runs.py).

- Two time lines. A line that comes at the caller's ``now_ns`` takes effect
  at ``now_ns + lead_ns - shift_ns`` on the engine's; what the engine plans
  leaves for the driver ``shift_ns`` later, one lead before any step it
  describes is due (docs/server.md, "Timing").
- The catch-up. With ``sets_per_turn``, one call ends at most that many sets
  (a chain of sets that take no time could hold the caller for seconds). When
  more are due the engine is *behind*: ``next_timer_ns`` asks to be woken at
  once, and each line that comes meanwhile is ``Held``, in arrival order, and
  answered once the engine has caught up (``held_per_turn`` a call). A cancel
  or ``R!!`` does not wait: it drops the sets still due where the engine
  stands (no motor made them), the held lines are answered, then it.
- No burst, ever (decisions.md 3). With a robot (``robot=True``), a set the
  engine reaches later than it was due (it was over before the caller's now:
  a long catch-up, a stalled machine) starts when the engine reaches it, and
  everything after it shifts by as much: ``shift_ns`` grows by the lateness,
  reported through ``take_shifts`` (the shell logs it at WARNING). A set
  start is the only place a shift happens, and no run spans one (a set's end
  ends all its runs), so no run is ever moved in time. The one exception is
  a ramped motor still slowing to rest when the set starts (decisions.md 8):
  its slow-down was sent on the old time line and is cut where the new set
  takes the motor over (late, if the driver was already past it: the ledger
  then corrects the counter); its new runs start on the new one, whole
  (``ramping.shifted``). ``simulate`` has no robot and no lateness: it shows
  the ideal timeline.
- A fault refuses motion until ``R!!``; so does an ``R!!`` under way, until
  the robot has re-initialised (``reinit_done``).

Invariants:
- every line is parsed once; a line the engine takes is applied once, after
  one advance, at the instant it takes effect;
- lines are applied in arrival order: none overtakes a held one;
- a rejected line adds no plan change and changes nothing;
- without a robot, or while the caller keeps up, ``shift_ns`` is 0.

Time is passed in: this module reads no clock and can be tested exactly.
"""

from __future__ import annotations

import collections
from collections.abc import Iterable, Mapping

from halfstep.engine import words
from halfstep.engine.engine import Engine, Listener
from halfstep.engine.home_runs import HomeRuns
from halfstep.engine.homing import HOMING_IN_PROGRESS, is_stop
from halfstep.engine.ledger import Correction
from halfstep.engine.limits import LimitStop, Tail, chain_error
from halfstep.engine.outcomes import (
    Accepted,
    Answered,
    Held,
    Outcome,
    Rejected,
    Waiting,
    empties_chain,
)
from halfstep.engine.plan import PlanChange, RunDone
from halfstep.engine.rates import StepRateLimit
from halfstep.engine.reading import read_line
from halfstep.engine.relay import Relay
from halfstep.engine.uncertainty import Counters, Uncertain
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec
from halfstep.protocol.lines import Overlong
from halfstep.protocol.model import (
    MOTORS,
    ChainModifier,
    Command,
    Motor,
    SpecialAction,
    SpecialKind,
)
from halfstep.protocol.parser import parse
from halfstep.protocol.replies import OK, Error, Reply
from halfstep.protocol.words import WORDS, HomeHere, HomeSwitch, Word, command_of

REINITIALISING = Error("re-init in progress; wait for the R!! reply")
NO_SWITCHES_HERE = Error(
    "homing on switches needs a robot with switches (serve); here there is none: "
    "HOME HERE marks motors homed where they stand"
)
_STOP_ALL = parse("C!W!A,N,S,0,1")  # every motor stops now; the set is over at once

# Sets the engine ends in one call, for a caller that must stay responsive
# (``sets_per_turn``; ``serve`` uses it): a chain of sets that take no time
# could otherwise take seconds (about 0.1 ms a set).
SETS_PER_TURN = 64
# Held lines applied in one ``handle_timer`` once the engine has caught up;
# the rest follow at the next (a call must stay short, like a catch-up turn).
HELD_PER_TURN = 64


class Session:
    """Lines in, outcomes and plan changes out, time passed in."""

    def __init__(
        self,
        arm: ArmSpec = DEFAULT_ARM,
        now_ns: int = 0,
        *,
        lead_ns: int = 0,
        max_step_rate: int | None = None,
        sets_per_turn: int | None = None,
        robot: bool = True,
        listener: Listener | None = None,
    ) -> None:
        self.lead_ns = lead_ns
        self._rate_limit = StepRateLimit(arm, max_step_rate)
        self._sets_per_turn = sets_per_turn
        self._robot = robot
        self._unreported_shift_ns = 0
        self._shifts: list[int] = []
        self._now_ns = now_ns  # the caller's clock, as last given
        self._fault: str | None = None
        self._reinits = 0  # R!! given to the robot, not yet over
        # Runs with the driver, and the uncertain positions (engine/uncertainty.py).
        self._counters = Counters()
        # The end of the chain as queued, for the soft limits (engine/limits.py):
        # known after a checked line, forgotten at anything else that moves it.
        self._tail: Tail | None = None
        self._behind = False
        self._held: collections.deque[tuple[int, Command | Word]] = collections.deque()
        self._answers: list[tuple[int, Outcome]] = []
        self._tickets = 0
        # A HOME under way (engine/homing.py): answered by its ticket once over.
        self._home_runs = HomeRuns()
        # The plan changes out and the driver's reports in (engine/relay.py).
        self._relay = Relay(listener, self._home_runs, self._counters, self._move_counter)
        # Without a robot nothing listens to the plan: the engine then builds
        # no event at all unless a trace asks for them.
        engine_listener = self._relay.on_event if robot else listener
        self.engine = Engine(arm, now_ns + lead_ns, listener=engine_listener)

    # -- facts -------------------------------------------------------------------

    @property
    def arm(self) -> ArmSpec:
        return self.engine.arm

    @property
    def fault(self) -> str | None:
        """Why the robot failed, until ``R!!`` recovers it; ``None`` when fine."""
        return self._fault

    @property
    def reiniting(self) -> bool:
        """Whether an ``R!!`` is under way: motion waits for its reply."""
        return self._reinits > 0

    @property
    def homing(self) -> bool:
        """Whether a ``HOME`` is under way (chain modifiers are refused)."""
        return self._home_runs.active

    @property
    def max_step_rate(self) -> int | None:
        return self._rate_limit.limit

    @property
    def shift_ns(self) -> int:
        """How far the engine's time line lags the caller's plus the lead: the
        sum of every late set's delay."""
        return self._relay.shift_ns

    @property
    def behind(self) -> bool:
        """Whether the engine is catching up with sets due (lines are held)."""
        return self._behind

    @property
    def held(self) -> int:
        """How many lines wait for the catch-up."""
        return len(self._held)

    def uncertainty(self) -> dict[Motor, int | None]:
        """The motors whose position is uncertain, each with how many
        half-steps it may be off at most (``None``: unknown), until ``HOME
        HERE`` (decisions.md 9)."""
        return self._counters.marks()

    @property
    def unpaired(self) -> int:
        """Runs over on one side only (the engine's or the driver's): the
        ledger's size, a few per motor at most."""
        return self._relay.unpaired

    def engine_ns(self, now_ns: int) -> int:
        """The instant on the engine's time line of the caller's ``now_ns``."""
        return now_ns + self.lead_ns - self._relay.shift_ns

    def next_timer_ns(self) -> int | None:
        """When to call ``handle_timer`` next, on the caller's clock: at once
        (the last time given) while catching up, while lines are held or plan
        changes wait; one lead before the engine's next deadline otherwise."""
        if self._behind or self._held or self._relay.pending:
            return self._now_ns
        if self._home_runs.due:
            return self._now_ns
        deadline = self.engine.next_deadline()
        if deadline is None:
            return None
        return deadline - self.lead_ns + self._relay.shift_ns

    # -- what the caller takes ------------------------------------------------------

    @property
    def pending(self) -> bool:
        """Whether plan changes wait to be taken."""
        return self._relay.pending

    def take_changes(self) -> list[PlanChange]:
        """The plan changes made since the last call, in order, in driver time."""
        return self._relay.take_changes()

    def take_corrections(self) -> list[Correction]:
        """The counter corrections made since the last call (for the log)."""
        return self._relay.take_corrections()

    def take_limit_stops(self) -> list[LimitStop]:
        """The moves planned to stop at a soft limit since the last call (for the log)."""
        return self.engine.take_limit_stops()

    def take_uncertain(self) -> list[Uncertain]:
        """The runs that made a position uncertain since the last call (for the log)."""
        return self._counters.take_notes()

    def take_answers(self) -> list[tuple[int, Outcome]]:
        """Held lines' outcomes (never ``Held``), by ticket, in order."""
        answers, self._answers = self._answers, []
        return answers

    def take_shifts(self) -> list[int]:
        """Each shift of the time line since the last call, in nanoseconds: one
        per advance that reached its instant (a catch-up's add up to one)."""
        shifts, self._shifts = self._shifts, []
        return shifts

    # -- lines ----------------------------------------------------------------------

    def line(self, line: bytes | str | Overlong, now_ns: int) -> Outcome:
        """Parse one client line and apply it at the instant it takes effect."""
        self._now_ns = max(self._now_ns, now_ns)
        read = read_line(line, self.engine.arm)  # engine/reading.py
        if isinstance(read, Error):
            if not self._behind:
                self._behind = not self._advance()
            return Rejected(read, None)
        if self._behind or self._held:  # a server word waits its turn like any line
            return self._hold(read) if isinstance(read, WORDS) else self.command(read, now_ns)
        outcome = self._try(read)  # the usual path: nothing waits
        return self._hold(read) if outcome is None else outcome

    def command(self, command: Command, now_ns: int) -> Outcome:
        """Apply one parsed command (from ``protocol.parse`` for this arm)."""
        self._now_ns = max(self._now_ns, now_ns)
        if self._behind or self._held:
            if not empties_chain(command):
                return self._hold(command)
            self._drop_behind(command)
            if self._behind or self._held:
                return self._hold(command)  # a held line queued more instant sets
        outcome = self._try(command)
        return self._hold(command) if outcome is None else outcome

    def handle_timer(self, now_ns: int) -> None:
        """Let time pass to ``now_ns``: the engine's own decisions, a turn of
        the catch-up, then a turn's worth of held lines."""
        self._now_ns = max(self._now_ns, now_ns)
        self._behind = not self._advance()
        if not self._behind:
            self._home_step()
            self._release(HELD_PER_TURN)

    def answer(self, line: bytes | str | Overlong, now_ns: int) -> Reply:
        """The reply of a line in virtual time (``simulate``): a robot that
        re-initialises at once; with no budget, nothing is ever held."""
        outcome = self.line(line, now_ns)
        if isinstance(outcome, Waiting):
            return self.reinit_done(None)
        assert not isinstance(outcome, Held), "answer() is for sessions with no budget"
        return outcome.reply

    def advance(self, now_ns: int) -> bool:
        """Let time pass to ``now_ns`` (a turn's worth of sets at most);
        ``False``: the engine is behind (``handle_timer`` goes on)."""
        self._now_ns = max(self._now_ns, now_ns)
        self._behind = not self._advance()
        return not self._behind

    def release(self, reply: Error) -> None:
        """Answer every held line ``reply`` (a shutdown, the step clock gone)."""
        while self._held:
            ticket, command = self._held.popleft()
            self._answers.append((ticket, Rejected(reply, command_of(command))))
        if self._home_runs.cancel(self.engine, "a shutdown") is not None:
            self._end_homing(reply)

    # -- the robot's side --------------------------------------------------------------

    def reinit_done(self, error: str | None) -> Reply:
        """The robot's re-init after ``R!!`` is over: ``error`` says why it failed."""
        self._reinits = max(0, self._reinits - 1)
        if error is not None:
            self._fault = f"re-init failed: {error}"
            return Error(f"re-init failed: {error}")
        self._fault = None
        return OK

    def driver_done(self, done: Iterable[RunDone]) -> None:
        """The driver reports runs over, with the steps really made."""
        self._relay.driver_done(done)

    def robot_silent(self, why: str, progress: Mapping[int, int] | None, now_ns: int) -> None:
        """The driver has said nothing for too long (its step process may be
        frozen): every motor stops in the plan, so the counters count no
        further; each run it has not reported over counts what it last said
        (``progress``: run id -> steps made; a run it did not name, none),
        its motor uncertain by an unknown amount, until it reports (its
        counts then replace these) or is found gone (``robot_lost``)."""
        self.robot_fault(why, now_ns)
        self._relay.silent(progress)

    def robot_lost(self, why: str, progress: Mapping[int, int] | None, now_ns: int) -> None:
        """The driver is gone for good (its step process died or was killed at
        ``now_ns``): every motor stops in the plan, and each run it had not
        reported over counts what it last reported (``progress``: run id ->
        steps made, as the driver said last; a run it did not name made none
        by then), marked uncertain by what it may have made since, up to the
        steps due by ``now_ns``. Without ``progress`` (it never reported) each
        run counts the steps due by then, bounded by as many (a run not yet
        due made none: exact)."""
        self.robot_fault(why, now_ns)
        self._relay.lost(progress, now_ns)

    def robot_fault(self, why: str, now_ns: int) -> None:
        """The robot failed: it has stopped every motor; so does the plan."""
        self._fault = why
        self._cancel_homing(f"a robot fault: {why}")
        self.halt(now_ns)

    def halt(self, now_ns: int) -> None:
        """Stop every motor at once (shutdown, faults, internal errors).

        The engine is brought up to now (a chain of sets that take no time
        still due after a turn's worth is dropped, not worked through: that
        could take seconds), then the driver is told ``Halt``, after every run
        that started, so none of them outlives it; the engine then stops.
        Steps the engine counted but the driver never made are corrected when
        the driver reports its runs over.
        """
        self._now_ns = max(self._now_ns, now_ns)
        self._cancel_homing("a halt (every motor stopped)")
        reached = self._advance()
        self._expect_halt()
        engine = self.engine
        if not reached:
            engine.drop_chain()
            engine.advance(max(engine.now_ns, self.engine_ns(self._now_ns)))
        self._behind = False
        self._tail = None
        engine.halt_motions()  # at once, ramps or not (decisions.md 8)
        engine.execute(_STOP_ALL)

    # -- internals ------------------------------------------------------------------------

    def _try(self, command: Command | Word, ticket: int | None = None) -> Outcome | None:
        """``command`` applied now; ``None`` if the engine must catch up first.

        ``ticket``: the line's, if it was held (a ``HOME`` answers by it)."""
        if not self._advance():
            self._behind = True
            return None
        if isinstance(command, WORDS):
            return self._answer_word(command, ticket)
        engine = self.engine
        if isinstance(command, SpecialAction):
            if command.kind is SpecialKind.REINIT:
                self._cancel_homing("R!!")
                # decisions.md 4: every motor stops, the chain empties, *then*
                # the re-init order: the driver stops at once (not one lead
                # later), and the counters are corrected to the steps it made.
                self._expect_halt()
                engine.execute(command)
                self._reinits += 1
                return Waiting(command)
            if command.kind is not SpecialKind.INFO:
                self._tail = None  # C!! moves counter 0 under a queued I
            return Accepted(engine.execute(command), command)
        if self._reinits:
            # The robot is re-initialising (a board reconnecting can take
            # seconds): nothing it is sent meanwhile could be on time.
            return Rejected(REINITIALISING, command)
        if self._fault is not None:
            return Rejected(self._fault_error(), command)
        if self._home_runs.active:
            if not is_stop(command):
                return Rejected(HOMING_IN_PROGRESS, command)
            self._cancel_homing("a stop", slowing=True)
        refusal = self._rate_limit.refusal(engine, command)
        if refusal is not None:
            return Rejected(refusal, command)
        tail = None
        if engine.limited:
            refusal, tail = chain_error(engine, list(engine.homed()), command, self._tail)
            if refusal is not None:
                return Rejected(refusal, command)
        reply = engine.execute(command)
        if isinstance(reply, Error):
            return Rejected(reply, command)  # the chain is full
        self._home_runs.settle(engine)  # a stop may have left a watched motor at rest
        self._tail = tail
        return Accepted(reply, command)

    def _answer_word(self, word: Word, ticket: int | None) -> Outcome:
        if isinstance(word, HomeSwitch):
            return self._home(word, ticket)
        if isinstance(word, HomeHere) and self._home_runs.active:
            return Rejected(HOMING_IN_PROGRESS, None)
        reply = words.answer(
            self.engine,
            word,
            fault=self._fault,
            reiniting=self.reiniting,
            uncertain=self.uncertainty(),
        )
        if isinstance(reply, Error):
            return Rejected(reply, None)
        if isinstance(word, HomeHere):
            for motor in word.motors:  # its position is known again: set by hand
                self._counters.clear(motor)
        self._tail = None  # HOME HERE moves positions and limits under the queue
        return Answered(reply)

    # -- homing on switches (engine/homing.py) -----------------------------------------

    def _home(self, word: HomeSwitch, ticket: int | None) -> Outcome:
        """``HOME``: checked, then begun; its ``Held`` ticket is answered once it is over."""
        if self._home_runs.active:
            return Rejected(HOMING_IN_PROGRESS, None)
        refusal = words.home_switch(word, self.arm)
        if refusal is None and self._reinits:
            refusal = REINITIALISING
        if refusal is None and self._fault is not None:
            refusal = self._fault_error()
        if refusal is None and not self._robot:
            refusal = NO_SWITCHES_HERE
        if refusal is not None:
            return Rejected(refusal, None)
        if ticket is None:
            self._tickets += 1
            ticket = self._tickets
        self._tail = None  # homing moves positions and limits under the queue
        self._home_runs.begin(self.arm, word.motors, ticket)
        self._home_step()  # the chain stops; the first group seeks
        return Held(ticket, None)

    def _home_step(self) -> None:
        reply = self._home_runs.step(self.engine, self._counters)
        if reply is not None:
            self._end_homing(reply)

    def _end_homing(self, reply: Reply) -> None:
        ticket = self._home_runs.end(self._counters.in_driver)
        self._tail = None
        outcome: Outcome = Rejected(reply, None) if isinstance(reply, Error) else Answered(reply)
        self._answers.append((ticket, outcome))

    def _cancel_homing(self, why: str, *, slowing: bool = False) -> None:
        """A stop, ``R!!``, a fault or a halt: the ``HOME`` under way is answered
        ``ERR``. ``slowing``: a stop, after which a ramped motor slows down
        toward its switch, still watched (engine/home_runs.py)."""
        reply = self._home_runs.cancel(self.engine, why, slowing=slowing)
        if reply is not None:
            self._end_homing(reply)

    def _fault_error(self) -> Error:
        return Error(f"robot fault: {self._fault}; send R!! to re-initialise it")

    def _advance(self) -> bool:
        """Bring the engine up to the caller's now, a turn's worth of sets at most.

        With a robot, a set over before the caller's now (its start, reached
        late, is in the past for the driver) starts now instead: the time
        line shifts by the lateness (decisions.md 3, "No burst, ever").
        """
        engine = self.engine
        target = self._now_ns + self.lead_ns - self._relay.shift_ns  # engine_ns(now)
        target = max(target, engine.now_ns)
        if self._robot:
            over = engine.set_over_ns()
            if over is not None and over < target - self.lead_ns:
                late = target - over
                self._relay.shift_ns += late
                self._unreported_shift_ns += late
                target = over
        reached = engine.advance(target, max_sets=self._sets_per_turn)
        if reached and self._unreported_shift_ns:
            self._shifts.append(self._unreported_shift_ns)
            self._unreported_shift_ns = 0
        return reached

    def _hold(self, command: Command | Word) -> Held:
        self._tickets += 1
        self._held.append((self._tickets, command))
        return Held(self._tickets, command_of(command))

    def _release(self, count: int) -> None:
        """Apply up to ``count`` held lines, in order, while the engine keeps up."""
        held = self._held
        for _ in range(count):
            if not held:
                return
            ticket, command = held[0]
            outcome = self._try(command, ticket)
            if outcome is None:
                return  # behind again: first in line still
            held.popleft()
            if not isinstance(outcome, Held):  # a HOME begun: answered once it is over
                self._answers.append((ticket, outcome))

    def _drop_behind(self, command: Command) -> None:
        """A cancel or ``R!!`` while behind: drop the chain where the engine
        stands, halting every motor (the sets still due were never sent, so no
        motor made them), then answer every held line, in order.

        A cancel never stops a moving ramped motor dead (decisions.md 8): with
        one, nothing is halted; the motors are stopped there as by the
        cancel, the ramped ones slowing to rest."""
        if self._behind:
            engine = self.engine
            slow = isinstance(command, ChainModifier) and any(
                engine.motion(motor) for motor in MOTORS
            )
            if not slow:
                self._expect_halt()
            engine.drop_chain(halt=not slow)
            self._tail = None
            self._behind = False
        self._release(len(self._held))

    def _expect_halt(self) -> None:
        """``Halt`` to the driver; the runs it cuts short are expected to differ."""
        if self._robot:
            self._relay.halt(self.engine.live_runs())

    def _move_counter(self, motor: Motor, counted: int, moved: int) -> None:
        """A correction (engine/relay.py): the counter moves, and the queued tail with it."""
        self.engine.correct(motor, counted, moved)
        self._tail = None


__all__ = ["HELD_PER_TURN", "REINITIALISING", "SETS_PER_TURN", "Session", "Uncertain"]
