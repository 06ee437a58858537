"""Robot drivers behind one small interface (``Robot``: the plan), chosen by name.

``make_robot(name, ...)`` builds the driver a configuration asks for; a
driver's hardware library is imported only by that driver. Drivers that
toggle lines per step are a ``StepDriver`` inside a ``StepTimer``.
"""

from halfstep.robots.base import Robot, RobotError, StepDriver
from halfstep.robots.registry import ROBOT_NAMES, make_robot
from halfstep.robots.sim import SimRobot, StepRecord
from halfstep.robots.steps import StepTimer

__all__ = [
    "ROBOT_NAMES",
    "Robot",
    "RobotError",
    "SimRobot",
    "StepDriver",
    "StepRecord",
    "StepTimer",
    "make_robot",
]
