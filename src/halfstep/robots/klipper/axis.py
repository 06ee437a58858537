"""One motor on the MCU: its runs, its queue of steps, and how it stops.

How this works. An ``Axis`` is one motor's runs, and its stepper and
trsync on the MCU (``feed.StepFeed``, which sends the steps). It is told
the plan (``start``, ``cut``, ``halt``), the MCU's answers
(``on_trsync_state``, ``on_position``) and the time (``service``, which
also tops up the MCU's queue); it answers with commands through the
context's ``send`` and files the runs that end, and any fault, in the
context's ``Reports``. It reads no clock and touches no port: every
instant is an argument, and the MCU's clock is the context's ``ClockSync``.

The stop state machine (``StopState``):

- ``IDLE``: steps flow. A cut of steps the MCU holds already moves the
  trsync's timeout to the tick between the last step kept and the next
  (``trsync_set_timeout``): ``CUTTING``. A cut that comes too late for
  that, or a halt of a motor with steps queued, triggers the trsync at once
  (``trsync_trigger``): ``TRIGGERED``. A trsync report nobody asked for
  while steps are queued is the dead man's switch (a fault): ``POSITION``.
- ``CUTTING``: the MCU reports the stop at the cut's tick: what it made is
  known from the ticks, so the runs after the cut resume at once (``IDLE``)
  while the position asked (``stepper_get_position``) confirms the count
  of the runs the cut ends (``verify``, pending beside ``IDLE``).
- ``TRIGGERED``: the report of the stop comes back: ``POSITION``, the
  position is asked.
- ``POSITION``: the position comes back; the steps it shows are shared
  among the runs in their order; those a stop ends are reported, the rest
  are sent again: ``IDLE``.
- Any answer awaited for ``RETRY_NS`` is asked again (MCU responses are
  never sent again by the link).

Homing runs, which the MCU's endstop stops at the switch, and reading the
switch are ``endstop.py``'s (``Switch``, the switch half of an ``Axis``).

Invariants: ``base_pos`` plus the signed ``queued`` steps of ``runs`` is
where the MCU's position will be once it has made every step sent; only
the answer to the latest question counts (``triggers_asked``,
``positions_asked``: one asked again may be answered twice).
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field
from enum import Enum

from halfstep.config.klipper import KlipperMotor
from halfstep.engine.plan import Run, RunCut
from halfstep.protocol.model import Motor
from halfstep.robots.klipper.endstop import Switch
from halfstep.robots.klipper.feed import REASON_ENDSTOP, StepFeed
from halfstep.robots.klipper.runstate import MS, AxisContext, RunState

log = logging.getLogger(__name__)

# Runs are reported over once their last step's tick has passed on the
# clock estimate (the robot contract: a run ends at its last step). The
# estimate is within microseconds of the MCU's clock; if the MCU shut down in
# that instant, the last step would be counted though not made.
DONE_MARGIN_NS = 0
# How often the driver wakes while motors move, to top up the MCU's queue.
SERVICE_NS = 5 * MS
# Answers an axis waits for (position, trigger) are asked again after this
# (MCU responses are never sent again; on USB they are not lost in practice).
RETRY_NS = 250 * MS
# trsync reasons (ours; the MCU only echoes them).
REASON_CUT = 1
REASON_STOP = 3  # (2: feed.REASON_DEADMAN; 4: feed.REASON_ENDSTOP; 5: endstop.REASON_HOMING_OVER)


class StopState(Enum):
    """Where an axis is in stopping (the module's docstring has the transitions)."""

    IDLE = "idle"  # steps flow normally
    CUTTING = "cutting"  # the trsync's timeout is set at a cut's tick
    TRIGGERED = "triggered"  # a trigger is sent, its report awaited
    POSITION = "position"  # stopped; the position is asked


@dataclass(slots=True)
class Axis(Switch):
    """One motor: a stepper and a trsync on the MCU, or unwired (counted by time)."""

    motor: Motor
    settings: KlipperMotor | None
    ctx: AxisContext
    feed: StepFeed = field(init=False)  # the stepper and trsync on the MCU
    enable: int | None = None
    runs: deque[RunState] = field(default_factory=deque)
    state: StopState = StopState.IDLE
    cut_tick: int | None = None
    asked_ns: int = 0  # when the awaited answer was asked for
    stop_tick: int = 0  # the trigger's tick, known or estimated
    base_pos: int = 0  # the MCU position before the first run in ``runs``
    position: int | None = None  # an answer to stepper_get_position
    verify: tuple[int, list[RunState]] | None = None  # expected position, runs it ends
    triggers_asked: int = 0
    positions_asked: int = 0
    # The switch's pin as the MCU last read it (endstop_query_state), if asked.
    switch_pin: int | None = None

    def __post_init__(self) -> None:
        self.feed = StepFeed(self.motor, self.ctx)
        endstop = self.settings.endstop if self.settings is not None else None
        if endstop is not None:
            self.feed.pressed_value = endstop.pressed_value

    @property
    def wired(self) -> bool:
        return self.settings is not None

    @property
    def busy(self) -> bool:
        """Runs to make, a stop under way or an answer awaited."""
        return bool(self.runs) or self.state != StopState.IDLE or self.verify is not None

    @property
    def stopping(self) -> bool:
        """A stop under way, or its position awaited."""
        return self.state != StopState.IDLE or self.verify is not None

    # -- the plan --------------------------------------------------------------------

    def start(self, run: Run, to_switch: bool = False) -> None:
        """A run to make; ``to_switch``: a homing run, which the MCU's endstop
        stops at the switch (a motor without one makes it as any other)."""
        value = 1 if run.direction > 0 else 0
        if self.settings is not None and self.settings.invert_dir:
            value ^= 1
        rs = RunState(run, 1 if value else -1, value, run.count)
        rs.to_switch = to_switch and self.endstop is not None
        self.runs.append(rs)

    def cut(self, cut: RunCut, now_ns: int) -> None:
        index = next((i for i, rs in enumerate(self.runs) if rs.run.run_id == cut.run_id), None)
        if index is None:
            return  # over already (reported)
        rs = self.runs[index]
        rs.cut = True
        if rs.limit is None or cut.count < rs.limit:
            rs.limit = cut.count
        if not self.wired:
            return
        if rs.sensed:
            # A stop during a homing run: the switch no longer stops it (its
            # end still asks the trsync whether it did before the stop).
            self.feed.disarm_endstop()
        later = [r for r in list(self.runs)[index + 1 :] if r.queued]
        if rs.queued <= rs.limit and not later:
            return  # the normal path: nothing past the cut was sent
        if self.state in (StopState.TRIGGERED, StopState.POSITION):
            return  # stopping already; what was dropped is sent again, cut
        sync = self.ctx.sync
        keep = rs.limit
        if keep >= 1:
            before = rs.tick_of(keep)
        elif rs.ticks is not None and rs.ticks.segments:
            first = rs.ticks.segments[0]
            before = first.first_tick - first.interval
        else:
            before = int(sync.tick_at(now_ns))
        if keep < rs.queued:
            after = rs.tick_of(keep + 1)
        else:
            after = later[0].tick_of(1) if later else before + 2
        cut_tick = before + max(1, (after - before) // 2)
        pending = self.cut_tick if self.state == StopState.CUTTING else None
        if pending is not None and pending <= cut_tick:
            return  # the motor stops earlier already
        if cut_tick > sync.tick_at(now_ns + self.ctx.margin_ns()):
            self.state = StopState.CUTTING
            self.cut_tick = cut_tick
            self.asked_ns = now_ns
            self.feed.set_timeout(cut_tick)
        else:
            self._trigger(now_ns, REASON_CUT)

    def halt(self, now_ns: int) -> None:
        """Every run ends with the steps it makes before the stop."""
        if not self.wired:
            # Counted by time: the steps due by now (within any cut) were made.
            while self.runs:
                rs = self.runs.popleft()
                self.ctx.reports.add(rs.done(rs.due_by(now_ns)))
            return
        for rs in self.runs:
            rs.halted = True
            if rs.limit is None or rs.limit > rs.queued:
                rs.limit = rs.queued
        self._disarm_if_sensed()
        if self.feed.armed and any(rs.queued for rs in self.runs):
            if self.state not in (StopState.TRIGGERED, StopState.POSITION):
                self._trigger(now_ns, REASON_STOP)
        elif self.state == StopState.IDLE:
            self._finish_stopped(None)

    def abandon(self, limit_tick: int | None, now_ns: int, made_tick: int | None = None) -> None:
        """No more answers: every run ends, counted by the ticks (or by time), with a bound.

        The estimate is the steps queued at or before ``limit_tick`` (none
        after it was made: the MCU stopped, or the host gave up, then); the
        steps queued at or before ``made_tick`` were made for certain (``None``:
        none is known made). The run's ``error_bound`` is the difference.
        An unwired motor is counted by time: exact.
        """
        if self.verify is not None:
            # Stopped at a cut's tick, which the MCU reported: known from the ticks.
            self.ctx.reports.extend(rs.done(rs.queued) for rs in self.verify[1])
            self.verify = None
        for rs in self.runs:
            if not self.wired:
                self.ctx.reports.add(rs.done(rs.due_by(now_ns)))
                continue
            made = rs.queued if limit_tick is None else rs.made_by(limit_tick)
            known = 0 if made_tick is None else min(made, rs.made_by(made_tick))
            if made != known:
                log.warning(
                    "klipper: motor %d: the MCU did not say how many steps it made; "
                    "counted %d, at most %d too many",
                    self.motor.value,
                    made,
                    made - known,
                )
            self.ctx.reports.add(rs.done(made, made - known))
        self.reset()

    @property
    def queued(self) -> bool:
        """Whether any of its runs has steps on the MCU."""
        return any(rs.queued for rs in self.runs)

    def after_shutdown(self, now_ns: int, stop_tick: int | None) -> bool:
        """The MCU shut down: ask where the motor stopped; whether there is anything to ask.

        The driver clears the shutdown around the question (Klipper answers
        ``stepper_get_position`` only outside one; its steppers stay stopped,
        their positions kept). The answer ends every run with the steps
        really made (``on_position``); without one, ``abandon`` bounds them.
        """
        if not self.wired or not self.queued:
            return False
        if self.verify is not None:
            self.ctx.reports.extend(rs.done(rs.queued) for rs in self.verify[1])
            self.verify = None
        for rs in self.runs:
            rs.halted = True
            if rs.limit is None or rs.limit > rs.queued:
                rs.limit = rs.queued
        self.stopped()
        if stop_tick is not None:
            self.stop_tick = stop_tick
        self.state = StopState.POSITION
        self.positions_asked = 0  # questions asked in the shutdown got no answer
        self._ask_position_now(now_ns)
        return True

    def reset(self) -> None:
        """Forget every run and any stop under way (the MCU dropped them)."""
        self.runs.clear()
        self.verify = None
        self.state = StopState.IDLE
        self.stopped()

    def new_link(self) -> None:
        """A new connection: nothing of ours in flight; stop the motor, ask its position."""
        self.reset()
        self.position = None
        self.triggers_asked = self.positions_asked = 0
        if self.wired:
            # An endstop left sampling by an earlier session would trigger
            # this motor's trsync in the middle of a later run: disarmed first.
            self.feed.disarm_endstop()
            self.ask_trigger(REASON_STOP)
            self.ask_position()
            self.ask_switch()

    def stopped(self) -> None:
        """The MCU dropped this motor's queue (a trigger, a shutdown)."""
        self.feed.dropped()
        self.cut_tick = None

    # -- asking the MCU ---------------------------------------------------------------

    def ask_trigger(self, reason: int) -> None:
        self.triggers_asked += 1  # each is answered by a trsync_state with clock 0
        self.ctx.send("trsync_trigger", oid=self.feed.trsync, reason=reason)

    def ask_position(self) -> None:
        self.positions_asked += 1
        self.ctx.send("stepper_get_position", oid=self.feed.oid)

    def _trigger(self, now_ns: int, reason: int) -> None:
        self.state = StopState.TRIGGERED
        self.asked_ns = now_ns
        self.stop_tick = int(self.ctx.sync.tick_at(now_ns + self.ctx.rtt_ns() // 2))
        self.ask_trigger(reason)

    def _ask_position_now(self, now_ns: int) -> None:
        self.asked_ns = now_ns
        self.position = None
        self.ask_position()

    # -- the MCU's answers -----------------------------------------------------------------

    def on_position(self, position: int) -> None:
        """``stepper_position``: only the answer to the latest question counts."""
        self.positions_asked = max(0, self.positions_asked - 1)
        if self.positions_asked:
            return  # a later question is on its way: wait for its answer
        self.position = position
        if self.verify is not None:
            self._verify(position)
        elif self.state == StopState.POSITION:
            self._finish_stopped(position)

    def on_trsync_state(self, clock32: int, now_ns: int, reason: int = 0) -> None:
        """``trsync_state`` that says the trsync triggered (at ``clock32``, or 0),
        first for ``reason``."""
        was = self.state
        at_switch = reason == REASON_ENDSTOP
        if at_switch:
            self._mark_at_switch()
        if not clock32 and self.triggers_asked:
            # The answer to a trsync_trigger of ours: it counts only while we
            # wait for one; one that comes after (asked twice) is stale.
            self.triggers_asked -= 1
            if was != StopState.TRIGGERED:
                return
        if not self.feed.armed and was == StopState.IDLE:
            return  # a report for a trsync that was not ours to watch
        if at_switch and was in (StopState.IDLE, StopState.CUTTING):
            self._stopped_at_switch(clock32, now_ns)
            self.state = StopState.POSITION
            self._ask_position_now(now_ns)
            return
        self.feed.armed = False
        sync = self.ctx.sync
        if clock32 and sync.started:
            self.stop_tick = sync.extend(clock32, now_ns)
        elif was == StopState.CUTTING and self.cut_tick is not None:
            self.stop_tick = self.cut_tick
        busy = any(rs.queued for rs in self.runs)
        if was == StopState.CUTTING and self.cut_tick is not None:
            self._cut_done(self.cut_tick, now_ns)
            return
        if was == StopState.IDLE and busy:
            deadman_ns = self.ctx.deadman_ns
            late = (now_ns - sync.ns_at(self.stop_tick)) // MS
            why = (
                f"the host stalled (it noticed {late} ms later)"
                if late * MS >= deadman_ns // 2
                else "nothing the host sent got through"
            )
            self.ctx.reports.fault = (
                f"the MCU's dead man's switch stopped motor {self.motor.value}: it heard "
                f"nothing from the host for {deadman_ns // MS} ms ({why})"
            )
        self.stopped()
        if busy or was != StopState.IDLE:
            self.state = StopState.POSITION
            self._ask_position_now(now_ns)
        else:
            self.state = StopState.IDLE

    def _cut_done(self, cut_tick: int, now_ns: int) -> None:
        """The MCU stopped the motor at a cut's tick: resume at once, verify after.

        What it made is known from the ticks (every step before the cut's
        tick); the runs the cut ends wait for ``stepper_get_position`` to
        confirm it, while the runs after it are sent again straight away (the
        position is read before any of their steps can be made).
        """
        self.stopped()
        self.state = StopState.IDLE
        expected = self.base_pos
        kept: deque[RunState] = deque()
        finished: list[RunState] = []
        for rs in self.runs:
            rs.truncate(rs.made_by(cut_tick - 1))
            expected += rs.sign * rs.queued
            if rs.over_when_stopped:
                finished.append(rs)
            else:
                kept.append(rs)
        self.runs = kept
        self.base_pos = expected - sum(rs.sign * rs.queued for rs in kept)
        self.verify = (expected, finished)
        self._ask_position_now(now_ns)

    def _verify(self, position: int) -> None:
        assert self.verify is not None
        expected, finished = self.verify
        self.verify = None
        motor = self.motor.value
        made = [rs.queued for rs in finished]
        if position != expected:
            log.error(
                "klipper: motor %d stopped at position %d, %d expected", motor, position, expected
            )
            # The difference is the last run's with steps on the MCU: the one
            # the stop ended (a run after it, cut before it began, made none).
            sent = [i for i, rs in enumerate(finished) if rs.ticks is not None]
            if sent:
                last = sent[-1]
                made[last] = max(0, made[last] + finished[last].sign * (position - expected))
            self.base_pos += position - expected
            self.ctx.reports.fault = (
                f"motor {motor}: the MCU stopped it at position {position}, {expected} expected"
            )
        for rs, steps in zip(finished, made, strict=True):
            if rs.limit is not None and steps > rs.limit:
                log.warning(
                    "klipper: motor %d made %d steps past its cut (the cut came late)",
                    motor,
                    steps - rs.limit,
                )
            self.ctx.reports.add(rs.done(steps))

    def _finish_stopped(self, position: int | None) -> None:
        """The stopped motor's position is known: end or resume its runs."""
        bound: int | None = 0
        if position is not None and not self._attribute(position):
            bound = None  # the position no run explains: the counts are a guess
        self.state = StopState.IDLE
        kept: deque[RunState] = deque()
        while self.runs:
            rs = self.runs.popleft()
            if rs.over_when_stopped:
                made = rs.queued
                if rs.cut and rs.limit is not None and made != rs.limit:
                    log.warning(
                        "klipper: motor %d made %d steps %s its cut (the cut came late)",
                        self.motor.value,
                        abs(made - rs.limit),
                        "past" if made > rs.limit else "short of",
                    )
                self.ctx.reports.add(rs.done(made, bound))
                self.base_pos += rs.sign * made
            else:
                kept.append(rs)
        self.runs = kept

    def _attribute(self, position: int) -> bool:
        """Share the steps the MCU made among the runs, in their order; whether they add up."""
        runs = list(self.runs)
        stop = self.stop_tick
        candidates: list[tuple[int, int, int]] = []  # (distance, index, partial)
        total = self.base_pos
        for index, rs in enumerate(runs):
            partial = (position - total) * rs.sign
            if 0 <= partial <= rs.queued:
                if partial:
                    tick = rs.tick_of(partial)
                elif index and runs[index - 1].queued:
                    tick = runs[index - 1].tick_of(runs[index - 1].queued)
                else:
                    tick = stop
                next_tick = rs.tick_of(partial + 1) if partial < rs.queued else tick
                distance = (
                    0 if tick <= stop <= next_tick else min(abs(tick - stop), abs(next_tick - stop))
                )
                candidates.append((distance, index, partial))
            total += rs.sign * rs.queued
        if not candidates:
            log.error(
                "klipper: motor %d reports position %d, which no run explains (expected %d..%d)",
                self.motor.value,
                position,
                self.base_pos,
                total,
            )
            for rs in runs:
                rs.truncate(rs.made_by(stop))
            return False
        _, index, partial = min(candidates)
        for later, rs in enumerate(runs):
            if later >= index:
                rs.truncate(partial if later == index else 0)
        return True

    # -- keeping the MCU's queue filled ------------------------------------------------------

    def service(
        self, now_ns: int, horizon: float, low_water: float, budget: int, per_axis: int
    ) -> int:
        """Chase answers, end runs over, send steps up to ``horizon``; the budget left.

        New steps: a run's first at once, then in batches whenever the queue
        holds less than ``low_water`` (fewer, longer moves). Raises ``Stall``
        (the fault filed) if the host fell too far behind.
        """
        if not self.wired:
            self._service_unwired(now_ns)
            return budget
        if self.state != StopState.IDLE:
            self._chase(now_ns)
            return budget
        if self.verify is not None:
            self._chase(now_ns)
        sync = self.ctx.sync
        now_tick = sync.tick_at(now_ns)
        feed = self.feed
        feed.free_loaded(now_tick)
        # Runs over.
        while self.runs:
            rs = self.runs[0]
            if rs.limit is None or rs.queued < rs.limit:
                break
            if rs.limit and rs.tick_of(rs.limit) > now_tick - sync.rate * DONE_MARGIN_NS:
                break
            if rs.sensed:  # a homing run's: the trsync says whether the switch stopped it
                if not self._homing_over(rs, now_tick, now_ns):
                    break
                return budget
            self.runs.popleft()
            self.base_pos += rs.sign * rs.queued
            self.ctx.reports.add(rs.done(rs.queued))
        for rs in self.runs:
            if rs.limit is not None and rs.queued >= rs.limit:
                continue
            if rs.ticks is not None and rs.queued and rs.ticks.ideal(rs.queued + 1) > low_water:
                break
            while budget and len(feed.entries) < per_axis:
                if not feed.send_next(rs, now_ns, horizon):
                    break
                budget -= 1
            if rs.limit is None or rs.queued < rs.limit:
                break  # a later run waits for this one to be queued whole
        feed.renew(now_ns)
        return budget

    def _service_unwired(self, now_ns: int) -> None:
        while self.runs:
            rs = self.runs[0]
            if rs.limit is None or (rs.limit and rs.run.step_ns(rs.limit) > now_ns):
                return
            self.runs.popleft()
            self.ctx.reports.add(rs.done(rs.limit))

    def _chase(self, now_ns: int) -> None:
        """An answer the motor waits for that has not come: ask again."""
        if now_ns - self.asked_ns < RETRY_NS:
            return
        if self.verify is not None:
            # The answer was lost and the motor may have moved since: the
            # counts by the ticks stand.
            log.warning("klipper: motor %d: no position after a cut", self.motor.value)
            self.ctx.reports.extend(rs.done(rs.queued) for rs in self.verify[1])
            self.verify = None
            return
        if self.state == StopState.CUTTING:
            assert self.cut_tick is not None
            sync = self.ctx.sync
            if sync.tick_at(now_ns) > self.cut_tick + sync.rate * RETRY_NS:
                self._trigger(now_ns, REASON_CUT)  # its report was lost
        elif self.state == StopState.TRIGGERED:
            self.asked_ns = now_ns
            self.ask_trigger(REASON_STOP)
        elif self.state == StopState.POSITION:
            self.asked_ns = now_ns
            self.ask_position()

    def wakes(self, now_ns: int) -> list[int]:
        """When this axis needs the driver next (``next_wake_ns``)."""
        wakes: list[int] = []
        if self.state == StopState.CUTTING and self.cut_tick is not None:
            # The MCU reports the stop at once; the port's input wakes the
            # step process then. This wake is for a report that is lost.
            wakes.append(self.ctx.sync.ns_at(self.cut_tick) + 1000)
        if self.busy:
            wakes.append(now_ns + SERVICE_NS)
            front = self.runs[0] if self.runs else None
            if front is not None and not self.wired and front.limit is not None:
                wakes.append(front.run.step_ns(front.limit) if front.limit else now_ns)
        return wakes


__all__ = ["Axis", "StopState"]
