"""A motor's switch on the MCU: reading it, and the homing runs that end at it (pure).

``Switch`` is the switch half of an ``Axis`` (``axis.py``, which has the
stop state machine): the endstop's oid, the pin as the MCU last read it
(``endstop_query_state``), and the steps of a homing run that are the
switch's, not the stop state machine's.

Homing runs (``start(run, to_switch=True)`` on a motor with a switch): the
feed arms the endstop with the first segment (the run is ``sensed``). A
``trsync_state`` with the endstop's reason, in ``IDLE`` or ``CUTTING``,
means the MCU stopped the motor at the switch: ``POSITION``, and the run
ends ``at_switch``. A sensed run whose steps are over is not reported at
its last tick: once the endstop has sampled that step, it is disarmed and
the trsync triggered (``REASON_HOMING_OVER``): ``TRIGGERED``, whose answer
names the first reason (the endstop's: at the switch). A cut or a halt of
a sensed run disarms the endstop first.
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

from halfstep.robots.klipper.feed import StepFeed
from halfstep.robots.klipper.runstate import AxisContext, RunState

# A homing run's steps are over: the trigger asks the trsync whether the
# endstop triggered it first (its answer then gives the endstop's reason).
REASON_HOMING_OVER = 5


class Switch:
    """The switch half of an ``Axis``: its fields and its stop states are the axis's."""

    if TYPE_CHECKING:
        feed: StepFeed
        ctx: AxisContext
        runs: deque[RunState]
        stop_tick: int
        switch_pin: int | None  # the switch's pin as the MCU last read it, if asked

        def stopped(self) -> None: ...
        def _trigger(self, now_ns: int, reason: int) -> None: ...

    else:
        __slots__ = ()  # the fields are the Axis's (a slots dataclass)

    @property
    def endstop(self) -> int | None:
        """The switch's endstop oid on the MCU, if the motor has a switch."""
        return self.feed.endstop

    @endstop.setter
    def endstop(self, oid: int | None) -> None:
        self.feed.endstop = oid

    @property
    def pressed(self) -> bool | None:
        """Whether the switch read pressed when last asked (``None``: not asked, or none)."""
        if self.switch_pin is None:
            return None
        return self.switch_pin == self.feed.pressed_value

    def ask_switch(self) -> None:
        """Ask the MCU how the switch's pin reads (``endstop_query_state``)."""
        if self.endstop is not None:
            self.switch_pin = None
            self.ctx.send("endstop_query_state", oid=self.endstop)

    def on_endstop_state(self, pin_value: int) -> None:
        """``endstop_state``: the switch's pin as the MCU reads it now."""
        self.switch_pin = pin_value

    def _disarm_if_sensed(self) -> None:
        """A stop of a homing run: the switch no longer stops it."""
        if any(rs.sensed for rs in self.runs):
            self.feed.disarm_endstop()

    def _mark_at_switch(self) -> None:
        """The endstop stopped the motor at its switch (or before the stop
        asked for came): the homing run sensed ends there."""
        for rs in self.runs:
            if rs.sensed:
                rs.at_switch = True
                break

    def _stopped_at_switch(self, clock32: int, now_ns: int) -> None:
        """Stopped at the switch, not at a cut's tick: where is read next."""
        self.feed.armed = False
        if clock32 and self.ctx.sync.started:
            self.stop_tick = self.ctx.sync.extend(clock32, now_ns)
        self.stopped()

    def _homing_over(self, rs: RunState, now_tick: float, now_ns: int) -> bool:
        """A sensed run whose steps are over: once the endstop has surely
        sampled the last, it is disarmed and the trsync asked whether it
        triggered (Klipper's own end of a homing move); whether it was now."""
        if rs.limit and rs.tick_of(rs.limit) + rs.sense_ticks > now_tick:
            return False
        rs.halted = True
        self.feed.disarm_endstop()
        self._trigger(now_ns, REASON_HOMING_OVER)
        return True


__all__ = ["REASON_HOMING_OVER", "Switch"]
