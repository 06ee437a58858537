"""A fake Klipper MCU on a pty, written by the project from the protocol.

It serves its own data dictionary (with message ids of its own choosing,
some negative, some two bytes long), acks and naks blocks by sequence
number, keeps a 32-bit tick counter that wraps, queues and times steps as
``queue_step`` describes, stops steppers through trsync (trigger and
timeout), and shuts down, as the firmware does, on every limit the host must
never reach:

- ``queue_step`` with count 0 ("Invalid count parameter"); a count above
  65535 is read in 16 bits (as the firmware does), an ``add`` outside an
  int16 likewise, and both are recorded in ``violations``, as is a move
  whose interval, grown by ``add`` after each step, leaves 1 .. 2**32 - 1
  (the firmware's 32-bit arithmetic would wrap it, or make two steps on
  one tick);
- a first step (or a trsync timeout) already in the past ("Timer too close");
- a chained move whose first step lies more than 1 ms before the end of the
  one before ("Stepper too far in past");
- more queued moves than ``move_count``, all steppers together ("Move queue
  overflow");
- ``reset_step_clock`` while the stepper steps ("Can't reset time when
  stepper active");
- any schedule more than 2**31 ticks away (it reads as the past);
- an endstop on a pin a stepper or an output has ("Not an input pin"), an
  ``endstop_home`` for a trsync that is none, or sampling from the past.

Endstops run as endstop.c does: ``endstop_home`` samples the pin from its
clock every ``rest_ticks``; a sample that matches ``pin_value`` is followed
by ``sample_count - 1`` more, ``sample_ticks`` apart, and if every one
matches it triggers the trsync with its reason (which stops the steppers
tied to it, and reports ``trsync_state``); ``sample_count`` 0 disarms it.
A switch (``switch``) is wired to a pin: pressed once a stepper's position
reaches a given one (a sample at a step's tick reads it after that step),
or held pressed or released by hand (``press``).

In shutdown it answers only the commands Klipper runs in shutdown
(``get_config``, ``get_clock``, ``clear_shutdown``, ``emergency_stop``, ...),
the others with ``is_shutdown``; its steppers are stopped and keep their
positions. ``stalled`` makes it fall behind (no step, no timer), and
``inject_shutdown`` shuts it down, as a loaded Linux MCU does.

Steps are made as stepper.c makes them: the first ``interval`` ticks after
the step before, then each interval ``add`` ticks longer than the last.
``expect(step_pin, ticks, early)`` gives a stepper the exact tick of every
step it should make; each step made is then checked as it happens (never
late, at most ``early`` ticks early, at most half its exact interval early,
no step beyond those expected) and any miss is a violation.

Time. ``clock_ns`` is the host's time line (``time.monotonic_ns`` or a test's
virtual clock); the MCU's tick is ``tick0 + (clock_ns() - boot) * freq / 1e9``.
Steps are computed when the fake looks (each ``settle``, each command), in
tick order, so a test in virtual time gets exact, repeatable ticks. In
virtual time call ``settle()`` after the host writes; ``serving()`` runs a
thread for calls that wait for answers (``open``, ``halt``, ``reinit``). In
real time, ``start()`` runs the thread for good.

The serial port is a symlink (as /dev/serial/by-id/... is) to the pty's
slave; ``reset`` (or ``config_reset`` in ``linux`` mode) re-creates the pty
as a rebooting board re-enumerates, and ``unplug()`` makes it vanish.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
import tty
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import TypeVar

from halfstep.robots.klipper.codec import (
    IDENTIFY_FORMAT,
    IDENTIFY_RESPONSE_FORMAT,
    CodecError,
    Deframer,
    MessageFormat,
    build_dictionary_json,
    decode_vlq,
    encode_block,
)

_T = TypeVar("_T")

# The command formats this fake serves, with the flag "runs in shutdown".
COMMANDS: dict[str, bool] = {
    IDENTIFY_FORMAT: True,
    "get_uptime": True,
    "get_clock": True,
    "get_config": True,
    "allocate_oids count=%c": False,
    "finalize_config crc=%u": False,
    "emergency_stop": True,
    "clear_shutdown": True,
    "config_stepper oid=%c step_pin=%c dir_pin=%c invert_step=%c step_pulse_ticks=%u": False,
    "queue_step oid=%c interval=%u count=%hu add=%hi": False,
    "set_next_step_dir oid=%c dir=%c": False,
    "reset_step_clock oid=%c clock=%u": False,
    "stepper_get_position oid=%c": False,
    "stepper_stop_on_trigger oid=%c trsync_oid=%c": False,
    "config_trsync oid=%c": False,
    "trsync_start oid=%c report_clock=%u report_ticks=%u expire_reason=%c": False,
    "trsync_set_timeout oid=%c clock=%u": False,
    "trsync_trigger oid=%c reason=%c": False,
    "config_digital_out oid=%c pin=%u value=%c default_value=%c max_duration=%u": False,
    "update_digital_out oid=%c value=%c": False,
    "config_endstop oid=%c pin=%c pull_up=%c": False,
    "endstop_home oid=%c clock=%u sample_ticks=%u sample_count=%c rest_ticks=%u pin_value=%c "
    "trsync_oid=%c trigger_reason=%c": False,
    "endstop_query_state oid=%c": False,
}
RESPONSES = (
    IDENTIFY_RESPONSE_FORMAT,
    "uptime high=%u clock=%u",
    "clock clock=%u",
    "config is_config=%c crc=%u is_shutdown=%c move_count=%hu",
    "shutdown clock=%u static_string_id=%hu",
    "is_shutdown static_string_id=%hu",
    "stepper_position oid=%c pos=%i",
    "trsync_state oid=%c can_trigger=%c trigger_reason=%c clock=%u",
    "stats count=%u sum=%u sumsq=%u",
    "endstop_state oid=%c homing=%c next_clock=%u pin_value=%c",
    "starting",
)
SHUTDOWN_REASONS = (
    "Invalid count parameter",
    "Timer too close",
    "Stepper too far in past",
    "Move queue overflow",
    "Can't reset time when stepper active",
    "Can't assign oid",
    "Invalid oid type",
    "oids already allocated",
    "Invalid command",
    "Command parser error",
    "Command request",
    "Shutdown cleared when not shutdown",
    "Can't add signal that is already active",
    "config_reset only available when shutdown",
    "Not an output pin",
    "Not an input pin",
)
U32 = 1 << 32
STATS_TICKS_S = 5  # the MCU reports stats every 5 s of its own, unasked


class McuShutdown(Exception):
    pass


def _signed(value: int) -> int:
    """A VLQ's value as a signed 32-bit number (how the firmware reads ``%hi``'s bits)."""
    value &= U32 - 1
    return value - U32 if value >= 1 << 31 else value


@dataclass
class Step:
    tick: int  # 64-bit, on the MCU's extended clock
    dir: int  # the DIR pin's value: 1 or 0


@dataclass
class _Move:
    interval: int
    count: int
    dir: int
    add: int = 0


@dataclass
class _Expected:
    """The exact ticks of the steps a stepper should make, and how early each may be."""

    ticks: deque[Fraction]
    early: Fraction
    slack: Fraction
    before: Fraction | None = None  # the exact tick of the step before
    checked: int = 0


@dataclass
class _Stepper:
    oid: int
    step_pin: str
    dir_pin: str
    pulse_ticks: int
    queue: deque[_Move] = field(default_factory=deque)
    remaining: int = 0  # steps left in the loaded move (0: idle)
    interval: int = 0
    add: int = 0
    next_tick: int = 0  # the next step, or the last one made when idle
    last_step: int | None = None
    next_dir: int = 0
    queued_dir: int = 0  # the direction of the last move queued
    dir: int = 0  # the DIR pin now
    need_reset: bool = False
    position: int = 0
    signal: int | None = None  # the trsync that stops it
    steps: list[Step] = field(default_factory=list)
    expected: _Expected | None = None


@dataclass
class _Switch:
    """A simulated switch on an input pin: pressed once a stepper's position
    reaches ``at`` (from above if ``below``, else from below), or by hand."""

    step_pin: str | None
    at: int
    below: bool
    pressed_value: int  # what the pin reads pressed (0: to ground, with a pull-up)
    forced: bool | None = None  # pressed or released by hand, whatever the position


@dataclass
class _Endstop:
    """endstop.c's state: sampling at ``waketime`` while homing."""

    oid: int
    pin: str
    pull_up: int
    waketime: int | None = None  # the next sample, while it samples
    homing: bool = False
    sample_ticks: int = 0
    sample_count: int = 0
    rest_ticks: int = 0
    pin_value: int = 0
    trsync: int = 0
    trigger_reason: int = 0
    trigger_count: int = 0
    oversampling: bool = False
    nextwake: int = 0
    samples: int = 0  # reads of the pin while homing (tests)


