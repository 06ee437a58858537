"""``robot = "klipper"``: a Klipper-flashed microcontroller times the steps (docs/klipper.md).

How this works. The driver runs in the step process. ``open`` connects to
the MCU over its serial port, downloads its data dictionary, syncs the
clocks and configures one stepper, one trsync, (if wired) one enable pin
and (if it has a switch) one endstop per motor, unless the MCU already holds
this very configuration (its CRC).
From then on:

- A ``RunStarted`` becomes ``queue_step`` commands, sent as its steps come
  within ``queue_ns`` of now: each step's exact time on the host's clock is
  converted to MCU ticks; the run is split into segments of at most 65535
  steps whose whole-tick interval keeps every step within ``max_error_ns``
  (at least one tick) of its exact time. A ramped run (its ``motion``) is
  fitted with ``add`` (``engine.ramp_fit``): no step late, none more than
  ``ramp_error_ns`` early.
- Before a motor's first steps, its trsync is armed (``trsync_start`` and
  ``stepper_stop_on_trigger``) with a timeout ``deadman_ns`` ahead, renewed
  while the motor has steps: if the host goes quiet, the MCU stops the motor
  by itself (the dead man's switch).
- A ``RunCut`` whose steps past the cut are not on the MCU yet only lowers
  what will be sent: the counts then equal the engine's exactly. If they are
  on the MCU already, the trsync's timeout is moved to the tick between the
  last step kept and the next, and the MCU stops the motor exactly there; a
  cut that comes too late for that stops the motor at once
  (``trsync_trigger``). Either way the motor's position is then read
  (``stepper_get_position``) and every run it was making ends with the steps
  the MCU really made; the steps still planned after it are sent again.
- ``Halt`` triggers every motor's trsync at once.
- A homing run (``RunStarted.to_switch``) arms the motor's endstop on its
  trsync (``endstop_home``) with its first steps: the MCU samples the switch
  and stops the stepper at it by itself; the run then ends ``at_switch``
  with the position the MCU reports. One that ends without it asks the
  trsync (``trsync_trigger``) whether the endstop triggered it first
  (docs/klipper.md, section 3.1).

Faults (``RobotError``): the MCU shut down (its reason, e.g. "Timer too
close"), the port closed or vanished, the MCU stopped answering, the dead
man's switch fired while the host was stalled, or the host fell so far
behind that a step could not be sent in time. ``halt`` then stops every
motor and reports each run with the steps really made; ``reinit`` (``R!!``)
reconnects, restarts the firmware if it shut down (``config_reset`` on the
Linux MCU, ``reset`` on the others) and configures it again.

The jobs, one module each: ``link`` (the port, the transport, the MCU's
messages and clock), ``connect`` (bringing the MCU up and configuring it),
``axis`` (each motor's runs and stop state machine), ``fitting`` (runs to
``queue_step`` commands, pure), ``report`` (the runs over, the fault). This
class is the ``Robot`` the step process sees: it routes the plan to the
axes, the MCU's answers to the axes and the connector, and time to all of
them, from one clock (``hostclock``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence

from halfstep.config.klipper import KlipperSettings
from halfstep.engine.plan import Halt, PlanChange, RunCut, RunDone, RunStarted
from halfstep.protocol.model import MOTORS
from halfstep.robots.base import RobotError
from halfstep.robots.klipper.axis import Axis
from halfstep.robots.klipper.clocksync import ClockSync
from halfstep.robots.klipper.codec import CodecError, Dictionary, Message
from halfstep.robots.klipper.connect import QUEUE_RESERVE, Connector
from halfstep.robots.klipper.hostclock import host_clock
from halfstep.robots.klipper.link import Link, PortLost
from halfstep.robots.klipper.report import Reports
from halfstep.robots.klipper.runstate import MS, AxisContext, Stall
from halfstep.robots.klipper.transport import Transport

log = logging.getLogger(__name__)

# The queue is topped up to ``queue_ns`` once less than this share of it is left.
REFILL_AT = 0.75
# ``halt`` waits this long at most for the MCU to report every motor stopped;
# whatever has not answered by then is counted by the ticks.
STOP_WAIT_NS = 300 * MS
# What a re-init takes besides connecting: the halt before it, the disconnect.
REINIT_MARGIN_NS = 2000 * MS
# A Klipper MCU shuts down rather than run a timer later than this (the Linux
# MCU's "Rescheduled timer in the past"; a microcontroller's limit is lower):
# steps due this long before an instant the MCU ran at were made.
TIMER_LATE_NS = 100 * MS
# Segments sent per poll at most, so the step process keeps listening.
SEGMENTS_PER_POLL = 128


class KlipperRobot:
    """A ``Robot`` whose steps a Klipper MCU times."""

    name = "klipper"

    def __init__(
        self,
        settings: KlipperSettings,
        clock_ns: Callable[[], int] | None = None,
    ) -> None:
        self._clock = host_clock(clock_ns)
        self._reports = Reports()
        sync = ClockSync(1)
        self._link = Link(settings, self._clock, sync, self._reports)
        self._ctx = AxisContext(
            sync,
            self._link.send,
            self._reports,
            deadman_ns=settings.deadman_ns,
            queue_ns=settings.queue_ns,
            rtt_ns=lambda: self._link.transport.rtt_ns,
        )
        self._axes = [Axis(m, settings.motor(m), self._ctx) for m in MOTORS]
        # How it connects and configures the MCU (it counts the restarts and
        # configurations it asked for).
        self.connector = Connector(self._link, self._axes, self._ctx)
        self._link.on_message = self._on_message
        self._facts(settings)

    # -- Robot: facts ---------------------------------------------------------------

    @property
    def settings(self) -> KlipperSettings:
        return self._link.settings

    @settings.setter
    def settings(self, settings: KlipperSettings) -> None:
        """New timings take effect at once, a new port at the next ``reinit``.

        The motors stay as they were configured.
        """
        self._link.settings = settings
        self._ctx.deadman_ns = settings.deadman_ns
        self._ctx.queue_ns = settings.queue_ns
        self._ctx.ramp_error_ns = settings.ramp_error_ns
        self._facts(settings)

    def _facts(self, settings: KlipperSettings) -> None:
        """The Robot's facts, from ``settings``: a re-init halts, disconnects
        and connects again within ``connect_timeout_s``."""
        self.lead_ns = settings.lead_ns
        self.max_step_rate = settings.max_step_rate
        self.reinit_timeout_ns = settings.connect_timeout_ns + REINIT_MARGIN_NS

    @property
    def dictionary(self) -> Dictionary:
        assert self._link.dictionary is not None, "open() first"
        return self._link.dictionary

    @property
    def transport(self) -> Transport:
        return self._link.transport

    def fds(self) -> Sequence[int]:
        # One epoll descriptor that stays the same across reconnects: the
        # serial port's descriptor changes each time it is opened.
        return (self._link.epoll_fd(),)

    # -- Robot: life ------------------------------------------------------------------

    def open(self) -> None:
        self.connector.connect(allow_restart=True, first=True)

    def reinit(self) -> None:
        for axis in self._axes:
            axis.reset()
        self._reports.clear()
        if self._link.is_open and self._link.shutdown is None:
            # A host-side fault: the link may still be good; a fresh
            # connection checks everything again anyway.
            self._link.close()
        self.connector.connect(allow_restart=True)

    def close(self) -> None:
        self._link.close_for_good()

    def halt(self) -> list[RunDone]:
        """Every motor stops now; the runs end with the steps really made."""
        link = self._link
        done = self._reports.take()
        try:
            if link.is_open and link.shutdown is None:
                self._halt_all(self._clock(), urgent=True)
                self._wait_stopped(stop_on_shutdown=True)
            if link.is_open and link.shutdown is not None:
                self._ask_after_shutdown()
        except (PortLost, RobotError, OSError, CodecError) as error:
            log.warning("klipper: stopping: %s", error)
        except Exception:  # never raises: the emergency path
            log.exception("klipper: stopping failed")
        # Whatever did not answer: count by the ticks, with a bound.
        now = self._clock()
        sync = self._ctx.sync
        limit = link.shutdown_tick
        if limit is None and sync.started:
            limit = int(sync.tick_at(now))
        made = None
        acked = link.transport.acked_sent_ns
        if acked is not None and sync.started:
            # The MCU ran after it acknowledged a block sent then, and its timers
            # are never later than TIMER_LATE_NS without it shutting down.
            made = int(sync.tick_at(acked - TIMER_LATE_NS))
            if limit is not None:
                made = min(made, limit - int(sync.rate * TIMER_LATE_NS))
        for axis in self._axes:
            axis.abandon(limit, now, made)
        link.stop_listening()
        return [*done, *self._reports.take()]

    def _wait_stopped(self, *, stop_on_shutdown: bool) -> None:
        """Pump the link until every axis has its answers, or ``STOP_WAIT_NS``."""
        link = self._link
        deadline = self._clock() + STOP_WAIT_NS
        while self._clock() < deadline and any(a.stopping for a in self._axes):
            link.pump()
            if stop_on_shutdown and link.shutdown is not None:
                break

    def _ask_after_shutdown(self) -> None:
        """Read every motor's position after the MCU shut down (docs/klipper.md, section 5).

        Klipper answers ``stepper_get_position`` only outside a shutdown, and
        its shutdown stops every stepper and keeps its position: so the
        shutdown is cleared, the positions asked and the MCU shut down again
        (``emergency_stop``), in one block; nothing can move in between (every
        stepper waits for a ``reset_step_clock``, every timer is gone).
        """
        link = self._link
        dictionary = link.dictionary
        if dictionary is None or not all(
            dictionary.has(name)
            for name in ("clear_shutdown", "emergency_stop", "stepper_get_position")
        ):
            return
        if not any(a.wired and a.queued for a in self._axes):
            return  # no step on the MCU: every count is exact already
        now = self._clock()
        link.send("clear_shutdown")
        for axis in self._axes:
            axis.after_shutdown(now, link.shutdown_tick)
        link.send("emergency_stop")
        link.write(now)
        self._wait_stopped(stop_on_shutdown=False)

    # -- Robot: the plan ----------------------------------------------------------------

    def execute(self, changes: Sequence[PlanChange], now_ns: int) -> list[RunDone]:
        def apply() -> None:
            # What the port holds first (acks, above all): after a stall, the
            # write below then sends no copies of blocks the MCU already has.
            self._link.read(now_ns)
            for change in changes:
                if isinstance(change, RunStarted):
                    self._axes[change.run.motor].start(change.run, change.to_switch)
                elif isinstance(change, RunCut):
                    self._axes[change.motor].cut(change, now_ns)
                elif isinstance(change, Halt):
                    self._halt_all(now_ns, urgent=False)

        return self._turn(now_ns, apply)

    def poll(self, now_ns: int) -> list[RunDone]:
        def listen() -> None:
            self._link.read(now_ns)
            self._reports.check()
            self._link.keep_alive(now_ns)

        return self._turn(now_ns, listen)

    def _turn(self, now_ns: int, first: Callable[[], None]) -> list[RunDone]:
        """``first``, then refill the MCU's queues and write: the shape of every
        call from the step process. A lost port is a fault (``RobotError``)."""
        self._reports.check()
        try:
            first()
            self._service(now_ns)
            self._link.write(now_ns)
        except PortLost as error:
            self._link.lost(str(error))
        self._reports.check()
        return self._reports.take()

    def next_wake_ns(self) -> int | None:
        link = self._link
        if not link.is_open or self._reports.fault is not None:
            return None
        # Answers already here (acks, above all) are taken now, so a window
        # that is in fact acknowledged asks for no retransmit wake-up.
        now = self._clock()
        try:
            link.read(now)
        except PortLost as error:
            link.lost(str(error))
            return now
        if self._reports.pending or self._reports.fault is not None:
            return now
        # Clock samples need no wake of their own: the step process polls at
        # least every heartbeat (0.1 s) and ``poll`` asks for them when due.
        wakes: list[int] = []
        timeout = link.transport.next_timeout_ns()
        if timeout is not None:
            wakes.append(timeout)
        if link.has_output:
            wakes.append(now)
        for axis in self._axes:
            wakes += axis.wakes(now)
        return min(wakes) if wakes else None

    def _halt_all(self, now_ns: int, *, urgent: bool) -> None:
        for axis in self._axes:
            axis.halt(now_ns)
        if urgent:
            self._link.write(now_ns)

    def _service(self, now_ns: int) -> None:
        """Every axis: answers chased, runs over reported, the MCU's queue topped up."""
        if not self._link.is_open or self._reports.fault is not None:
            return
        sync = self._ctx.sync
        horizon = sync.tick_at(now_ns + self.settings.queue_ns)
        low_water = sync.tick_at(now_ns + int(self.settings.queue_ns * REFILL_AT))
        budget = SEGMENTS_PER_POLL
        wired = sum(1 for a in self._axes if a.wired) or 1
        per_axis = max(2, (self.connector.move_count - QUEUE_RESERVE) // wired)
        try:
            for axis in self._axes:
                budget = axis.service(now_ns, horizon, low_water, budget, per_axis)
        except Stall:
            return  # the fault is filed: the caller raises it

    # -- the MCU's answers ----------------------------------------------------------------

    def _on_message(self, message: Message, now_ns: int) -> None:
        if self.connector.on_message(message):
            return
        name = message.name
        if name == "stepper_position":
            for axis in self._axes:
                if axis.wired and axis.feed.oid == message.int("oid"):
                    axis.on_position(message.int("pos"))
        elif name == "trsync_state":
            for axis in self._axes:
                if (
                    axis.wired
                    and axis.feed.trsync == message.int("oid")
                    and not message.int("can_trigger")
                ):
                    axis.on_trsync_state(
                        message.int("clock"), now_ns, message.int("trigger_reason")
                    )
        elif name == "endstop_state":
            for axis in self._axes:
                if axis.endstop is not None and axis.endstop == message.int("oid"):
                    axis.on_endstop_state(message.int("pin_value"))

    def _send(self, name: str, /, **values: int) -> None:
        """Queue one command by name (the real-firmware test's ``emergency_stop``)."""
        self._link.send(name, **values)


__all__ = ["KlipperRobot"]
