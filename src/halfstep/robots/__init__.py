"""Robot drivers behind one small interface (``Robot``), chosen by name.

``open_robot(name, config)`` builds the driver a configuration asks for; a
driver's hardware library is imported only by that driver.
"""

from halfstep.robots.base import Robot, RobotError
from halfstep.robots.registry import ROBOT_NAMES, make_robot
from halfstep.robots.sim import SimRobot, StepRecord

__all__ = ["ROBOT_NAMES", "Robot", "RobotError", "SimRobot", "StepRecord", "make_robot"]
