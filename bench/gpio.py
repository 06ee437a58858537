"""Cost per step through the GPIO driver, on a fake chip, beside the step budget.

The fake chip's ``set_values`` does nothing, so the figures are the driver's
own Python cost per step (choosing the phase, the call); a real libgpiod write
adds about 3 us on a Raspberry Pi 5 (../shared/design/realtime-notes.md).
Measured three ways:
- ``GpioRobot.step`` alone, for a ULN2003 motor and a STEP/DIR one;
- the whole path of a step through the step clock (``StepDispatcher.poll``
  handing a run's steps to the GPIO driver), in virtual time;
- the same path with the simulated robot, as the baseline.
The budget: six motors at full speed (1 ms per half-step) make 6,000 steps a
second, so one step may cost at most 1/6000 s = 167 us of one core.
"""

from __future__ import annotations

import types
from typing import Any

from bench import heading, measure, ratio_row, row
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.model import Motor
from halfstep.realtime.dispatcher import StepDispatcher
from halfstep.robots.base import Robot
from halfstep.robots.gpio.driver import GpioRobot
from halfstep.robots.gpio.settings import GpioSettings, StepDir, Uln2003
from halfstep.robots.sim import SimRobot

STEPS = 60_000
BUDGET_NS = 1e9 / 6_000  # six motors at 1 ms per half-step


class _Value:
    ACTIVE = object()
    INACTIVE = object()


class _Request:
    def set_values(self, values: dict[int, Any]) -> None:
        pass

    def release(self) -> None:
        pass


class _Chip:
    def __init__(self, path: str) -> None:
        self.path = path

    def get_info(self) -> Any:
        return types.SimpleNamespace(name="gpiochip0", label="bench", num_lines=64)

    def line_offset_from_id(self, pin: int | str) -> int:
        return int(pin)

    def request_lines(self, config: dict[int, Any], consumer: str) -> _Request:
        return _Request()

    def close(self) -> None:
        pass


FAKE_GPIOD = types.SimpleNamespace(
    Chip=_Chip,
    LineSettings=lambda **kwargs: kwargs,
    line=types.SimpleNamespace(
        Direction=types.SimpleNamespace(OUTPUT="out"),
        Value=_Value,
    ),
)


def gpio_robot() -> GpioRobot:
    drivers: list[Any] = [Uln2003((4 * m, 4 * m + 1, 4 * m + 2, 4 * m + 3)) for m in range(5)]
    drivers.append(StepDir(40, 41, 42, pulse_us=1))
    robot = GpioRobot(
        GpioSettings(drivers=tuple(drivers)),
        gpiod_module=FAKE_GPIOD,
        wait_ns=lambda ns: None,  # the pulse wait is the pulse width, not driver cost
        list_chips=lambda: ["/dev/gpiochip0"],
    )
    robot.open()
    return robot


def _steps(robot: Robot, motor: Motor) -> None:
    step = robot.step
    for k in range(STEPS):
        step(motor, 1, k)


def _through_clock(robot: Robot) -> None:
    dispatcher = StepDispatcher(DEFAULT_ARM, robot, 0)
    dispatcher.command(f"C!W!A,R,H,{STEPS // 6},1", 0)
    now = 0
    while (wake := dispatcher.next_wake_ns()) is not None:
        now = wake
        dispatcher.poll(now)


def main() -> None:
    heading("GPIO driver: cost per step (fake chip)")
    robot = gpio_robot()
    uln = measure(lambda: _steps(robot, Motor.BASE), STEPS)
    stepdir = measure(lambda: _steps(robot, Motor.PLIER), STEPS)
    print(row("GpioRobot.step, ULN2003 (one write)", uln, "step"))
    print(row("GpioRobot.step, STEP/DIR (two writes)", stepdir, "step"))
    gpio_path = measure(lambda: _through_clock(gpio_robot()), STEPS, repeat=5)
    sim_path = measure(lambda: _through_clock(SimRobot()), STEPS, repeat=5)
    print(row("step clock + GPIO driver, 6 motors", gpio_path, "step"))
    print(row("step clock + simulated robot (baseline)", sim_path, "step"))
    print(ratio_row("GPIO path / simulated path", gpio_path.median / sim_path.median))
    print(f"  {'budget, 6 motors at 1 ms per half-step':<44} {BUDGET_NS / 1000:10.1f} us/step")
    share = 100 * gpio_path.median / BUDGET_NS
    print(f"  {'GPIO path, share of the budget':<44} {share:10.1f} %")


if __name__ == "__main__":
    main()
