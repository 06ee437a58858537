"""Hands every step of the engine's plan to the robot, given the time.

How this works. The dispatcher owns the engine and listens to it: a started
instruction with a run queues that run for its motor; a stopped one shortens
the queued run to the steps it really has. A heap holds each busy motor's next
due step. ``poll(now)`` first lets the engine reach ``now`` (so set ends and
cancels cut runs before any step past them goes out), then hands over every
step due by ``now``, in time order. ``command(line, now)`` does the same, then
applies the line.

Invariants (with time only going forward):
- after ``poll`` or ``command`` at ``now``, every step due at or before ``now``
  has been handed over and none due after;
- so each motor's engine counter equals the signed sum of the steps the robot
  got, and after a cancel at ``t`` no step due after ``t`` is ever delivered;
- each motor's steps reach the robot in due order.

Time is passed in: this module reads no clock and can be tested exactly.
"""

from __future__ import annotations

import heapq
import logging
from collections import deque
from dataclasses import dataclass

from halfstep.engine.engine import Engine
from halfstep.engine.events import Event, InstructionStarted, InstructionStopped
from halfstep.engine.motion import Run
from halfstep.errors import ProtocolError
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.lines import Overlong
from halfstep.protocol.model import MOTORS, ChainModifier, Motor, SpecialAction, SpecialKind
from halfstep.protocol.parser import parse
from halfstep.protocol.replies import OK, Error, Reply
from halfstep.robots.base import Robot, RobotError

log = logging.getLogger(__name__)

_STOP_ALL = parse("C!W!A,N,S,0,1")  # every motor stops now; the set is over at once
# Past this many heap entries (six at most are live) the stale ones are dropped.
_HEAP_COMPACT_AT = 64


@dataclass(slots=True)
class _Pending:
    run: Run
    delivered: int = 0

    def next_due(self) -> int | None:
        count = self.run.count
        if count is not None and self.delivered >= count:
            return None
        return self.run.first_ns + self.delivered * self.run.interval_ns


