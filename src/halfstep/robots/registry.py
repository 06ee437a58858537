"""Robot drivers by name, as the configuration's ``robot`` key chooses them.

A driver's hardware library is imported only when that driver is built.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from halfstep.robots.base import Robot, RobotError
from halfstep.robots.sim import SimRobot
from halfstep.robots.steps import StepTimer

if TYPE_CHECKING:
    from halfstep.robots.gpio.settings import GpioSettings
    from halfstep.robots.klipper.settings import KlipperSettings

ROBOT_NAMES = ("sim", "gpio", "klipper")


def make_robot(
    name: str,
    clock_ns: Callable[[], int] | None = None,
    *,
    gpio: GpioSettings | None = None,
    klipper: KlipperSettings | None = None,
) -> Robot:
    """Build (not open) the driver called ``name``."""
    if name == "sim":
        return StepTimer(SimRobot(clock_ns))
    if name == "gpio":
        if gpio is None:
            raise RobotError(
                "the gpio robot needs its [gpio] and [motor.N.driver] tables in the configuration"
            )
        from halfstep.robots.gpio.driver import GpioRobot

        return StepTimer(GpioRobot(gpio))
    if name == "klipper":
        if klipper is None:
            raise RobotError(
                "the klipper robot needs its [klipper] table (serial = ...) and a "
                "[klipper.motor.N] table per motor wired in the configuration"
            )
        from halfstep.robots.klipper.driver import KlipperRobot

        return KlipperRobot(klipper, clock_ns)
    raise RobotError(f"no robot driver called {name!r}; drivers: {', '.join(ROBOT_NAMES)}")
