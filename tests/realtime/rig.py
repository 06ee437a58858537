"""The whole path from a line to a step, in virtual time, exactly.

``Rig`` is the ``Session`` (the one engine ``serve`` runs), an in-process
executor (``LocalExecutor``: a ``StepTimer`` on a recording ``SimRobot``) and
a number for the time: what the step clock's thin shell does, with a clock
the test owns. As in ``serve``, the session's step-rate limit is the one the
executor's robot declares. A line arriving at ``t`` is given to the session at ``t``
(it takes effect one lead later); the session is woken when it asks
(``next_timer_ns``), as the shell's one timer does; plan changes reach the
robot at once, or later when the test injects a delay; reports go back at
once. ``turn_ns`` is what one turn of a catch-up costs (0: nothing).
"""

from __future__ import annotations

from collections.abc import Iterable

from halfstep.config import Config
from halfstep.config.sim import SimSettings
from halfstep.engine.outcomes import Accepted, Answered, Held, Outcome, Rejected, Waiting
from halfstep.engine.plan import PlanChange
from halfstep.engine.session import Session
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec
from halfstep.protocol.lines import Overlong
from halfstep.protocol.replies import Reply
from halfstep.realtime import Done, Fault, LocalExecutor
from halfstep.realtime.host import Report
from halfstep.robots import SimRobot, StepTimer

MS = 1_000_000
US = 1_000
LEAD = 3 * MS


class Rig:
    def __init__(
        self,
        *,
        lead_ns: int = LEAD,
        arm: ArmSpec = DEFAULT_ARM,
        robot: SimRobot | None = None,
        max_step_rate: int | None = None,
        sets_per_turn: int | None = None,
        turn_ns: int = 0,
    ) -> None:
        self.now_ns = 0
        self.lead_ns = lead_ns
        self.turn_ns = turn_ns
        self.robot = robot if robot is not None else SimRobot(self.clock, record=True)
        rate = {} if max_step_rate is None else {"max_step_rate": max_step_rate}
        self.timer = StepTimer(self.robot, work_clock_ns=self.clock, **rate)
        self.executor = LocalExecutor(self.timer, self.clock)
        self.executor.listen(self)
        self.executor.open()
        self.session = Session(
            arm,
            0,
            lead_ns=lead_ns,
            max_step_rate=self.executor.hello.max_step_rate,
            sets_per_turn=sets_per_turn,
        )
        self.delay_ns = 0  # plan changes reach the robot this much later (a stall)
        self._in_flight: list[tuple[int, list[PlanChange]]] = []
        self.faults: list[str] = []
        self.answers: dict[int, Outcome] = {}  # held lines' outcomes, by ticket
        self.shifts: list[int] = []  # the session's late-set shifts, in order
        self.sent: list[list[PlanChange]] = []  # each batch the session handed out

    def clock(self) -> int:
        return self.now_ns

    # the executor's listener

    def on_reports(self, reports: list[Report]) -> None:
        for report in reports:
            if isinstance(report, Done):
                self.session.driver_done(report.runs)
            elif isinstance(report, Fault):
                self.faults.append(report.message)
                self.session.robot_fault(report.message, self.now_ns)
        self._send()

    def on_dead(self, why: str) -> None:  # pragma: no cover - no process here
        raise AssertionError(why)

    # driving

    def play(self, script: Iterable[tuple[int, str, int]]) -> int:
        """Each ``(gap, line, delay)``: the line ``gap`` after the one before,
        its plan changes reaching the robot ``delay`` late; then every motor
        stopped 1 ms after the last, on time. The last line's instant."""
        now = 0
        for gap, text, delay in script:
            now += gap
            self.delay_ns = delay
            self.line(text, now)
        self.delay_ns = 0
        self.line("C!W!A,N,H,0,1", now + MS)
        return now

    def line(self, text: bytes | str | Overlong, at_ns: int) -> Reply:
        """``text`` arrives at ``at_ns``; its reply (``R!!``: after the re-init;
        a held line: once the catch-up has answered it)."""
        self.run_to(at_ns)
        outcome = self.session.line(text, at_ns)
        self._send()
        while isinstance(outcome, Held):
            if outcome.ticket in self.answers:
                outcome = self.answers.pop(outcome.ticket)
            else:
                self._at(self._next_event() or self.now_ns)
        return self._reply(outcome)

    def submit(self, text: bytes | str | Overlong, at_ns: int) -> Outcome:
        """``text`` arrives at ``at_ns``: its outcome at once, without waiting
        for a held reply (it comes in ``answers``, by ticket, as time passes)."""
        self.run_to(at_ns)
        outcome = self.session.line(text, at_ns)
        self._send()
        return outcome

    def deliver(self) -> None:
        """Hand out what the session has for the robot and the test now (after
        calling the session directly)."""
        self._send()

    def _reply(self, outcome: Outcome) -> Reply:
        if isinstance(outcome, Accepted | Rejected | Answered):
            return outcome.reply
        assert isinstance(outcome, Waiting), outcome
        error, reports = self.executor.host.reinit()
        self.on_reports(reports)
        return self.session.reinit_done(error)

    def run_to(self, end_ns: int) -> None:
        """Let time pass to ``end_ns``: session timers, deliveries, robot steps."""
        while True:
            wake = self._next_event()
            if wake is None or wake > end_ns:
                break
            self._at(wake)
        self._at(end_ns)

    def _next_event(self) -> int | None:
        candidates = []
        wake = self.session.next_timer_ns()
        if wake is not None:
            if self.session.behind:
                wake = self.now_ns + self.turn_ns  # the next turn, after this one's work
            candidates.append(max(wake, self.now_ns))
        if self._in_flight:
            candidates.append(self._in_flight[0][0])
        wake = self.executor.host.next_wake_ns()
        if wake is not None:
            candidates.append(max(wake, self.now_ns))
        return min(candidates) if candidates else None

    def _at(self, t_ns: int) -> None:
        self.now_ns = max(self.now_ns, t_ns)
        while self._in_flight and self._in_flight[0][0] <= self.now_ns:
            _, changes = self._in_flight.pop(0)
            self.executor.send(changes)
        self.session.handle_timer(self.now_ns)
        self._send()
        self.executor.run_until(self.now_ns)

    def _send(self) -> None:
        self.answers.update(self.session.take_answers())
        self.shifts += self.session.take_shifts()
        changes = self.session.take_changes()
        if not changes:
            return
        self.sent.append(changes)
        if self.delay_ns or self._in_flight:
            # One channel, in order: a message never overtakes an earlier one.
            at = self.now_ns + self.delay_ns
            if self._in_flight:
                at = max(at, self._in_flight[-1][0])
            self._in_flight.append((at, changes))
        else:
            self.executor.send(changes)

    # what the test checks

    @property
    def counters(self) -> tuple[int, ...]:
        return self.session.engine.counters()

    def made(self) -> list[int]:
        """Each motor's net steps the robot really made."""
        return list(self.robot.positions)


def switched_rig(cfg: Config) -> Rig:
    """A ``Rig`` on ``cfg``'s arm, its simulated robot with ``cfg``'s ``sim`` switches."""
    rig = Rig(arm=cfg.arm)
    settings = cfg.robot_settings["sim"]
    assert isinstance(settings, SimSettings)
    rig.robot.switches[:] = settings.switches
    return rig
