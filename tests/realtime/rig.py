"""The whole path from a line to a step, in virtual time, exactly.

``Rig`` is what ``StepClock`` and the step process do, with a clock the test
owns: a line arriving at ``t`` is applied by the ``Planner`` at ``t + lead``;
its plan changes reach the robot (a ``StepTimer`` on a recording
``SimRobot``, through ``LocalExecutor``) at ``t``, or later when the test
injects a delay; the planner is woken one lead before each of its deadlines,
as the step clock's timer does; reports go back at once.
"""

from __future__ import annotations

from halfstep.engine.plan import PlanChange, Planner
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
    ) -> None:
        self.now_ns = 0
        self.lead_ns = lead_ns
        self.robot = robot if robot is not None else SimRobot(self.clock, record=True)
        self.timer = StepTimer(self.robot, work_clock_ns=self.clock)
        self.executor = LocalExecutor(self.timer, self.clock)
        self.executor.listen(self)
        self.executor.open()
        self.planner = Planner(arm, lead_ns, max_step_rate=max_step_rate)
        self.delay_ns = 0  # plan changes reach the robot this much later (a stall)
        self._in_flight: list[tuple[int, list[PlanChange]]] = []
        self.faults: list[str] = []

    def clock(self) -> int:
        return self.now_ns

    # the executor's listener

    def on_reports(self, reports: list[Report]) -> None:
        for report in reports:
            if isinstance(report, Done):
                self.planner.driver_done(report.runs)
            elif isinstance(report, Fault):
                self.faults.append(report.message)
                self.planner.robot_fault(report.message, self.now_ns + self.lead_ns)
        self._send()

    def on_dead(self, why: str) -> None:  # pragma: no cover - no process here
        raise AssertionError(why)

    # driving

    def line(self, text: bytes | str | Overlong, at_ns: int) -> Reply:
        """``text`` arrives at ``at_ns``; its reply (``R!!``: after the re-init)."""
        self.run_to(at_ns)
        reply, outcome = self.planner.line(text, at_ns + self.lead_ns)
        self._send()
        if outcome.value == "reinit":
            error, reports = self.executor.host.reinit()
            self.on_reports(reports)
            reply = self.planner.reinit_done(error)
        return reply

    def run_to(self, end_ns: int) -> None:
        """Let time pass to ``end_ns``: planner ticks, deliveries, robot steps."""
        while True:
            wake = self._next_event()
            if wake is None or wake > end_ns:
                break
            self._at(wake)
        self._at(end_ns)

    def _next_event(self) -> int | None:
        candidates = []
        deadline = self.planner.next_deadline()
        if deadline is not None:
            candidates.append(max(deadline - self.lead_ns, self.now_ns))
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
        self.planner.advance(self.now_ns + self.lead_ns)
        self._send()
        self.executor.run_until(self.now_ns)

    def _send(self) -> None:
        changes = self.planner.take_changes()
        if not changes:
            return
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
        return self.planner.engine.counters()

    def made(self) -> list[int]:
        """Each motor's net steps the robot really made."""
        return list(self.robot.positions)
