"""The GPIO robot: stepper drivers on Linux GPIO lines through libgpiod v2.

How this works. ``open`` resolves the chip and every pin, then requests all
lines in one request, once; ``close`` releases them. Each motor has a small
handler that knows its driver's waveform:
- ``uln2003``: four coils; a step moves one phase along the 8-phase half-step
  sequence (or the 4-phase two-coil full-step one) and writes all four lines
  in one call;
- ``stepdir``: DIR written when the direction changes, then a STEP pulse of
  ``pulse_us`` (DIR set up well before the rising edge: a call takes longer
  than any driver's setup time).
Direction +1 (rotation R, counter up) means phase forward, or DIR active.

Steps of several motors due at one wake-up (``step_batch``: a ramp's
speed-up from rest makes motors started together step at the very same
instants) share their writes, one request's ``set_values`` each: the first
has every coil motor's new phase, every STEP/DIR motor's DIR or ENABLE that
must change, and the STEP rising edge of each STEP/DIR motor whose DIR and
ENABLE stay as they are; a second write, only if needed, has the rising
edges of the motors whose DIR or ENABLE the first one set (never in the same
write as their edge); then the longest ``pulse_us`` among them, and one
write of all their STEP lines back low. So six motors' steps are one write
(two or three with STEP/DIR motors), each motor's lines as ``step`` would
have them, every pulse at least its width.

Homing switches (``[motor.N] endstop``) are input lines of a second
request, with their bias, active level and debounce, and edge detection on
both edges. ``switch_pressed`` is asked by the step timer after each step of
a homing run: it reads the edge events waiting (no wait: a poll of the
request's file), and a switch is pressed if it went active since the last
ask, or reads active now. So a press shorter than a step interval is not
missed, and the run is cut at the step after the edge.

The ``gpiod`` module is imported here and only here, and can be passed in:
the tests pass a recording fake with the same API.
"""

from __future__ import annotations

import contextlib
import datetime
import errno
import glob
import logging
import os
from collections.abc import Callable, Sequence
from typing import Any

from halfstep.config.gpio import (
    Driver,
    GpioSettings,
    Level,
    NotWired,
    Pin,
    Pull,
    StepDir,
    SwitchInput,
    Uln2003,
)
from halfstep.protocol.model import MOTORS, Motor
from halfstep.robots.base import RobotError
from halfstep.robots.gpio.waveforms import (
    CoilLines,
    MotorLines,
    StepDirLines,
    UnwiredLines,
    spin_ns,
)

log = logging.getLogger(__name__)

_INSTALL_HINT = "the gpio robot needs the gpiod package: pip install 'halfstep[gpio]'"


def import_gpiod() -> Any:
    try:
        import gpiod
    except ImportError:
        raise RobotError(_INSTALL_HINT) from None
    return gpiod


def _list_chips() -> list[str]:
    return sorted(glob.glob("/dev/gpiochip*"))


