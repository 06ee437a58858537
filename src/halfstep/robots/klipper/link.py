"""The serial link to the MCU: the port, its messages, and the MCU's clock.

How this works. ``Link`` opens the MCU's serial port (pyserial, the
``halfstep[klipper]`` extra, imported only then), frames what the driver
sends into blocks through ``Transport`` (sequence numbers, acks,
retransmits) and decodes what comes back with the MCU's data dictionary.
Messages about the link itself it answers alone: ``clock`` (a sample for
``ClockSync``), ``uptime``, ``shutdown`` (the MCU's reason, a fault) and
``#output``; every other message goes to ``on_message``.

- ``read`` and ``write`` never block: the step process calls them when the
  port is readable (``fds`` is one epoll descriptor that stays the same
  across reconnects) or when the driver asks to be woken.
- ``pump`` and ``request_until`` are for the calls that wait for answers
  (``open``, ``halt``, ``reinit``): they wait through the host clock
  (``HostClock.wait``) until a deadline on that same clock.
- ``keep_alive`` asks for clock samples (fast at first, to fit the rate,
  then once a second) and files a fault when the MCU stops answering.

A port that closes or vanishes raises ``PortLost``; the driver makes it a
fault (``lost``).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import select
from collections.abc import Callable
from typing import Any

from halfstep.config.klipper import KlipperSettings
from halfstep.robots.base import RobotError
from halfstep.robots.klipper.clocksync import ClockSync
from halfstep.robots.klipper.codec import (
    IDENTIFY_RESPONSE,
    CodecError,
    Dictionary,
    Message,
    MessageFormat,
)
from halfstep.robots.klipper.hostclock import HostClock
from halfstep.robots.klipper.report import Reports
from halfstep.robots.klipper.runstate import MS
from halfstep.robots.klipper.serialport import open_failure, read_port
from halfstep.robots.klipper.transport import Transport

log = logging.getLogger(__name__)

# Clock samples: fast at first (to fit the rate), then once a second.
CLOCK_FAST_NS = 100 * MS
CLOCK_FAST_COUNT = 20
CLOCK_SLOW_NS = 1000 * MS
# A clock sample unanswered this long is asked again.
CLOCK_RETRY_NS = 1000 * MS
# Clock samples taken at connect, back to back: the fastest round trips among
# them give the offset (a loaded machine delays some answers by milliseconds).
HANDSHAKE_SAMPLES = 16
# Silent this long while something is unacked, or with no clock answer, and
# the MCU is gone.
LINK_TIMEOUT_NS = 1500 * MS
# One question asked while connecting is answered within this, or the MCU
# is not a Klipper MCU (or the baud rate is wrong).
REQUEST_TIMEOUT_NS = 2000 * MS
# The longest a waiting call sleeps before it looks again.
PUMP_NS = 10 * MS
# A port that is busy is tried again this often until the connect deadline.
OPEN_RETRY_NS = 50 * MS

# Before the dictionary: only identify_response (id 0) is known.
_BOOTSTRAP = Dictionary(responses={IDENTIFY_RESPONSE.msgid: IDENTIFY_RESPONSE})


class PortLost(Exception):
    """The serial port closed, vanished or failed."""


class Link:
    """The serial port to one MCU, its transport and dictionary, and its clock."""

    def __init__(
        self, settings: KlipperSettings, clock: HostClock, sync: ClockSync, reports: Reports
    ) -> None:
        self.settings = settings
        self.clock = clock
        self.sync = sync
        self.reports = reports
        self.on_message: Callable[[Message, int], None] = _ignore
        self.transport = Transport()
        self.dictionary: Dictionary | None = None
        self.fd: int | None = None
        self.shutdown: str | None = None  # the MCU's reason, once it shut down
        self.shutdown_tick: int | None = None  # when, if it said
        self.uptime: tuple[int, int] | None = None  # the answer to get_uptime
        self._epoll = select.epoll()
        self._serial: Any = None
        self._out = bytearray()
        self._clock_sent_ns: int | None = None
        self._clock_samples = 0
        self._next_clock_ns = 0
        self._last_clock_ns = 0

    @property
    def is_open(self) -> bool:
        return self.fd is not None

    @property
    def has_output(self) -> bool:
        """Bytes waiting for the port, or blocks the window has room for."""
        return bool(self._out) or self.transport.can_send

    def epoll_fd(self) -> int:
        return self._epoll.fileno()

    # -- the port ---------------------------------------------------------------------

    def open(self, deadline_ns: int, *, wait: bool) -> None:
        """Open the port afresh (a new transport, no dictionary, no fault)."""
        try:
            import serial
        except ImportError:
            raise RobotError(
                "the klipper robot needs pyserial: pip install 'halfstep[klipper]'"
            ) from None
        self.close()
        path = self.settings.serial
        while True:
            try:
                port = serial.Serial(
                    path, self.settings.baud, timeout=0, write_timeout=0, exclusive=True
                )
                break
            except (serial.SerialException, OSError, ValueError) as error:
                message, transient = open_failure(path, error)
                # At first a wrong path fails at once; after a firmware restart
                # or during R!! the port may be away while the board re-enumerates.
                if (not wait and not transient) or self.clock() >= deadline_ns:
                    raise RobotError(message) from None
                self.clock.wait(None, OPEN_RETRY_NS)
        self._serial = port
        fd = port.fileno()
        os.set_blocking(fd, False)
        self.fd = fd
        self._out.clear()
        self.transport = Transport()
        self.dictionary = None
        self.shutdown = None
        self.shutdown_tick = None
        self.uptime = None
        self._clock_sent_ns = None
        self._clock_samples = 0
        self.reports.clear()
        with contextlib.suppress(Exception):
            port.reset_input_buffer()

    def close(self) -> None:
        self.stop_listening()
        port, self._serial, self.fd = self._serial, None, None
        if port is not None:
            with contextlib.suppress(Exception):
                port.close()

    def close_for_good(self) -> None:
        self.close()
        with contextlib.suppress(OSError, ValueError):
            self._epoll.close()

    def lost(self, why: str) -> None:
        """The port failed: a fault, and the port closed."""
        self.reports.fault = why
        self.close()

    def listen(self) -> None:
        if self.fd is not None:
            with contextlib.suppress(OSError):
                self._epoll.register(self.fd, select.EPOLLIN)

    def stop_listening(self) -> None:
        if self.fd is not None:
            with contextlib.suppress(OSError, ValueError):
                self._epoll.unregister(self.fd)

    # -- messages ---------------------------------------------------------------------

    def send(self, name: str, /, **values: int) -> None:
        """Queue the command ``name`` of the MCU's dictionary."""
        assert self.dictionary is not None, "open() first"
        self.send_format(self.dictionary.command(name), **values)

    def send_format(self, message: MessageFormat, /, **values: int) -> None:
        out = bytearray()
        message.encode(out, values)
        self.transport.queue(bytes(out))

    def read(self, now_ns: int) -> None:
        """Take everything the port has, and handle its messages."""
        fd = self.fd
        if fd is None:
            return
        while True:
            try:
                data = read_port(fd)
            except OSError as error:
                raise PortLost(_port_error(self.settings.serial, error)) from None
            if data is None:
                return
            if not data:
                raise PortLost(f"the serial port {self.settings.serial} closed")
            payloads, urgent = self.transport.receive(data, now_ns)
            if urgent:
                self._out += urgent
            for payload in payloads:
                self._handle_payload(payload, now_ns)

    def _handle_payload(self, payload: bytes, now_ns: int) -> None:
        dictionary = self.dictionary
        if dictionary is None:
            try:
                messages = _BOOTSTRAP.decode(payload)
            except CodecError:
                return
        else:
            try:
                messages = dictionary.decode(payload)
            except CodecError as error:
                log.warning("klipper: a message from the MCU cannot be read: %s", error)
                return
        for message in messages:
            self._on_message(message, now_ns)

    def _on_message(self, message: Message, now_ns: int) -> None:
        name = message.name
        if name == "clock":
            sent = self._clock_sent_ns
            if sent is not None and self.sync.started:
                self.sync.add(sent, now_ns, message.int("clock"))
                self._clock_sent_ns = None
                self._last_clock_ns = now_ns
        elif name == "uptime":
            self.uptime = (message.int("high"), message.int("clock"))
        elif name in ("shutdown", "is_shutdown"):
            reason = (
                self.dictionary.static_string(message.int("static_string_id"))
                if self.dictionary is not None
                else "unknown"
            )
            # The first reason stands (the driver's own emergency_stop, after
            # it has read the positions, says "Command request").
            if self.shutdown is None:
                log.error("klipper: the MCU shut down: %s", reason)
                self.shutdown = reason
            if name == "shutdown" and self.sync.started and self.shutdown_tick is None:
                self.shutdown_tick = self.sync.extend(message.int("clock"), now_ns)
            if self.reports.fault is None:
                self.reports.fault = f"the MCU shut down: {reason}"
        elif name == "#output":
            log.info("klipper: MCU says: %s", message.params)
        else:
            self.on_message(message, now_ns)

    def write(self, now_ns: int) -> None:
        """Send what the transport lets go now; what the port does not take waits."""
        fd = self.fd
        if fd is None:
            return
        self._out += self.transport.output(now_ns)
        if not self._out:
            return
        try:
            written = os.write(fd, self._out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as error:
            raise PortLost(_port_error(self.settings.serial, error)) from None
        del self._out[:written]

    # -- waiting for answers (open, halt, reinit) ---------------------------------------------

    def pump(self, timeout_ns: int = PUMP_NS) -> None:
        """Write, wait up to ``timeout_ns`` for input, read, write."""
        now = self.clock()
        self.write(now)
        fd = self.fd
        if fd is None:
            raise PortLost(f"the serial port {self.settings.serial} is not open")
        wait = timeout_ns
        retransmit = self.transport.next_timeout_ns()
        if retransmit is not None:
            wait = max(0, min(wait, retransmit - now))
        readable = self.clock.wait(fd, wait)
        now = self.clock()
        if readable:
            self.read(now)
        self.write(now)

    def request_until(self, done: Callable[[], bool], deadline_ns: int) -> None:
        """Pump until ``done()``; past ``deadline_ns`` or a request timeout, a fault."""
        limit = min(deadline_ns, self.clock() + REQUEST_TIMEOUT_NS)
        while not done():
            if self.clock() >= limit:
                raise RobotError(
                    f"the MCU on {self.settings.serial} does not answer (is it a Klipper MCU, "
                    "and is baud right?)"
                )
            self.pump()

    # -- the MCU's clock ------------------------------------------------------------------

    def sync_clock(self, deadline_ns: int) -> None:
        """Start the clock sync: the MCU's uptime, then samples back to back."""
        sent = self.clock()
        self.uptime = None
        self.send("get_uptime")
        self.request_until(lambda: self.uptime is not None, deadline_ns)
        assert self.uptime is not None
        high, low = self.uptime
        self.sync.start(sent, self.clock(), (high << 32) | low)
        for _ in range(HANDSHAKE_SAMPLES):
            self._clock_sent_ns = self.clock()
            self.send("get_clock")
            self.request_until(lambda: self._clock_sent_ns is None, deadline_ns)
        self._last_clock_ns = self.clock()
        self._next_clock_ns = self.clock() + CLOCK_FAST_NS

    def keep_alive(self, now_ns: int) -> None:
        """Ask for a clock sample when due; a fault if the MCU went quiet."""
        transport = self.transport
        oldest = transport.oldest_unacked_ns()
        heard = transport.last_heard_ns
        if oldest is not None and now_ns - max(oldest, heard or 0) > LINK_TIMEOUT_NS:
            self.reports.fault = (
                f"the MCU stopped answering on {self.settings.serial} "
                f"(nothing acknowledged for {LINK_TIMEOUT_NS // MS} ms)"
            )
            return
        if now_ns - self._last_clock_ns > LINK_TIMEOUT_NS + CLOCK_SLOW_NS:
            self.reports.fault = (
                f"the MCU stopped answering on {self.settings.serial} (no clock answer for "
                f"{(now_ns - self._last_clock_ns) // MS} ms)"
            )
            return
        if now_ns >= self._next_clock_ns:
            if self._clock_sent_ns is None or now_ns - self._clock_sent_ns > CLOCK_RETRY_NS:
                self._clock_sent_ns = now_ns
                self.send("get_clock")
                self._clock_samples += 1
            fast = self._clock_samples < CLOCK_FAST_COUNT
            self._next_clock_ns = now_ns + (CLOCK_FAST_NS if fast else CLOCK_SLOW_NS)


def _ignore(message: Message, now_ns: int) -> None:
    pass


def _port_error(path: str, error: OSError) -> str:
    if error.errno in (errno.EIO, errno.ENXIO, errno.ENODEV):
        return f"the serial port {path} went away (unplugged, or the MCU reset)"
    return f"the serial port {path} failed: {error.strerror or error}"


__all__ = ["Link", "PortLost"]
