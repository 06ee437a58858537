"""Robot drivers by name, as the configuration's ``robot`` key chooses them."""

from __future__ import annotations

from collections.abc import Callable

from halfstep.robots.base import Robot, RobotError
from halfstep.robots.sim import SimRobot

ROBOT_NAMES = ("sim",)


def make_robot(name: str, clock_ns: Callable[[], int] | None = None) -> Robot:
    """Build (not open) the driver called ``name``."""
    if name == "sim":
        return SimRobot(clock_ns)
    raise RobotError(f"no robot driver called {name!r}; drivers: {', '.join(ROBOT_NAMES)}")
