"""The avr robot's link to the board: the port, the framing, the handshake.

The Klipper driver's codec, transport and clock sync, imported (the board
speaks that framing); this class owns the serial port, reads and writes it,
waits for answers with a wall-clock bound, and connects: dictionary, reinit,
the 64-bit clock and the first clock samples, the coils' idle time, the
dead man and the homing switches. ``AvrRobot`` (driver.py) adds the plan.
"""

from __future__ import annotations

import contextlib
import os
import select
import time
from collections.abc import Callable
from typing import NoReturn

from halfstep.config import avr_pins
from halfstep.config.avr import AvrSettings
from halfstep.robots.base import RobotError
from halfstep.robots.klipper.clocksync import ClockSync
from halfstep.robots.klipper.codec import (
    BLOCK_MAX,
    IDENTIFY,
    CodecError,
    Dictionary,
    Message,
    encode_message,
)
from halfstep.robots.klipper.report import Reports
from halfstep.robots.klipper.serialport import open_failure, read_port
from halfstep.robots.klipper.transport import Transport

OPEN_SAMPLES = 8  # get_clock round trips at open
# Bytes in flight at most: what the wire carries in this long (and one whole
# block). The transport's retransmit timeout can be as short as 2 ms: a
# window that takes longer on the wire (192 bytes are 7.7 ms at 250000 baud)
# is retransmitted while it is still arriving, and the copies take the wire
# from the runs (a start of six ramps at once at 250000 baud made 83
# retransmits and a run came late).
WINDOW_NS = 1_500_000
# The protocol this host speaks (the dictionary's "version": "halfstep-avr 4");
# 3: queue_run has the ramp's add term; 4: its flags say a homing run, and
# the board reads a switch per motor (config_switch, motor_at_switch).
PROTOCOL = 4
# config_switch's flags (firmware/avr/motors.h), bits of one byte.
SWITCH_PULL_UP = 1
SWITCH_ACTIVE_HIGH = 2
# switch_state's state, another field: 0 released, 1 pressed, 2 the board has
# no switch there (the same number as SWITCH_ACTIVE_HIGH, by chance).
SWITCH_NONE = 2
_BOOTSTRAP = Dictionary.from_json(b"{}")


def protocol_mismatch(version: object, serial: str) -> str | None:
    """Why the board's dictionary ``version`` is not the protocol this host speaks, or ``None``."""
    if version == f"halfstep-avr {PROTOCOL}":
        return None
    said = version if isinstance(version, str) and version else "unversioned"
    return (
        f"the firmware on {serial} is {said}, this halfstep speaks halfstep-avr {PROTOCOL} "
        "(homing switches, and runs with the ramp's add term): update it with "
        "halfstep firmware flash --port ..."
    )