class StepDispatcher:
    """The engine plus the robot, kept in step by the time passed in."""

    def __init__(self, arm: ArmSpec, robot: Robot, now_ns: int) -> None:
        self._robot = robot
        self._pending: list[deque[_Pending]] = [deque() for _ in MOTORS]
        self._heap: list[tuple[int, int]] = []  # (due_ns, motor); stale entries skipped
        self._scheduled: list[int | None] = [None] * len(MOTORS)  # the live entry per motor
        self._maybe_idle: set[Motor] = set()
        self._fault: str | None = None
        self.steps_delivered = 0
        self.engine = Engine(arm, now_ns, listener=self._on_event)

    @property
    def robot(self) -> Robot:
        return self._robot

    @property
    def fault(self) -> str | None:
        """Why the robot failed, until ``R!!`` recovers it; ``None`` when fine."""
        return self._fault

    # -- the shell's entry points -----------------------------------------

    def poll(self, now_ns: int) -> None:
        """Bring engine and robot up to ``now_ns``."""
        self.engine.advance(now_ns)
        self._deliver(now_ns)

    def command(self, line: bytes | str | Overlong, now_ns: int) -> Reply:
        """Apply one client line at ``now_ns`` and return its reply."""
        self.poll(now_ns)
        if isinstance(line, Overlong):
            return Error(line.message)
        text = line.decode("latin-1") if isinstance(line, bytes) else line
        try:
            command = parse(text, self.engine.arm)
        except ProtocolError as error:
            return Error(str(error))
        if isinstance(command, SpecialAction) and command.kind is SpecialKind.REINIT:
            return self._reinit(now_ns)
        if self._fault is not None and isinstance(command, ChainModifier):
            return Error(f"robot fault: {self._fault}; send R!! to re-initialise it")
        reply = self.engine.apply(command, now_ns)
        self._deliver(now_ns)
        return reply

    def next_wake_ns(self) -> int | None:
        """When ``poll`` next has something to do, or ``None``."""
        heap = self._heap
        while heap and self._scheduled[heap[0][1]] != heap[0][0]:
            heapq.heappop(heap)  # stale (a cut run's next step): no reason to wake
        wake = self.engine.next_deadline()
        if heap and (wake is None or heap[0][0] < wake):
            wake = heap[0][0]
        return wake

    def internal_error(self, now_ns: int, error: Exception) -> None:
        """A bug (any exception that is not bad input or a robot fault).

        The motors stop before anything else; then it is logged loudly and
        the engine is halted. Shared by every step clock, so they all react
        to a bug the same way. Never raises.
        """
        try:
            self._robot.stop()
        except Exception:
            log.critical("the robot's stop failed too", exc_info=True)
        log.critical("internal error; stopping every motor", exc_info=error)
        try:
            self.halt(now_ns, "internal error")
        except Exception:
            log.critical("could not halt the engine cleanly", exc_info=True)

    def halt(self, now_ns: int, why: str) -> None:
        """Stop every motor now (shutdown, internal errors); the robot first.

        The engine stops at the last instant handed over, not at ``now_ns``:
        steps that fell due since were never made, so the counters must not
        count them.
        """
        self._robot.stop()
        log.warning("all motors stopped: %s", why)
        try:
            self.engine.apply(_STOP_ALL, self.engine.now_ns)
        finally:
            self._drop_pending()

    # -- internals ----------------------------------------------------------

    def _reinit(self, now_ns: int) -> Reply:
        self.engine.apply(parse("R!!"), now_ns)
        self._deliver(now_ns)
        try:
            self._robot.reinit()
        except RobotError as error:
            self._fault = f"re-init failed: {error}"
            log.error("robot re-init failed: %s", error)
            return Error(f"re-init failed: {error}")
        if self._fault is not None:
            log.info("robot recovered by re-init")
        self._fault = None
        return OK

    def _on_event(self, event: Event) -> None:
        if isinstance(event, InstructionStarted):
            if event.run is not None:
                queue = self._pending[event.motor]
                queue.append(_Pending(event.run))
                if len(queue) == 1:
                    self._schedule(event.motor)
        elif isinstance(event, InstructionStopped) and event.run is not None:
            for pending in self._pending[event.motor]:
                if pending.run.run_id == event.run.run_id:
                    pending.run = event.run
                    self._schedule(event.motor)
                    break

    def _deliver(self, now_ns: int) -> None:
        heap = self._heap
        scheduled = self._scheduled
        while heap and heap[0][0] <= now_ns:
            due_ns, index = heapq.heappop(heap)
            if scheduled[index] != due_ns:
                continue  # stale: the motor was rescheduled since
            scheduled[index] = None
            motor = MOTORS[index]
            queue = self._pending[motor]
            if not queue or queue[0].next_due() != due_ns:
                self._schedule(motor)
                continue
            pending = queue[0]
            try:
                self._robot.step(motor, pending.run.direction, due_ns)
            except RobotError as error:
                self._on_fault(now_ns, f"motor {motor.value}: {error}")
                return
            pending.delivered += 1
            self.steps_delivered += 1
            self._schedule(motor)
        self._release_idle()

    def _schedule(self, motor: Motor) -> None:
        """Make the heap hold exactly ``motor``'s next due step, if any."""
        queue = self._pending[motor]
        while queue and queue[0].next_due() is None:
            queue.popleft()
        due = queue[0].next_due() if queue else None
        if due != self._scheduled[motor]:
            self._scheduled[motor] = due
            if due is not None:
                heap = self._heap
                heapq.heappush(heap, (due, motor.value))
                if len(heap) > _HEAP_COMPACT_AT:
                    # Stale entries below a live top are never popped until
                    # due: rebuild from the live ones, in place (callers
                    # hold the list).
                    heap[:] = [(d, m) for m, d in enumerate(self._scheduled) if d is not None]
                    heapq.heapify(heap)
        if due is None:
            self._maybe_idle.add(motor)

    def _release_idle(self) -> None:
        """Tell the robot which motors have nothing left to do.

        Done once a whole poll or command is through, so a motor whose run is
        replaced at once by another is not released in between.
        """
        while self._maybe_idle:
            motor = self._maybe_idle.pop()
            if not self._pending[motor] and self.engine.plan()[motor] is None:
                try:
                    self._robot.idle(motor)
                except RobotError as error:
                    self._on_fault(self.engine.now_ns, f"motor {motor.value}: {error}")
                    return

    def _on_fault(self, now_ns: int, why: str) -> None:
        self._fault = why
        log.error("robot fault, stopping every motor: %s", why)
        self.halt(now_ns, f"robot fault: {why}")

    def _drop_pending(self) -> None:
        for queue in self._pending:
            queue.clear()
        self._heap.clear()
        self._scheduled = [None] * len(MOTORS)
        self._maybe_idle.clear()
