"""The simulated robot's settings: its switches (``[motor.N] endstop``,
docs/configuration.md 2.3).

For ``sim`` an endstop is a position, in half-steps from where the program
started, so homing can be tried without an arm: the switch is pressed while
the motor stands at that position or past it, on the side it is homed toward.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class SimSwitch:
    """A simulated switch at ``position``, pressed from there toward ``side``
    (-1: at ``position`` or below, +1: at it or above). ``stuck``: pressed
    wherever the motor is (a broken switch, for the tests)."""

    position: int
    side: int
    stuck: bool = False

    def pressed(self, position: int) -> bool:
        return self.stuck or (position - self.position) * self.side >= 0


@dataclass(frozen=True, slots=True)
class SimSettings:
    """Each motor's switch, by motor number (``None``: it has none)."""

    switches: tuple[SimSwitch | None, ...] = (None,) * 6


__all__ = ["SimSettings", "SimSwitch"]
