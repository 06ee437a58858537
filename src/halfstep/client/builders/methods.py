"""The builders as client methods: both clients send what they build."""

from __future__ import annotations

import warnings
from abc import abstractmethod
from typing import Generic, TypeVar

from halfstep.client.builders.chain import (
    HOME_DEPRECATED,
    Part,
    append,
    cancel,
    info,
    instruction,
    jog,
    merge,
    move,
    reinit,
    reset_counters,
    stop,
    to_zero,
)
from halfstep.client.builders.values import ALL, DirectionLike, MotorLike, Number, WaitLike
from halfstep.client.builders.words import MotorsLike, home_here, home_switches, status
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec
from halfstep.protocol.model import (
    Command,
    Rotation,
    Unit,
    WaitMode,
)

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
        built = move(
            motor, steps=steps, degrees=degrees, seconds=seconds, period=period, arm=self.arm
        )
        return self._submit(cancel(built, arm=self.arm))

    def jog(self, motor: MotorLike, direction: DirectionLike, period: Number = 1) -> R:
        """Send ``cancel(jog(...))``: turn without limit until stopped."""
        return self._submit(cancel(jog(motor, direction, period, arm=self.arm), arm=self.arm))

    def stop(self, motor: MotorLike = ALL, *, seconds: Number | None = None) -> R:
        """Cancel everything and stop: ``C!W!A,N,H,0,1`` by default, the chain then empty.

        With ``seconds``, ``cancel(stop(motor, seconds=s))``: hold still that
        long. Never ``A,N,U,0,1``, whose set would never end (docs/protocol.md 5.1).
        """
        if seconds is None:
            halt = instruction(motor, Rotation.STOP, Unit.HALF_STEPS, arm=self.arm)
            return self._submit(cancel(halt, arm=self.arm))
        return self._submit(cancel(stop(motor, seconds=seconds, arm=self.arm), arm=self.arm))

    def to_zero(self, motor: MotorLike = ALL, period: Number = 1) -> R:
        """Send ``cancel(to_zero(...))``: back to counter 0."""
        return self._submit(cancel(to_zero(motor, period, arm=self.arm), arm=self.arm))

    def home(self, motor: MotorLike = ALL, period: Number = 1) -> R:
        """Deprecated: the old name of ``to_zero`` (it warns, then does the same)."""
        warnings.warn(HOME_DEPRECATED, DeprecationWarning, stacklevel=2)
        return self.to_zero(motor, period)

    def cancel(self, *parts: Part, wait: WaitLike = WaitMode.WAIT) -> R:
        return self._submit(cancel(*parts, wait=wait, arm=self.arm))

    def append(self, *parts: Part, wait: WaitLike = WaitMode.WAIT) -> R:
        return self._submit(append(*parts, wait=wait, arm=self.arm))

    def merge(self, *parts: Part, wait: WaitLike = WaitMode.DEFAULT) -> R:
        return self._submit(merge(*parts, wait=wait, arm=self.arm))

    def info(self) -> R:
        """Send ``I!!``; the reply is a ``Counters`` (see also ``counters()``)."""
        return self._submit(info())

    def reset_counters(self) -> R:
        return self._submit(reset_counters())

    def reinit(self) -> R:
        return self._submit(reinit())

    @abstractmethod
    def _submit_line(self, line: str) -> R: ...

    def home_switches(self, motors: MotorsLike = None) -> R:
        """Send ``HOME`` (or ``HOME 1,2``): homing on switches. The reply comes
        once the homing is over, so the client's ``timeout`` must cover it."""
        return self._submit_line(home_switches(motors))

    def home_here(self, motors: MotorsLike = None) -> R:
        """Send ``HOME HERE`` (or ``HOME HERE 1,2``)."""
        return self._submit_line(home_here(motors))

    def status(self) -> R:
        """Send ``STATUS``; the reply is a ``Status``."""
        return self._submit_line(status())
