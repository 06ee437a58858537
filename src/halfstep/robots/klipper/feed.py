"""One motor's stepper and trsync on the MCU: what is queued there (pure).

How this works. ``StepFeed.send_next`` sends the next segment of a run
(``fitting.RunTicks.fit_next``, ``RampTicks`` for a ramped run:
``reset_step_clock``, ``set_next_step_dir``, ``queue_step``), arming the
trsync first (``trsync_start``, ``stepper_stop_on_trigger`` and a timeout
``deadman_ns`` ahead: the dead man's switch), which ``renew`` pushes ahead
while it is armed. A run whose first step is already too close to send
starts that much later, logged, up to a limit; past it the host has
stalled: a fault (``Stall``). ``entries`` counts the moves the MCU's queue
holds, so that no motor takes more than its share of ``move_count``.

The stop state machine (``axis.Axis``) decides when the stepper is stopped;
``dropped`` is what the MCU forgets then.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass, field

from halfstep.protocol.model import Motor
from halfstep.robots.klipper.fitting import (
    RampTicks,
    ResetStepClock,
    RunTicks,
    SetNextStepDir,
    StepperQueue,
    run_clock,
)
from halfstep.robots.klipper.runstate import MS, U32, AxisContext, RunState, Stall

log = logging.getLogger(__name__)

# A run whose next step would be late by no more than this (the report of a
# cut came back late, say) starts that much later, logged; later than this,
# and the host has stalled past what the MCU held: a fault.
MAX_SHIFT_NS = 2 * MS
# A run that has not begun may start this much late (plan changes that
# reached the step process late), logged, before it is a fault.
MAX_START_SHIFT_NS = 50 * MS
# A run that must start late starts this much later still (the margin is
# tight for one resumed just after a cut: Klipper's Linux MCU on a loaded
# machine took its first step too late 2 times in 3 with the margin alone).
LATE_START_ROOM_NS = 3 * MS
# The trsync's expire reason when its timeout passes (ours; the MCU echoes it).
REASON_DEADMAN = 2
# The trigger reason the endstop gives the trsync when its switch is found pressed.
REASON_ENDSTOP = 4
# How the MCU samples a switch (Klipper's own homing: 4 samples 15 us apart):
# a press counts once it reads pressed SAMPLE_COUNT times in a row.
SAMPLE_NS = 15_000
SAMPLE_COUNT = 4
# The switch is sampled at least this often while a homing run moves, and at
# least twice per step at its fastest: with the oversampling, the MCU stops
# the motor before the step after the one that pressed the switch as long as
# a step takes more than REST + (SAMPLE_COUNT - 1) * SAMPLE_NS.
MIN_REST_NS = 25_000
# The endstop starts sampling this long before a homing run's first step: a
# switch pressed already stops the motor before it makes one.
HOME_PRE_NS = 250_000
# A homing run's end waits this long past the endstop's last sample of its
# last step before it asks the trsync (a loaded Linux MCU runs timers up to
# about 1 ms late).
SENSE_MARGIN_NS = 2 * MS


@dataclass(slots=True)
class StepFeed:
    """A stepper (``oid``) and its trsync on the MCU, and what they hold of ours."""

    motor: Motor
    ctx: AxisContext
    oid: int = 0
    trsync: int = 0
    armed: bool = False
    stepper: StepperQueue = field(default_factory=StepperQueue)
    entries: deque[int] = field(default_factory=deque)  # first tick of each queued move
    deadline: int = 0  # the trsync timeout last set
    endstop: int | None = None  # the switch's endstop oid, if the motor has one
    pressed_value: int = 1  # what its pin reads pressed (endstop_home's pin_value)

    def dropped(self) -> None:
        """The MCU dropped the stepper's queue (a trigger, a shutdown)."""
        self.armed = False
        self.stepper.dropped()
        self.entries.clear()

    def free_loaded(self, now_tick: float) -> None:
        """Moves the MCU has loaded free their queue entries."""
        free_before = now_tick - self.ctx.sync.rate * MS
        while self.entries and self.entries[0] < free_before:
            self.entries.popleft()

    def send_next(self, rs: RunState, now_ns: int, horizon: float) -> bool:
        """Send the next segment of ``rs`` if its first step is within the horizon."""
        ctx = self.ctx
        sync = ctx.sync
        if rs.ticks is None:
            run = rs.run
            if run.motion is not None:
                clock = run_clock(run.first_ns, sync.tick_at(run.first_ns), sync.rate)
                # The clock line is up to a tick early, the estimate's samples
                # another (they are whole ticks): the fit leaves two ticks of room.
                error_ns = max(0, ctx.ramp_error_ns - 2 * math.ceil(1 / sync.rate))
                rs.ticks = RampTicks(run, clock, error_ns)
            else:
                rs.ticks = RunTicks(sync.tick_at(run.first_ns), run.interval_ns * sync.rate)
        ticks = rs.ticks
        target = ticks.next_due(rs.limit, horizon)
        if target is None:
            return False
        earliest = sync.tick_at(now_ns + ctx.margin_ns())
        sensing = rs.to_switch and rs.queued == 0 and self.endstop is not None
        if sensing:
            # The switch is sampled from HOME_PRE_NS before the first step on.
            earliest += sync.rate * HOME_PRE_NS
        if target < earliest:
            late_ns = int((earliest - target) / sync.rate)
            # A run not begun yet may start late (its counts stay exact); a
            # run that ran dry mid-way means the host stalled past the queue.
            if late_ns > (MAX_START_SHIFT_NS if rs.queued == 0 else MAX_SHIFT_NS):
                ctx.reports.fault = (
                    f"the host fell {late_ns // MS} ms behind motor {self.motor.value}: a stall "
                    f"longer than the {ctx.queue_ns // MS} ms of steps the MCU holds "
                    "(every motor stopped)"
                )
                raise Stall
            if rs.queued == 0:
                # Late already (a run resumed after a cut, say): start it with
                # room to spare, so that a busy host or MCU cannot make its
                # first step come too late for the MCU ("Timer too close").
                earliest += sync.rate * LATE_START_ROOM_NS
                late_ns += LATE_START_ROOM_NS
            ticks.shift(earliest - target)
            rs.shifted_ns += late_ns
            log.warning(
                "klipper: motor %d: a run's steps start %d us late (the host was late)",
                self.motor.value,
                late_ns // 1000,
            )
        if not self.armed:
            self.arm(now_ns)
        if sensing:
            first = max(target, earliest)  # the first step, shifted if it had to be
            self.home(rs, int(first - sync.rate * HOME_PRE_NS))
        try:
            commands = ticks.fit_next(
                self.stepper,
                dir_value=rs.dir_value,
                limit=rs.limit,
                horizon=max(horizon, earliest),
                bound=ctx.max_err_ticks,
            )
        except ValueError as error:  # a ramp no queue_step can make
            ctx.reports.fault = f"motor {self.motor.value}: its steps cannot be queued: {error}"
            raise Stall from None
        for command in commands:
            if isinstance(command, ResetStepClock):
                ctx.send("reset_step_clock", oid=self.oid, clock=command.clock % U32)
            elif isinstance(command, SetNextStepDir):
                ctx.send("set_next_step_dir", oid=self.oid, dir=command.dir)
            else:
                ctx.send(
                    "queue_step",
                    oid=self.oid,
                    interval=command.interval,
                    count=command.count,
                    add=command.add,
                )
                self.entries.append(ticks.segments[-1].first_tick)
        return bool(commands)

    def arm(self, now_ns: int) -> None:
        """Arm the trsync: it stops the stepper unless renewed within ``deadman_ns``."""
        ctx = self.ctx
        deadline = int(ctx.sync.tick_at(now_ns + ctx.deadman_ns))
        ctx.send(
            "trsync_start",
            oid=self.trsync,
            report_clock=0,
            report_ticks=0,
            expire_reason=REASON_DEADMAN,
        )
        ctx.send("stepper_stop_on_trigger", oid=self.oid, trsync_oid=self.trsync)
        self.set_timeout(deadline)
        self.armed = True

    def home(self, rs: RunState, start_tick: int) -> None:
        """Arm the endstop on this motor's trsync for the homing run ``rs``: from
        ``start_tick`` on, the MCU samples the switch and, once it reads pressed,
        triggers the trsync, which stops the stepper there (Klipper's homing)."""
        assert self.endstop is not None
        rate = self.ctx.sync.rate
        rest_ns = max(MIN_REST_NS, rs.run.interval_ns // 2)
        self.ctx.send(
            "endstop_home",
            oid=self.endstop,
            clock=start_tick % U32,
            sample_ticks=max(1, round(SAMPLE_NS * rate)),
            sample_count=SAMPLE_COUNT,
            rest_ticks=max(1, round(rest_ns * rate)),
            pin_value=self.pressed_value,
            trsync_oid=self.trsync,
            trigger_reason=REASON_ENDSTOP,
        )
        rs.sensed = True
        rs.sense_ticks = math.ceil((rest_ns + SAMPLE_COUNT * SAMPLE_NS + SENSE_MARGIN_NS) * rate)

    def disarm_endstop(self) -> None:
        """The endstop stops sampling (``endstop_home`` with no samples)."""
        if self.endstop is None:
            return
        self.ctx.send(
            "endstop_home",
            oid=self.endstop,
            clock=0,
            sample_ticks=0,
            sample_count=0,
            rest_ticks=0,
            pin_value=0,
            trsync_oid=0,
            trigger_reason=0,
        )

    def set_timeout(self, tick: int) -> None:
        """The trsync stops the stepper at ``tick`` (a cut's, or the dead man's)."""
        self.ctx.send("trsync_set_timeout", oid=self.trsync, clock=tick % U32)
        self.deadline = tick

    def renew(self, now_ns: int) -> None:
        """Push the dead man's switch ahead while the trsync is armed.

        Idle motors too: a timeout that fired while a motor was idle would
        set the stepper to ignore the next run's steps, and its report could
        arrive after that run had begun.
        """
        if not self.armed:
            return
        ctx = self.ctx
        deadline = int(ctx.sync.tick_at(now_ns + ctx.deadman_ns))
        if deadline - self.deadline >= ctx.sync.rate * (ctx.deadman_ns // 4):
            self.set_timeout(deadline)


__all__ = ["StepFeed"]