class BoardLink:
    """The port and the handshake; the plan's hooks are the subclass's."""

    def __init__(self, settings: AvrSettings, clock_ns: Callable[[], int] | None = None) -> None:
        self.settings = settings
        self._clock = clock_ns or time.monotonic_ns
        self._serial: object | None = None
        self._fd: int | None = None
        self._transport = Transport()
        self._dictionary: Dictionary | None = None
        self._sync = ClockSync(16_000_000)
        self.reports = Reports()  # the runs over and the fault, for the driver to hand over
        self._now = -(1 << 62)  # the clock may start anywhere, even below 0
        self._answers: list[Message] = []
        self._out = bytearray()
        self.queue_depth = 8
        self.min_interval = 3200
        self.max_interval = (1 << 31) - 1
        self.min_add, self.max_add = -(1 << 15), (1 << 15) - 1
        self.motors = 6  # the board's, from its dictionary
        self.mcu = avr_pins.MEGA  # the board's, from its dictionary
        self.bytes_written = 0
        self.bytes_read = 0

    # -- what the plan side provides ----------------------------------------------

    def _on_message(self, message: Message, now: int) -> None:
        raise NotImplementedError

    def _reset_motion(self) -> None:
        """A new connection: every motor's state starts over."""
        raise NotImplementedError

    def _sample_clock(self, now: int) -> None:
        raise NotImplementedError

    def _synced(self) -> None:
        """The clocks are in step: the periodic samples start."""
        raise NotImplementedError

    # -- facts ----------------------------------------------------------------------

    @property
    def dictionary(self) -> Dictionary:
        if self._dictionary is None:
            raise RobotError("the avr robot is not open")
        return self._dictionary

    def close(self) -> None:
        serial, self._serial, self._fd = self._serial, None, None
        if serial is not None:
            with contextlib.suppress(Exception):
                serial.close()  # type: ignore[attr-defined]

    def _answered(self, name: str) -> bool:
        return any(m.name == name for m in self._answers)

    def _advance(self, now_ns: int) -> int:
        self._now = max(self._now, now_ns)
        return self._now

    # -- the port ---------------------------------------------------------------------

    def _send(self, name: str, **values: int) -> None:
        message = IDENTIFY if name == "identify" else self.dictionary.command(name)
        self._transport.queue(encode_message(message, **values))

    def _write(self, now: int) -> None:
        if self._fd is None:
            return
        self._out += self._transport.output(now)
        if not self._out:
            return
        try:
            written = os.write(self._fd, self._out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as error:
            self._lost(f"cannot write to {self.settings.serial}: {error.strerror or error}")
        self.bytes_written += written
        del self._out[:written]

    def _read(self, now: int) -> None:
        while self._fd is not None:
            try:
                data = read_port(self._fd)
            except OSError as error:
                self._lost(f"cannot read {self.settings.serial}: {error.strerror or error}")
            if data is None:
                return
            if not data:
                self._lost(f"the serial port {self.settings.serial} closed")
            self.bytes_read += len(data)
            # Stamped after the read: the bytes were here by then (a stamp from
            # before it makes a round trip look shorter than it was).
            now = self._advance(self._clock())
            payloads, urgent = self._transport.receive(data, now)
            self._out += urgent
            for payload in payloads:
                try:
                    messages = (self._dictionary or _BOOTSTRAP).decode(payload)
                except CodecError:
                    continue  # before the dictionary, only identify_response is known
                for message in messages:
                    self._on_message(message, now)

    def _lost(self, why: str) -> NoReturn:
        self.reports.fault = "port"
        self.close()
        raise RobotError(why)

    def _wait(self, done: Callable[[], bool], timeout_s: float) -> bool:
        """Serve the link until ``done()`` or ``timeout_s`` of wall time."""
        deadline = time.monotonic() + timeout_s
        while True:
            now = self._advance(self._clock())
            self._read(now)
            self._write(now)
            if done():
                return True
            if time.monotonic() >= deadline or self._fd is None:
                return False
            select.select([self._fd], [], [], 0.002)

    # -- connecting ---------------------------------------------------------------------

    def _connect(self) -> None:
        self.close()
        try:
            import serial
        except ImportError:
            raise RobotError("the avr robot needs pyserial: pip install 'halfstep[avr]'") from None
        try:
            port = serial.Serial(
                self.settings.serial, self.settings.baud, timeout=0, write_timeout=0
            )
        except (serial.SerialException, OSError, ValueError) as error:
            raise RobotError(open_failure(self.settings.serial, error)[0]) from None
        self._serial = port
        self._fd = port.fileno()
        os.set_blocking(self._fd, False)
        self._transport = Transport()
        self._dictionary = None
        self._out.clear()
        self._answers.clear()
        self.reports.clear()
        timeout_s = self.settings.connect_timeout_ns / 1e9
        # The Mega resets when its port opens: the transport's probe is resent
        # until the firmware is up and answers it.
        if not self._wait(lambda: self._transport.synced, timeout_s):
            self.close()
            raise RobotError(
                f"no halfstep firmware answers on {self.settings.serial} "
                f"(baud {self.settings.baud}); flash it: halfstep firmware flash --port ..."
            )
        self._identify(timeout_s)
        self._reset_motion()  # the motors the board has: its dictionary says
        self._answers.clear()
        self._send("reinit")
        if not self._wait(lambda: self._answered("reinit_done"), timeout_s):
            self._give_up("reinit")
        sent = self._advance(self._clock())
        self._send("get_uptime")
        if not self._wait(lambda: self._answered("uptime"), timeout_s):
            self._give_up("get_uptime")
        uptime = next(m for m in self._answers if m.name == "uptime")
        received = self._advance(self._clock())
        self._sync.start(sent, received, (uptime.int("high") << 32) | uptime.int("clock"))
        for _ in range(OPEN_SAMPLES):  # the fastest round trips set the offset
            self._answers.clear()
            self._sample_clock(self._advance(self._clock()))
            if not self._wait(lambda: self._answered("clock"), timeout_s):
                self._give_up("get_clock")
        self._synced()
        self._configure()

    def _identify(self, timeout_s: float) -> None:
        data = bytearray()

        def answer() -> Message | None:
            # The probe's answer (offset 0, no data) may come late: not ours.
            for message in self._answers:
                if (
                    message.name == "identify_response"
                    and message.int("offset") == len(data)
                    and (data or message.bytes("data"))
                ):
                    return message
            return None

        while True:
            self._answers.clear()
            self._send("identify", offset=len(data), count=40)
            if not self._wait(lambda: answer() is not None, timeout_s):
                self._give_up("identify")
            found = answer()
            assert found is not None
            chunk = found.bytes("data")
            if not chunk:
                break
            data += chunk
        try:
            dictionary = Dictionary.from_json(bytes(data))
        except CodecError as error:
            self.close()
            raise RobotError(f"the board's data dictionary: {error}") from None
        if dictionary.raw.get("app") != "halfstep-avr":
            self.close()
            raise RobotError(
                f"{self.settings.serial} is not halfstep's AVR firmware "
                f"({dictionary.raw.get('app') or 'unknown'}); flash it: halfstep firmware flash"
            )
        mismatch = protocol_mismatch(dictionary.raw.get("version"), self.settings.serial)
        if mismatch is not None:
            self.close()
            raise RobotError(mismatch)
        self._dictionary = dictionary
        freq = dictionary.constant("CLOCK_FREQ")
        motors = dictionary.constant("MOTORS")
        depth = dictionary.constant("QUEUE_DEPTH")
        fastest = dictionary.constant("MIN_INTERVAL")
        if not all(isinstance(v, int) for v in (freq, motors, depth, fastest)):
            self.close()
            raise RobotError("the board's dictionary lacks CLOCK_FREQ, MOTORS or QUEUE_DEPTH")
        assert isinstance(freq, int) and isinstance(motors, int)
        assert isinstance(depth, int) and isinstance(fastest, int)
        bounds = []
        for name in ("MAX_INTERVAL", "MIN_ADD", "MAX_ADD"):
            value = dictionary.constant(name)
            if not isinstance(value, int):
                self.close()
                raise RobotError(f"the board's dictionary lacks {name}")
            bounds.append(value)
        self._sync = ClockSync(freq)
        window = dictionary.constant("RECEIVE_WINDOW")
        wire = max(BLOCK_MAX, self.settings.baud // 10 * WINDOW_NS // 1_000_000_000)
        self._transport.receive_window = min(window, wire) if isinstance(window, int) else wire
        self._transport.byte_ns = 10 * 1_000_000_000 // self.settings.baud  # 8N1: 10 bits
        self.queue_depth = depth
        self.min_interval = fastest
        self.max_interval, self.min_add, self.max_add = bounds
        self.motors = motors
        mcu = dictionary.constant("MCU")
        self.mcu = mcu if isinstance(mcu, str) else "unknown"

    def _configure(self) -> None:
        rate = self._sync.freq / 1e9
        self._send("config_coils", idle=round(self.settings.idle_ns * rate))
        self._send("config_deadman", ticks=round(self.settings.deadman_ns * rate))
        self._write(self._now)
        self._configure_switches()

    def _configure_switches(self) -> None:
        """Each ``[motor.N] endstop``: the pin on this board, set and read back
        (a board that cannot read it is refused, naming the pin and why)."""
        wanted = {}
        for motor, switch in enumerate(self.settings.switches):
            if switch is None:
                continue
            where = f"motor.{motor}.endstop = {switch.pin!r}"
            if motor >= self.motors:
                self._refuse(f"{where}: the board on {self.settings.serial} has no motor {motor}")
            why = avr_pins.refusal(switch.pin, self.mcu)
            port = avr_pins.resolve(switch.pin, self.mcu)
            if why is not None or port is None:
                self._refuse(f"{where}: {why or 'no such pin'}")
            flags = (SWITCH_PULL_UP if switch.pull_up else 0) | (
                SWITCH_ACTIVE_HIGH if switch.active_high else 0
            )
            wanted[motor] = where
            self._send(
                "config_switch", motor=motor, port=ord(port[1]), bit=int(port[2]), flags=flags
            )
        if not wanted:
            return
        self._answers.clear()

        def states() -> dict[int, int]:
            return {
                m.int("motor"): m.int("state") for m in self._answers if m.name == "switch_state"
            }

        timeout_s = self.settings.connect_timeout_ns / 1e9
        if not self._wait(lambda: set(wanted) <= set(states()), timeout_s):
            self._give_up("config_switch")
        for motor, state in states().items():
            if motor in wanted and state == SWITCH_NONE:
                self._refuse(f"{wanted[motor]}: the board refused the pin")

    def _refuse(self, why: str) -> NoReturn:
        self.close()
        raise RobotError(why)

    def _give_up(self, what: str) -> NoReturn:
        self.close()
        raise RobotError(f"the board on {self.settings.serial} did not answer {what}")


__all__ = ["PROTOCOL", "BoardLink", "protocol_mismatch"]
