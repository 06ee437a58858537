"""A fake GPIO chip for the benchmarks, and the GPIO driver on it (not a benchmark).

The chip's ``set_values`` does nothing (but call ``on_write``, if given), so
what a step costs through it is the driver's own Python cost (choosing the
phase, the call). ``bench.gpio`` times
that; ``bench.realtime`` uses it as the "gpio-like" driver whose steps it
records in the step process. Only the GPIO driver and its settings are
imported: the baseline tree's step process imports this module too, and there
the settings are ``halfstep.robots.gpio.settings`` (``halfstep.config.gpio``
since the configuration moved below the drivers).
"""

from __future__ import annotations

import types
from collections.abc import Callable
from typing import Any

from halfstep.robots.gpio.driver import GpioRobot

try:
    from halfstep.config.gpio import GpioSettings, StepDir, Uln2003
except ImportError:  # the baseline (59c482f)
    from halfstep.robots.gpio.settings import (  # type: ignore[import-not-found,no-redef]
        GpioSettings,
        StepDir,
        Uln2003,
    )


class _Value:
    ACTIVE = object()
    INACTIVE = object()


class _Request:
    def __init__(self, on_write: Callable[[dict[int, Any]], None] | None = None) -> None:
        self._on_write = on_write

    def set_values(self, values: dict[int, Any]) -> None:
        if self._on_write is not None:
            self._on_write(values)

    def release(self) -> None:
        pass


class _Chip:
    on_write: Callable[[dict[int, Any]], None] | None = None

    def __init__(self, path: str) -> None:
        self.path = path

    def get_info(self) -> Any:
        return types.SimpleNamespace(name="gpiochip0", label="bench", num_lines=64)

    def line_offset_from_id(self, pin: int | str) -> int:
        return int(pin)

    def request_lines(self, config: dict[int, Any], consumer: str) -> _Request:
        return _Request(self.on_write)

    def close(self) -> None:
        pass


def _fake_gpiod(on_write: Callable[[dict[int, Any]], None] | None = None) -> Any:
    chip = type("Chip", (_Chip,), {"on_write": staticmethod(on_write) if on_write else None})
    return types.SimpleNamespace(
        Chip=chip,
        LineSettings=lambda **kwargs: kwargs,
        line=types.SimpleNamespace(
            Direction=types.SimpleNamespace(OUTPUT="out"),
            Value=_Value,
        ),
    )


FAKE_GPIOD = _fake_gpiod()


def gpio_robot(
    *, opened: bool = True, on_write: Callable[[dict[int, Any]], None] | None = None
) -> GpioRobot:
    """The GPIO driver on the fake chip: five ULN2003 motors and a STEP/DIR one;
    ``on_write`` is called with each write's values."""
    drivers: list[Any] = [Uln2003((4 * m, 4 * m + 1, 4 * m + 2, 4 * m + 3)) for m in range(5)]
    drivers.append(StepDir(40, 41, 42, pulse_us=1))
    robot = GpioRobot(
        GpioSettings(drivers=tuple(drivers)),
        gpiod_module=FAKE_GPIOD if on_write is None else _fake_gpiod(on_write),
        wait_ns=lambda ns: None,  # the pulse wait is the pulse width, not driver cost
        list_chips=lambda: ["/dev/gpiochip0"],
    )
    if opened:
        robot.open()
    return robot