@dataclass
class _Trsync:
    oid: int
    can_trigger: bool = False
    expire: int | None = None
    expire_reason: int = 0
    trigger_reason: int = 0
    signals: list[int] = field(default_factory=list)
    triggers: int = 0


class FakeMcu:
    """A Klipper MCU for tests; see the module docstring."""

    def __init__(
        self,
        directory: str | Path,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        *,
        freq: int = 16_000_000,
        move_count: int = 256,
        tick0: int = 0,
        linux: bool = False,
        pins: int = 32,
        late_ns: int = 0,
    ) -> None:
        self.path = Path(directory) / "mcu-serial"
        self.clock_ns = clock_ns
        self.freq = freq
        self.move_count_config = move_count
        self.tick0 = tick0
        self.linux = linux
        # In real time the fake reads a command when its thread gets to it,
        # which on a loaded machine is late; a real MCU reads it at once.
        # ``late_ns`` forgives that much lateness in "Timer too close".
        self.late_ticks = late_ns * freq // 1_000_000_000
        self.pin_names = [f"P{chr(65 + i // 16)}{i % 16}" for i in range(pins)]
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._running = False
        self._master: int | None = None
        self._slave: int | None = None
        self.boots = 0
        self.violations: list[str] = []
        self.log: list[tuple[int, str, dict[str, int | bytes]]] = []  # (tick, name, params)
        # faults to inject
        self.lose_inbound = 0  # next n blocks from the host vanish
        self.corrupt_inbound = 0  # next n blocks from the host arrive with a bad CRC
        self.lose_outbound = 0  # next n blocks to the host vanish (acks, responses)
        self.mute = False  # answer nothing (a hung board)
        self.stalled = False  # make no step and fire no timer (an MCU fallen behind)
        self.switches: dict[str, _Switch] = {}  # the board's wiring: kept across reboots
        self._build_dictionary()
        self._boot()

    # -- the dictionary ------------------------------------------------------

    def _build_dictionary(self) -> None:
        commands: dict[str, int] = {}
        self.formats: dict[int, MessageFormat] = {}
        self.flags: dict[str, bool] = {}
        # Ids of its own choosing: identify is 1 (fixed); the rest from 90 up
        # (two-byte VLQs) and a few negative ones.
        next_id = 90
        for index, text in enumerate(COMMANDS):
            msgid = 1 if text == IDENTIFY_FORMAT else (-(index + 2) if index % 5 == 3 else next_id)
            if msgid == next_id:
                next_id += 1
            commands[text] = msgid
            message = MessageFormat.parse(msgid, text)
            self.formats[msgid] = message
            self.flags[message.name] = COMMANDS[text]
        responses: dict[str, int] = {}
        self.responses: dict[str, MessageFormat] = {}
        for index, text in enumerate(RESPONSES):
            msgid = 0 if index == 0 else 40 + index * 3
            responses[text] = msgid
            message = MessageFormat.parse(msgid, text)
            self.responses[message.name] = message
        self.static = {text: index + 2 for index, text in enumerate(SHUTDOWN_REASONS)}
        constants: dict[str, int | str] = {
            "CLOCK_FREQ": self.freq,
            "MCU": "linux" if self.linux else "fake",
            "RECEIVE_WINDOW": 192,
            "SERIAL_BAUD": 250000,
        }
        commands_out = dict(commands)
        if self.linux:
            commands_out["config_reset"] = 200
            self.formats[200] = MessageFormat.parse(200, "config_reset")
            self.flags["config_reset"] = True
        else:
            commands_out["reset"] = 201
            self.formats[201] = MessageFormat.parse(201, "reset")
            self.flags["reset"] = True
        self.dictionary = build_dictionary_json(
            commands_out,
            responses,
            enumerations={
                "pin": {f"{name}": index for index, name in enumerate(self.pin_names)},
                "static_string_id": self.static,
            },
            constants=constants,
            version="fake-1",
        )

    # -- life ------------------------------------------------------------------

    def _boot(self) -> None:
        """Power on (or reboot): a fresh pty, a fresh state."""
        self._close_pty()
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        tmp = self.path.with_suffix(".new")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(os.ttyname(slave))
        tmp.replace(self.path)
        self.boots += 1
        self.boot_ns = self.clock_ns()
        self.expect_seq = 0
        self.deframer = Deframer()
        self.shutdown_reason: str | None = None
        self.oid_count: int | None = None
        self.finalized = False
        self.crc = 0
        self.move_count = 0
        self.steppers: dict[int, _Stepper] = {}
        self.trsyncs: dict[int, _Trsync] = {}
        self.outputs: dict[int, tuple[str, int, int]] = {}  # oid -> pin, value, default
        self.endstops: dict[int, _Endstop] = {}
        self.moves_used = 0
        self._next_stats = self.freq * STATS_TICKS_S
        self._out = bytearray()

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None

    def unplug(self) -> None:
        """The board vanishes: the port closes and its path is gone."""
        with self._lock:
            self._close_pty()
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()

    def close(self) -> None:
        self.stop()
        self.unplug()

    # -- time ---------------------------------------------------------------------

    def tick(self) -> int:
        """Now, on the MCU's 64-bit tick line (the wire carries its low 32 bits)."""
        return self.tick0 + (self.clock_ns() - self.boot_ns) * self.freq // 1_000_000_000

    def _extend(self, clock32: int, now: int) -> int:
        """A 32-bit clock read as the firmware does: within 2**31 of now."""
        diff = (clock32 - now) % U32
        if diff >= 1 << 31:
            diff -= U32
        return now + diff

    # -- threads ---------------------------------------------------------------------

    def start(self) -> None:
        """Serve in a thread of its own (real time)."""
        if self._thread is not None:
            return
        self._running = True
        self._thread = threading.Thread(target=self._serve, name="fake-mcu", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(5)
            self._thread = None

    @contextlib.contextmanager
    def serving(self) -> Iterator[None]:
        """Serve in a thread for the duration (calls that wait for answers)."""
        self.start()
        try:
            yield
        finally:
            self.stop()
            self.settle()

    def _serve(self) -> None:
        while self._running:
            master = self._master
            if master is None:
                time.sleep(0.001)
                continue
            with contextlib.suppress(OSError, ValueError):
                select.select([master], [], [], 0.001)
            self.settle()

    def settle(self) -> None:
        """Read and handle what the host wrote; make the steps due by now."""
        with self._lock:
            master = self._master
            if master is None:
                return
            while True:
                try:
                    data = os.read(master, 4096)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break  # the host end is closed: nothing to read
                if not data:
                    break
                self._receive(data)
            self._run(self.tick())
            self._flush()

    # -- blocks in and out ---------------------------------------------------------------

    def _receive(self, data: bytes) -> None:
        for block in self.deframer.feed(data):
            if self.mute:
                continue
            if self.lose_inbound:
                self.lose_inbound -= 1
                continue
            if self.corrupt_inbound:
                self.corrupt_inbound -= 1
                self.deframer.errors += 1
                self._send_empty()  # a NAK: the seq still expected
                continue
            if block.seq != self.expect_seq:
                self._send_empty()  # NAK: says which seq is expected
                continue
            self.expect_seq = (self.expect_seq + 1) & 0x0F
            self._send_empty()  # ACK
            with contextlib.suppress(McuShutdown):
                self._dispatch(block.payload)

    def _send_empty(self) -> None:
        self._send_block(b"")

    def _send_block(self, payload: bytes) -> None:
        if self.mute:
            return
        if self.lose_outbound:
            self.lose_outbound -= 1
            return
        self._out += encode_block(self.expect_seq, payload)

    def _flush(self) -> None:
        if self._master is None or not self._out:
            return
        try:
            written = os.write(self._master, self._out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._out.clear()
            return
        del self._out[:written]

    def send(self, name: str, **values: int | bytes) -> None:
        out = bytearray()
        self.responses[name].encode(out, values)
        self._send_block(bytes(out))

    # -- commands ------------------------------------------------------------------------

    def _dispatch(self, payload: bytes) -> None:
        pos = 0
        while pos < len(payload):
            try:
                msgid, pos = decode_vlq(payload, pos)
                message = self.formats.get(msgid)
                if message is None:
                    self.shutdown("Invalid command")
                    return
                start = pos
                params, pos = message.decode(payload, pos)
                raw = []
                for _ in message.params if message.name == "queue_step" else ():
                    value, start = decode_vlq(payload, start)
                    raw.append(value)
            except CodecError:
                self.shutdown("Command parser error")
                return
            now = self.tick()
            # What is due before this tick happens first; a command and a step
            # at the same tick: the command first.
            self._run(now - 1)
            values = {k: v for k, v in params.items() if isinstance(v, int)}
            self.log.append((now, message.name, dict(params)))
            if self.shutdown_reason is not None and not self.flags[message.name]:
                self.send("is_shutdown", static_string_id=self.static[self.shutdown_reason])
                continue
            handler = getattr(self, "_cmd_" + message.name)
            if raw and raw[2] > 0xFFFF:
                self.violations.append(f"queue_step count={raw[2]} (read as {raw[2] & 0xFFFF})")
            if raw and not -(1 << 15) <= _signed(raw[3]) < 1 << 15:
                self.violations.append(f"queue_step add={_signed(raw[3])} is not an int16")
            handler(now, **values)
            if message.name in ("reset", "config_reset"):
                return

    def shutdown(self, reason: str) -> None:
        if self.shutdown_reason is None:
            self.shutdown_reason = reason
            for stepper in self.steppers.values():
                self._stop_stepper(stepper)
            for trsync in self.trsyncs.values():
                trsync.can_trigger = False
                trsync.expire = None
                trsync.signals.clear()
            for oid, (pin, _value, default) in self.outputs.items():
                self.outputs[oid] = (pin, default, default)
            for endstop in self.endstops.values():
                endstop.waketime = None  # every timer is gone in a shutdown
        self.send("shutdown", clock=self.tick() % U32, static_string_id=self.static[reason])
        raise McuShutdown(reason)

    def inject_shutdown(self, reason: str = "Timer too close") -> None:
        """Shut down now, as the firmware does (a stall first leaves steps due unmade)."""
        with self._lock:
            self.stalled = False
            with contextlib.suppress(McuShutdown):
                self.shutdown(reason)
            self._flush()

    def _stepper(self, oid: int) -> _Stepper:
        return self._object(self.steppers, oid)

    def _trsync(self, oid: int) -> _Trsync:
        return self._object(self.trsyncs, oid)

    def _object(self, kind: dict[int, _T], oid: int) -> _T:
        """Object ``oid`` of one kind; another oid shuts the MCU down, as Klipper's does."""
        found = kind.get(oid)
        if found is None:
            self.shutdown("Invalid oid type")
        assert found is not None
        return found

    def _assign(self, oid: int) -> None:
        if (
            self.oid_count is None
            or oid >= self.oid_count
            or self.finalized
            or oid in self.steppers
            or oid in self.trsyncs
            or oid in self.outputs
            or oid in self.endstops
        ):
            self.shutdown("Can't assign oid")

    def _pin(self, number: int) -> str:
        if not 0 <= number < len(self.pin_names):
            self.shutdown("Not an output pin")
        return self.pin_names[number]

    def _cmd_identify(self, now: int, offset: int, count: int) -> None:
        data = self.dictionary[offset : offset + count]
        self.send("identify_response", offset=offset, data=data)

    def _cmd_get_uptime(self, now: int) -> None:
        self.send("uptime", high=now >> 32, clock=now % U32)

    def _cmd_get_clock(self, now: int) -> None:
        self.send("clock", clock=now % U32)

    def _cmd_get_config(self, now: int) -> None:
        self.send(
            "config",
            is_config=int(self.finalized),
            crc=self.crc,
            is_shutdown=int(self.shutdown_reason is not None),
            move_count=self.move_count,
        )

    def _cmd_allocate_oids(self, now: int, count: int) -> None:
        if self.oid_count is not None:
            self.shutdown("oids already allocated")
        self.oid_count = count

    def _cmd_finalize_config(self, now: int, crc: int) -> None:
        self.finalized = True
        self.crc = crc
        self.move_count = self.move_count_config

    def _cmd_emergency_stop(self, now: int) -> None:
        self.shutdown("Command request")

    def _cmd_clear_shutdown(self, now: int) -> None:
        if self.shutdown_reason is None:
            self.shutdown("Shutdown cleared when not shutdown")
        self.shutdown_reason = None

    def _cmd_reset(self, now: int) -> None:
        self._reboot()

    def _cmd_config_reset(self, now: int) -> None:
        if self.shutdown_reason is None:
            self.shutdown("config_reset only available when shutdown")
        self._reboot()

    def _reboot(self) -> None:
        self._flush()
        self._boot()

    def _cmd_config_stepper(  # noqa: PLR0917 - the command's parameters
        self,
        now: int,
        oid: int,
        step_pin: int,
        dir_pin: int,
        invert_step: int,
        step_pulse_ticks: int,
    ) -> None:
        self._assign(oid)
        self.steppers[oid] = _Stepper(
            oid, self._pin(step_pin), self._pin(dir_pin), step_pulse_ticks
        )

    def _cmd_config_trsync(self, now: int, oid: int) -> None:
        self._assign(oid)
        self.trsyncs[oid] = _Trsync(oid)

    def _cmd_config_digital_out(  # noqa: PLR0917 - the command's parameters
        self, now: int, oid: int, pin: int, value: int, default_value: int, max_duration: int
    ) -> None:
        self._assign(oid)
        self.outputs[oid] = (self._pin(pin), value, default_value)

    def _cmd_update_digital_out(self, now: int, oid: int, value: int) -> None:
        if oid not in self.outputs:
            self.shutdown("Invalid oid type")
        pin, _, default = self.outputs[oid]
        self.outputs[oid] = (pin, value, default)

    def _cmd_set_next_step_dir(self, now: int, oid: int, dir: int) -> None:
        self._stepper(oid).next_dir = 1 if dir else 0

    def _cmd_reset_step_clock(self, now: int, oid: int, clock: int) -> None:
        stepper = self._stepper(oid)
        if stepper.remaining:
            self.shutdown("Can't reset time when stepper active")
        stepper.next_tick = self._extend(clock, now)
        stepper.need_reset = False

    def _cmd_queue_step(self, now: int, oid: int, interval: int, count: int, add: int) -> None:
        stepper = self._stepper(oid)
        if self.moves_used >= self.move_count:
            self.shutdown("Move queue overflow")
        if not count:
            self.shutdown("Invalid count parameter")
        last_interval = interval + (count - 1) * add
        if not (min(interval, last_interval) >= 1 and max(interval, last_interval) < U32):
            self.violations.append(
                f"queue_step interval={interval} count={count} add={add}: an interval of "
                f"{last_interval} ticks (the firmware's uint32 would wrap)"
            )
        direction = stepper.next_dir
        if stepper.remaining:
            self.moves_used += 1
            stepper.queue.append(_Move(interval, count, direction, add))
            stepper.queued_dir = direction
        elif stepper.need_reset:
            return  # ignored until reset_step_clock, as after a trsync stop
        else:
            stepper.queued_dir = direction
            stepper.dir = direction
            stepper.remaining = count
            stepper.interval = interval + add
            stepper.add = add
            stepper.next_tick += interval
            if stepper.next_tick < now - self.late_ticks:
                self.shutdown("Timer too close")

    def _cmd_stepper_get_position(self, now: int, oid: int) -> None:
        stepper = self._stepper(oid)
        self.send("stepper_position", oid=oid, pos=stepper.position)

    def _cmd_stepper_stop_on_trigger(self, now: int, oid: int, trsync_oid: int) -> None:
        stepper = self._stepper(oid)
        trsync = self._trsync(trsync_oid)
        if stepper.signal is not None:
            self.shutdown("Can't add signal that is already active")
        stepper.signal = trsync_oid
        trsync.signals.append(oid)

    def _cmd_trsync_start(
        self, now: int, oid: int, report_clock: int, report_ticks: int, expire_reason: int
    ) -> None:
        trsync = self._trsync(oid)
        for stepper_oid in trsync.signals:
            self.steppers[stepper_oid].signal = None
        trsync.signals.clear()
        trsync.can_trigger = True
        trsync.expire = None
        trsync.expire_reason = expire_reason
        trsync.trigger_reason = 0

    def _cmd_trsync_set_timeout(self, now: int, oid: int, clock: int) -> None:
        trsync = self._trsync(oid)
        if not trsync.can_trigger:
            return
        expire = self._extend(clock, now)
        if expire < now - self.late_ticks:
            self.shutdown("Timer too close")
        trsync.expire = expire

    def _cmd_trsync_trigger(self, now: int, oid: int, reason: int) -> None:
        trsync = self._trsync(oid)
        self._trigger(trsync, reason)
        trsync.can_trigger = False
        trsync.expire = None
        self.send(
            "trsync_state", oid=oid, can_trigger=0, trigger_reason=trsync.trigger_reason, clock=0
        )

    def _cmd_config_endstop(self, now: int, oid: int, pin: int, pull_up: int) -> None:
        self._assign(oid)
        if not 0 <= pin < len(self.pin_names):
            self.shutdown("Not an input pin")
        name = self.pin_names[pin]
        for stepper in self.steppers.values():
            if name in (stepper.step_pin, stepper.dir_pin):
                self.shutdown("Not an input pin")
        for out_pin, _value, _default in self.outputs.values():
            if name == out_pin:
                self.shutdown("Not an input pin")
        # %c is read in 8 bits: the firmware's int8_t makes 255 a -1 (pull-down).
        self.endstops[oid] = _Endstop(oid, name, pull_up - 256 if pull_up > 127 else pull_up)

    def _cmd_endstop_home(  # noqa: PLR0917 - the command's parameters
        self,
        now: int,
        oid: int,
        clock: int,
        sample_ticks: int,
        sample_count: int,
        rest_ticks: int,
        pin_value: int,
        trsync_oid: int,
        trigger_reason: int,
    ) -> None:
        endstop = self._object(self.endstops, oid)
        endstop.waketime = None
        endstop.sample_ticks = sample_ticks
        endstop.sample_count = sample_count
        if not sample_count:
            endstop.homing = False  # checking disabled
            return
        trsync = self._trsync(trsync_oid)
        endstop.rest_ticks = rest_ticks
        endstop.trigger_count = sample_count
        endstop.oversampling = False
        endstop.homing = True
        endstop.pin_value = 1 if pin_value else 0
        endstop.trsync = trsync.oid
        endstop.trigger_reason = trigger_reason
        wake = self._extend(clock, now)
        if wake < now - self.late_ticks:
            self.shutdown("Timer too close")
        endstop.waketime = wake

    def _cmd_endstop_query_state(self, now: int, oid: int) -> None:
        endstop = self._object(self.endstops, oid)
        self.send(
            "endstop_state",
            oid=oid,
            homing=int(endstop.homing),
            next_clock=endstop.nextwake % U32,
            pin_value=self.read_pin(endstop.pin),
        )

    # -- the timers -------------------------------------------------------------------

    def _trigger(self, trsync: _Trsync, reason: int) -> bool:
        if not trsync.can_trigger:
            return False
        trsync.trigger_reason = reason
        trsync.can_trigger = False
        trsync.triggers += 1
        for oid in trsync.signals:
            stepper = self.steppers[oid]
            stepper.signal = None
            self._stop_stepper(stepper)
        trsync.signals.clear()
        return True

    def _trigger_and_report(self, trsync: _Trsync, reason: int, at: int) -> None:
        """A timer's trigger (an endstop's, an expiry): reported at ``at`` if it fired."""
        if self._trigger(trsync, reason):
            self.send(
                "trsync_state",
                oid=trsync.oid,
                can_trigger=0,
                trigger_reason=trsync.trigger_reason,
                clock=at % U32,
            )

    def _stop_stepper(self, stepper: _Stepper) -> None:
        self.moves_used -= len(stepper.queue)
        stepper.queue.clear()
        stepper.remaining = 0
        stepper.next_tick = 0
        stepper.need_reset = True
        stepper.next_dir = stepper.queued_dir = stepper.dir = 0

    def _run(self, until: int) -> None:
        """Make every step and fire every timer due by ``until``, in tick order."""
        if self.shutdown_reason is not None or self.stalled:
            return
        try:
            while True:
                best: tuple[int, int, object] | None = None
                for stepper in self.steppers.values():
                    if stepper.remaining and stepper.next_tick <= until:
                        candidate = (stepper.next_tick, 1, stepper)
                        if best is None or candidate[:2] < best[:2]:
                            best = candidate
                for trsync in self.trsyncs.values():
                    if trsync.expire is not None and trsync.expire <= until:
                        candidate = (trsync.expire, 0, trsync)
                        if best is None or candidate[:2] < best[:2]:
                            best = candidate
                for endstop in self.endstops.values():
                    # A sample at a step's tick reads the pin after that step.
                    if endstop.waketime is not None and endstop.waketime <= until:
                        candidate = (endstop.waketime, 2, endstop)
                        if best is None or candidate[:2] < best[:2]:
                            best = candidate
                if self._next_stats <= until and (best is None or self._next_stats < best[0]):
                    self._next_stats += self.freq * STATS_TICKS_S
                    self.send("stats", count=0, sum=0, sumsq=0)
                    continue
                if best is None:
                    return
                at, _, item = best
                if isinstance(item, _Endstop):
                    self._sample(item, at)
                elif isinstance(item, _Trsync):
                    item.expire = None
                    self._trigger_and_report(item, item.expire_reason, at)
                else:
                    assert isinstance(item, _Stepper)
                    self._step(item, at)
        except McuShutdown:
            return

    def _sample(self, endstop: _Endstop, at: int) -> None:
        """endstop.c's timer: sample; on a match, oversample; then trigger the trsync."""
        assert endstop.waketime == at
        endstop.samples += 1
        matches = self.read_pin(endstop.pin) == endstop.pin_value
        if not endstop.oversampling:
            nextwake = at + endstop.rest_ticks
            if not matches:
                endstop.waketime = nextwake
                return
            endstop.nextwake = nextwake
            endstop.oversampling = True
        elif not matches:
            endstop.oversampling = False
            endstop.waketime = endstop.nextwake
            endstop.trigger_count = endstop.sample_count
            return
        count = endstop.trigger_count - 1
        if not count:
            endstop.waketime = None  # SF_DONE: it samples no more (homing stays set)
            trsync = self.trsyncs[endstop.trsync]
            self._trigger_and_report(trsync, endstop.trigger_reason, at)
            return
        endstop.trigger_count = count
        endstop.waketime = at + endstop.sample_ticks

    # -- the switches ------------------------------------------------------------------

    def switch(
        self,
        pin: str,
        *,
        step_pin: str | None = None,
        at: int = 0,
        below: bool = True,
        pressed_value: int = 0,
    ) -> None:
        """Wire a switch to ``pin``: pressed once the stepper on ``step_pin`` is
        at position ``at`` or past it (below it if ``below``)."""
        with self._lock:
            self.switches[pin] = _Switch(step_pin, at, below, pressed_value)

    def press(self, pin: str, pressed: bool | None) -> None:
        """Hold the switch on ``pin`` pressed (True), released (False), or let
        the stepper's position decide again (None)."""
        with self._lock:
            self.switches[pin].forced = pressed

    def pressed(self, pin: str) -> bool:
        switch = self.switches.get(pin)
        if switch is None:
            return False
        if switch.forced is not None:
            return switch.forced
        if switch.step_pin is None:
            return False
        try:
            position = self.stepper_on(switch.step_pin).position
        except KeyError:
            return False
        return position <= switch.at if switch.below else position >= switch.at

    def read_pin(self, pin: str) -> int:
        """The pin's level: a switch's, or the pull's with nothing wired (0 without)."""
        switch = self.switches.get(pin)
        if switch is None:
            pulls = [e.pull_up for e in self.endstops.values() if e.pin == pin]
            return 1 if pulls and pulls[0] > 0 else 0
        return switch.pressed_value if self.pressed(pin) else 1 - switch.pressed_value

    def _step(self, stepper: _Stepper, at: int) -> None:
        stepper.steps.append(Step(at, stepper.dir))
        if stepper.expected is not None:
            self._check_step(stepper, stepper.expected, at)
        stepper.position += 1 if stepper.dir else -1
        stepper.last_step = at
        stepper.remaining -= 1
        if stepper.remaining:
            stepper.next_tick = at + stepper.interval
            stepper.interval += stepper.add
            return
        stepper.next_tick = at
        if not stepper.queue:
            return
        move = stepper.queue.popleft()
        self.moves_used -= 1
        stepper.dir = move.dir
        stepper.remaining = move.count
        stepper.interval = move.interval + move.add
        stepper.add = move.add
        stepper.next_tick = at + move.interval
        unstep = at + stepper.pulse_ticks
        if stepper.next_tick < unstep - self.freq // 1000:
            self.shutdown("Stepper too far in past")

    def _check_step(self, stepper: _Stepper, expected: _Expected, at: int) -> None:
        """A step made at ``at``, against the exact tick it is due at."""
        number = len(stepper.steps)
        if not expected.ticks:
            self.violations.append(f"{stepper.step_pin}: step {number} at {at} was not expected")
            return
        exact = expected.ticks.popleft()
        expected.checked += 1
        early = exact - at
        if early < -expected.slack:
            self.violations.append(f"{stepper.step_pin}: step {number} late by {-early} ticks")
        elif early > expected.early + expected.slack:
            self.violations.append(f"{stepper.step_pin}: step {number} early by {early} ticks")
        before = expected.before
        if before is not None and 2 * (early - expected.slack) > exact - before:
            self.violations.append(
                f"{stepper.step_pin}: step {number} early by {early} ticks, more than half "
                f"its interval ({exact - before} ticks)"
            )
        expected.before = exact

    # -- what tests look at ---------------------------------------------------------------

    def expect(
        self,
        step_pin: str,
        ticks: Iterable[Fraction],
        *,
        early: Fraction,
        slack: Fraction = Fraction(0),
        before: Fraction | None = None,
    ) -> None:
        """Check every step the stepper on ``step_pin`` makes from now on against ``ticks``.

        Each step is due at its exact tick: it may be at most ``early`` ticks
        before it (and at most half the exact interval since the step before,
        ``before`` for the first), never after; ``slack`` allows for the
        host's estimate of this clock.
        """
        with self._lock:
            self.stepper_on(step_pin).expected = _Expected(
                deque(ticks), Fraction(early), Fraction(slack), before
            )

    def unchecked(self, step_pin: str) -> int:
        """How many expected steps the stepper on ``step_pin`` has not made (yet)."""
        with self._lock:
            expected = self.stepper_on(step_pin).expected
            return 0 if expected is None else len(expected.ticks)

    def exact_tick(self, ns: int) -> Fraction:
        """The exact (fractional) tick at host time ``ns``."""
        return self.tick0 + Fraction((ns - self.boot_ns) * self.freq, 1_000_000_000)

    def stepper_on(self, step_pin: str) -> _Stepper:
        with self._lock:
            for stepper in self.steppers.values():
                if stepper.step_pin == step_pin:
                    return stepper
        raise KeyError(step_pin)

    def sent(self, name: str) -> list[dict[str, int | bytes]]:
        with self._lock:
            return [params for _, n, params in self.log if n == name]

    def ns_of(self, tick: int) -> int:
        """The host time of a 64-bit tick (inverse of ``tick``, rounded down)."""
        return self.boot_ns + (tick - self.tick0) * 1_000_000_000 // self.freq
