"""The builders as client methods: both clients send what they build.

Each method calls the builder of its name (``self.move`` sends
``builders.move``), so the builders stay the one place that makes commands.
"""

from __future__ import annotations

import warnings
from abc import abstractmethod
from typing import Generic, TypeVar

from halfstep.client import builders
from halfstep.client.builders import (
    ALL,
    DirectionLike,
    MotorLike,
    MotorsLike,
    Number,
    Part,
    WaitLike,
)
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec
from halfstep.protocol.model import Command, Rotation, Unit, WaitMode

R = TypeVar("R")


class CommandMethods(Generic[R]):
    """The builders as methods that send what they build (both clients have them).

    ``R`` is what sending returns: a ``Reply`` for the blocking client, an
    awaitable of one for the asyncio client. Instruction builders are sent as
    ``cancel`` (``C!W!``), the protocol's default.
    """

    arm: ArmSpec = DEFAULT_ARM

    @abstractmethod
    def _submit(self, command: Command) -> R: ...

    def _send_cancel(self, built: Part) -> R:
        """An instruction builder's result, sent as the protocol's default ``C!W!``."""
        return self._submit(builders.cancel(built, arm=self.arm))

    def move(
        self,
        motor: MotorLike,
        *,
        steps: Number | None = None,
        degrees: Number | None = None,
        seconds: Number | None = None,
        period: Number = 1,
    ) -> R:
        """Send ``cancel(move(...))``: see ``builders.move``."""
        built = builders.move(
            motor, steps=steps, degrees=degrees, seconds=seconds, period=period, arm=self.arm
        )
        return self._send_cancel(built)

    def jog(self, motor: MotorLike, direction: DirectionLike, period: Number = 1) -> R:
        """Send ``cancel(jog(...))``: turn without limit until stopped."""
        return self._send_cancel(builders.jog(motor, direction, period, arm=self.arm))

    def stop(self, motor: MotorLike = ALL, *, seconds: Number | None = None) -> R:
        """Cancel everything and stop: ``C!W!A,N,H,0,1`` by default, the chain then empty.

        With ``seconds``, ``cancel(stop(motor, seconds=s))``: hold still that
        long. Never ``A,N,U,0,1``, whose set would never end (docs/protocol.md 5.1).
        """
        if seconds is None:
            halt = builders.instruction(motor, Rotation.STOP, Unit.HALF_STEPS, arm=self.arm)
            return self._send_cancel(halt)
        return self._send_cancel(builders.stop(motor, seconds=seconds, arm=self.arm))

    def to_zero(self, motor: MotorLike = ALL, period: Number = 1) -> R:
        """Send ``cancel(to_zero(...))``: back to counter 0."""
        return self._send_cancel(builders.to_zero(motor, period, arm=self.arm))

    def home(self, motor: MotorLike = ALL, period: Number = 1) -> R:
        """Deprecated: the old name of ``to_zero`` (it warns, then does the same)."""
        warnings.warn(builders.HOME_DEPRECATED, DeprecationWarning, stacklevel=2)
        return self.to_zero(motor, period)

    def cancel(self, *parts: Part, wait: WaitLike = WaitMode.WAIT) -> R:
        return self._submit(builders.cancel(*parts, wait=wait, arm=self.arm))

    def append(self, *parts: Part, wait: WaitLike = WaitMode.WAIT) -> R:
        return self._submit(builders.append(*parts, wait=wait, arm=self.arm))

    def merge(self, *parts: Part, wait: WaitLike = WaitMode.DEFAULT) -> R:
        return self._submit(builders.merge(*parts, wait=wait, arm=self.arm))

    def info(self) -> R:
        """Send ``I!!``; the reply is a ``Counters`` (see also ``counters()``)."""
        return self._submit(builders.info())

    def reset_counters(self) -> R:
        return self._submit(builders.reset_counters())

    def reinit(self) -> R:
        return self._submit(builders.reinit())

    @abstractmethod
    def _submit_line(self, line: str) -> R: ...

    def home_switches(self, motors: MotorsLike = None) -> R:
        """Send ``HOME`` (or ``HOME 1,2``): homing on switches. The reply comes
        once the homing is over, so the client's ``timeout`` must cover it."""
        return self._submit_line(builders.home_switches(motors))

    def home_here(self, motors: MotorsLike = None) -> R:
        """Send ``HOME HERE`` (or ``HOME HERE 1,2``)."""
        return self._submit_line(builders.home_here(motors))

    def status(self) -> R:
        """Send ``STATUS``; the reply is a ``Status``."""
        return self._submit_line(builders.status())
