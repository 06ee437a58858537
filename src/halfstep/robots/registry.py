"""Robot drivers by name: where a new driver is built.

The configuration knows each driver's table and reads its settings
(``config/drivers.py``, below this package); this module builds the driver
those settings are for. The two list the same names, in the same order
(``tests/robots/test_registry.py``): a new driver is a settings module and a
``DriverSection`` in ``config/``, and a builder here. A driver's hardware
library is imported only when that driver is built.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from halfstep.config.drivers import ROBOT_NAMES
from halfstep.robots.base import Robot, RobotError

Clock = Callable[[], int] | None
Build = Callable[[Any, Clock], Robot]


def _build_sim(settings: object, clock_ns: Clock) -> Robot:
    from halfstep.config.sim import SimSettings
    from halfstep.robots.sim import SimRobot
    from halfstep.robots.steps import StepTimer
    from halfstep.robots.wakeups import spin_on

    switches = settings.switches if isinstance(settings, SimSettings) else ()
    return StepTimer(
        SimRobot(clock_ns, switches=switches), clock_ns=clock_ns, spin_until=spin_on(clock_ns)
    )


def _build_gpio(settings: Any, clock_ns: Clock) -> Robot:
    if settings is None:
        raise RobotError(
            "the gpio robot needs its [gpio] and [motor.N.driver] tables in the configuration"
        )
    from halfstep.robots.gpio.driver import GpioRobot
    from halfstep.robots.steps import StepTimer
    from halfstep.robots.wakeups import spin_on

    return StepTimer(GpioRobot(settings), clock_ns=clock_ns, spin_until=spin_on(clock_ns))


def _build_klipper(settings: Any, clock_ns: Clock) -> Robot:
    if settings is None:
        raise RobotError(
            "the klipper robot needs its [klipper] table (serial = ...) and a "
            "[klipper.motor.N] table per motor wired in the configuration"
        )
    from halfstep.robots.klipper.driver import KlipperRobot

    return KlipperRobot(settings, clock_ns)


def _build_avr(settings: Any, clock_ns: Clock) -> Robot:
    if settings is None:
        raise RobotError('the avr robot needs its [avr] table (serial = "/dev/...")')
    from halfstep.robots.avr.driver import AvrRobot

    return AvrRobot(settings, clock_ns)


BUILDERS: dict[str, Build] = {
    "sim": _build_sim,
    "gpio": _build_gpio,
    "klipper": _build_klipper,
    "avr": _build_avr,
}


def make_robot(name: str, clock_ns: Clock = None, settings: object | None = None) -> Robot:
    """Build (not open) the driver called ``name`` with its ``settings``."""
    build = BUILDERS.get(name)
    if build is None:
        raise RobotError(f"no robot driver called {name!r}; drivers: {', '.join(ROBOT_NAMES)}")
    return build(settings, clock_ns)


__all__ = ["BUILDERS", "ROBOT_NAMES", "make_robot"]
