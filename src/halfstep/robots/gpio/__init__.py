"""Linux GPIO through libgpiod v2 (docs/hardware.md). Needs ``halfstep[gpio]``."""

from halfstep.config.gpio import GpioSettings, NotWired, StepDir, Uln2003, parse_gpio
from halfstep.robots.gpio.driver import GpioRobot
from halfstep.robots.gpio.waveforms import FULL_STEP_PHASES, HALF_STEP_PHASES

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