class GpioRobot:
    """Six motors on GPIO lines (``robot = "gpio"``)."""

    def __init__(
        self,
        settings: GpioSettings,
        *,
        gpiod_module: Any = None,
        wait_ns: Callable[[int], None] = spin_ns,
        list_chips: Callable[[], list[str]] = _list_chips,
    ) -> None:
        if len(settings.drivers) != len(MOTORS):
            raise RobotError("the gpio robot needs one driver per motor")
        self._settings = settings
        self._gpiod = gpiod_module
        self._wait_ns = wait_ns
        self._list_chips = list_chips
        self._request: Any = None
        self._write: Callable[[dict[int, Any]], None] | None = None
        self._handlers: list[MotorLines] = []
        self._energised = [False] * len(MOTORS)
        self._inputs: Any = None  # the switches' request
        self._switch_lines: list[int | None] = [None] * len(MOTORS)
        self._pressed = [False] * len(MOTORS)  # went active since the last ask
        self._active_value: Any = None  # gpiod.line.Value.ACTIVE, once open
        # A batch's writes (step_batch), cleared and filled again each time
        # (set_values reads its dict during the call: libgpiod copies it).
        self._first: dict[int, Any] = {}
        self._second: dict[int, Any] = {}
        self._low: dict[int, Any] = {}
        self._pulse_ns = 0
        self._present: dict[int, Any] = {}  # refresh's write
        # The steps the batch's writes were chosen for ahead (prepare_batch);
        # any other call but refresh forgets them.
        self._staged: Sequence[tuple[Motor, int, int]] | None = None

    @property
    def name(self) -> str:
        return "gpio"

    # -- Robot ------------------------------------------------------------------

    def open(self) -> None:
        if self._request is not None:
            return
        gpiod = self._module()
        path = self._resolve_chip()
        try:
            chip = gpiod.Chip(path)
        except (OSError, ValueError) as error:
            raise RobotError(f"gpio: cannot open chip {path}: {_reason(error)}") from None
        try:
            offsets = self._offsets(chip)
            self._request = self._request_lines(gpiod, chip, offsets)
            try:
                self._inputs = self._request_switches(gpiod, chip, offsets)
            except BaseException:
                self._close_request()
                raise
        finally:
            chip.close()
        self._write = self._request.set_values
        self._handlers = [
            self._handler(gpiod, driver, offsets[motor])
            for motor, driver in zip(MOTORS, self._settings.drivers, strict=True)
        ]

    def step(self, motor: Motor, direction: int, due_ns: int) -> None:
        self._staged = None
        write = self._write
        if write is None:
            raise RobotError("gpio: the robot is not open")
        try:
            self._handlers[motor].step(write, direction)
        except OSError as error:
            raise RobotError(f"gpio: write failed: {_reason(error)}") from None
        self._energised[motor] = True

    def prepare_batch(self, steps: Sequence[tuple[Motor, int, int]]) -> None:
        """Choose the lines of ``steps`` now: ``step_batch`` given this very
        list then only writes them (unless another call came in between)."""
        self._staged = None
        if self._write is None:
            return
        self._stage(steps)
        self._staged = steps

    def _stage(self, steps: Sequence[tuple[Motor, int, int]]) -> None:
        handlers = self._handlers
        first, second, low = self._first, self._second, self._low
        first.clear()
        second.clear()
        low.clear()
        pulse_ns = 0
        for motor, direction, _ in steps:
            pulse_ns = max(pulse_ns, handlers[motor].stage(first, second, low, direction))
        self._pulse_ns = pulse_ns

    def refresh(self, motors: Sequence[Motor]) -> None:
        """Write ``motors``' lines as they are (``BatchDriver.refresh``)."""
        write = self._write
        if write is None:
            return
        values = self._present
        values.clear()
        for motor in motors:
            self._handlers[motor].present(values, self._energised[motor])
        if values:
            try:
                write(values)
            except OSError as error:
                raise RobotError(f"gpio: write failed: {_reason(error)}") from None

    def step_batch(self, steps: Sequence[tuple[Motor, int, int]]) -> None:
        """Several motors' steps in one write (two or three with STEP/DIR
        motors: the module docstring says which line goes in which)."""
        write = self._write
        if write is None:
            raise RobotError("gpio: the robot is not open")
        if steps is not self._staged:
            self._stage(steps)
        self._staged = None
        first, second, low = self._first, self._second, self._low
        try:
            if first:
                write(first)
            if second:
                write(second)
            if low:
                self._wait_ns(self._pulse_ns)
                write(low)
        except OSError as error:
            raise RobotError(f"gpio: write failed: {_reason(error)}") from None
        handlers = self._handlers
        energised = self._energised
        for motor, direction, _ in steps:
            handlers[motor].commit(direction)
            energised[motor] = True

    def switch_pressed(self, motor: Motor) -> bool:
        """Whether ``motor``'s switch went active since the last ask, or is now."""
        offset = self._switch_lines[motor]
        inputs = self._inputs
        if offset is None or inputs is None:
            return False
        try:
            if inputs.wait_edge_events(0):
                self._read_events(inputs)
            pressed = self._pressed[motor] or inputs.get_value(offset) == self._active_value
        except OSError as error:
            raise RobotError(
                f"gpio: reading motor {motor.value}'s switch failed: {_reason(error)}"
            ) from None
        self._pressed[motor] = False
        return bool(pressed)

    def _read_events(self, inputs: Any) -> None:
        rising = self._module().EdgeEvent.Type.RISING_EDGE
        for event in inputs.read_edge_events():
            if event.event_type == rising:  # logical: went active (active_low honoured)
                motor = self._switch_lines.index(event.line_offset)
                self._pressed[motor] = True

    def idle(self, motor: Motor) -> None:
        if self._settings.release_when_idle:
            self._release(motor)

    def idle_all(self) -> None:
        """No more steps are coming; coils are released when configured so."""
        if self._settings.release_when_idle:
            for motor in MOTORS:
                self._release(motor)

    def reinit(self) -> None:
        """De-energise, request the lines again and reset every phase."""
        for motor in MOTORS:
            self._release(motor)
        self._close_request()
        self.open()
        for handler in self._handlers:
            handler.reset()

    def close(self) -> None:
        for motor in MOTORS:
            self._release(motor)
        self._close_request()

    # -- internals --------------------------------------------------------------

    def _module(self) -> Any:
        if self._gpiod is None:
            self._gpiod = import_gpiod()
        return self._gpiod

    def _resolve_chip(self) -> str:
        chip = self._settings.chip
        if chip.startswith("/"):
            return chip
        paths = self._list_chips()
        if f"/dev/{chip}" in paths:
            return f"/dev/{chip}"
        gpiod = self._module()
        seen = []
        for path in paths:
            try:
                with gpiod.Chip(path) as candidate:
                    info = candidate.get_info()
            except OSError:
                continue
            seen.append(f"{path} ({info.label})")
            if chip in (info.label, info.name):
                return path
        listing = ", ".join(seen) if seen else "none"
        raise RobotError(f"gpio: no chip called {chip!r}; chips here: {listing}")

    def _offsets(self, chip: Any) -> list[tuple[int, ...]]:
        """Each motor's line offsets, checked against the chip."""
        offsets: list[tuple[int, ...]] = []
        owner: dict[int, str] = {}
        for motor, driver in zip(MOTORS, self._settings.drivers, strict=True):
            resolved = []
            for pin, role in zip(driver.all_pins, driver.roles(), strict=True):
                who = f"motor {motor.value} {role} (pin {pin!r})"
                offset = self._offset(chip, pin, who)
                if offset in owner:
                    raise RobotError(
                        f"gpio: line {offset} is used twice: {owner[offset]} and {who}"
                    )
                owner[offset] = who
                resolved.append(offset)
            offsets.append(tuple(resolved))
        return offsets

    @staticmethod
    def _offset(chip: Any, pin: Pin, who: str) -> int:
        try:
            return int(chip.line_offset_from_id(pin))
        except (OSError, ValueError) as error:
            lines = chip.get_info().num_lines
            raise RobotError(
                f"gpio: {who}: no such line on this chip ({lines} lines): {_reason(error)}"
            ) from None

    def _request_switches(self, gpiod: Any, chip: Any, outputs: list[tuple[int, ...]]) -> Any:
        """The switches' input lines, in a request of their own (``None``: no switch)."""
        switches = self._settings.switches
        if not any(switches):
            return None
        line = gpiod.line
        self._active_value = line.Value.ACTIVE
        taken = {o for motor_offsets in outputs for o in motor_offsets}
        config: dict[int, Any] = {}
        lines: list[int | None] = [None] * len(MOTORS)
        for motor, switch in zip(MOTORS, switches, strict=False):
            if switch is None:
                continue
            who = f"motor {motor.value} endstop (pin {switch.pin!r})"
            offset = self._offset(chip, switch.pin, who)
            if offset in taken:
                raise RobotError(f"gpio: line {offset} is used twice: by a driver and {who}")
            taken.add(offset)
            lines[motor] = offset
            config[offset] = gpiod.LineSettings(
                direction=line.Direction.INPUT,
                edge_detection=line.Edge.BOTH,
                bias=_bias(line, switch),
                active_low=switch.active is Level.LOW,
                debounce_period=datetime.timedelta(microseconds=switch.debounce_us),
            )
        try:
            inputs = chip.request_lines(config=config, consumer=self._settings.consumer)
        except OSError as error:
            raise RobotError(
                f"gpio: cannot request the switches' lines: {_reason(error)}"
            ) from None
        self._switch_lines = lines
        self._pressed = [False] * len(MOTORS)
        return inputs

    def _request_lines(self, gpiod: Any, chip: Any, offsets: list[tuple[int, ...]]) -> Any:
        line = gpiod.line
        config: dict[int, Any] = {}
        for driver, motor_offsets in zip(self._settings.drivers, offsets, strict=True):
            for offset, active_low in zip(motor_offsets, _active_low(driver), strict=True):
                config[offset] = gpiod.LineSettings(
                    direction=line.Direction.OUTPUT,
                    active_low=active_low,
                    output_value=line.Value.INACTIVE,
                )
        if not config:
            return _NoLines()
        try:
            return chip.request_lines(config=config, consumer=self._settings.consumer)
        except OSError as error:
            if error.errno == errno.EBUSY:
                raise RobotError(f"gpio: {self._busy_line(chip, offsets)}") from None
            raise RobotError(f"gpio: cannot request the lines: {_reason(error)}") from None

    def _busy_line(self, chip: Any, offsets: list[tuple[int, ...]]) -> str:
        for motor, driver, motor_offsets in zip(
            MOTORS, self._settings.drivers, offsets, strict=True
        ):
            for offset, role in zip(motor_offsets, driver.roles(), strict=True):
                try:
                    info = chip.get_line_info(offset)
                except OSError:
                    continue
                if info.used:
                    by = f" by {info.consumer!r}" if info.consumer else ""
                    return f"line {offset} (motor {motor.value} {role}) is busy: used{by}"
        return "a line is busy (used by another program)"

    def _handler(self, gpiod: Any, driver: Driver, offsets: tuple[int, ...]) -> MotorLines:
        active, inactive = gpiod.line.Value.ACTIVE, gpiod.line.Value.INACTIVE
        if isinstance(driver, Uln2003):
            return CoilLines(offsets, driver.mode, active, inactive)
        if isinstance(driver, StepDir):
            enable = offsets[2] if driver.enable is not None else None
            pulse_ns = driver.pulse_us * 1000
            return StepDirLines(
                offsets[0],
                offsets[1],
                enable,
                pulse_ns=pulse_ns,
                values=(active, inactive),
                wait_ns=self._wait_ns,
            )
        assert isinstance(driver, NotWired)
        return UnwiredLines()

    def _release(self, motor: Motor) -> None:
        self._staged = None
        write = self._write
        if write is None or not self._energised[motor]:
            return
        # idle_all and close never raise; a broken line shows at the next
        # step. A release that failed is tried again at the next idle: the
        # coils may still be energised (a ULN2003's motor heats up).
        try:
            self._handlers[motor].release(write)
        except OSError as error:
            log.warning(
                "gpio: releasing motor %d's lines failed (%s): they may still be energised",
                motor.value,
                _reason(error),
            )
            return
        self._energised[motor] = False

    def _close_request(self) -> None:
        self._staged = None
        request, self._request, self._write = self._request, None, None
        inputs, self._inputs = self._inputs, None
        for held in (request, inputs):
            if held is not None:
                with contextlib.suppress(OSError):
                    held.release()


class _NoLines:
    """The request of a robot whose motors are all ``kind = "none"``."""

    def set_values(self, values: dict[int, Any]) -> None:
        pass

    def release(self) -> None:
        pass


def _active_low(driver: Driver) -> tuple[bool, ...]:
    if isinstance(driver, StepDir):
        flags = (driver.invert_step, driver.invert_dir)
        return flags if driver.enable is None else (*flags, driver.invert_enable)
    return tuple(False for _ in driver.all_pins)


def _bias(line: Any, switch: SwitchInput) -> Any:
    if switch.pull is Pull.UP:
        return line.Bias.PULL_UP
    if switch.pull is Pull.DOWN:
        return line.Bias.PULL_DOWN
    return line.Bias.DISABLED


def _reason(error: BaseException) -> str:
    if isinstance(error, OSError) and error.errno:
        return os.strerror(error.errno).lower()
    return str(error) or type(error).__name__
