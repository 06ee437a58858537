"""Linux GPIO through libgpiod v2 (docs/hardware.md). Needs ``halfstep[gpio]``."""

from halfstep.robots.gpio.driver import FULL_STEP_PHASES, HALF_STEP_PHASES, GpioRobot
from halfstep.robots.gpio.settings import GpioSettings, NotWired, StepDir, Uln2003, parse_gpio

__all__ = [
    "FULL_STEP_PHASES",
    "HALF_STEP_PHASES",
    "GpioRobot",
    "GpioSettings",
    "NotWired",
    "StepDir",
    "Uln2003",
    "parse_gpio",
]
