"""The step process's child: the robot driver's loop, in a process of its own.

``child_main`` is what ``StepProcess`` (``realtime/process.py``, the server's
side, which says why and how) spawns: it builds the robot, says ``hello``,
then runs ``Child``, one thread that is the only owner of the robot and the
clock: ``select`` until a little before the robot's next wake-up
(``spin_before_ns``: longer before one after a long wait), spin to it, poll
the robot, ``read`` what came, write what it can (``Outbox``, which never
blocks).
"""

from __future__ import annotations

import contextlib
import gc
import logging
import os
import select
import signal
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import FrameType
from typing import Any

from halfstep.config import TimingSettings
from halfstep.realtime.executor import Hello, StepClockStopped
from halfstep.realtime.host import Report, RobotHost
from halfstep.realtime.scheduling import TimingMode, prctl, setup_scheduling
from halfstep.realtime.wire import FrameReader, frame
from halfstep.robots.base import Robot

log = logging.getLogger("halfstep.realtime.process")

# The child's heartbeat: how often it says it is alive when it has nothing
# else to say.
BEAT_S = 0.1
# Log records beyond this backlog are dropped (and counted), so a server that
# does not read can never stall the step loop.
CHILD_LOG_BACKLOG = 256 * 1024
RECV_BYTES = 256 * 1024
# After a sleep the path from the wake-up to the robot's write runs slower
# (what it needs has gone cold: about 11 to 17 us after 2 ms, 8 us after
# 0.5 ms, 4.5 us with no sleep; docs/performance.md 4.1). So the loop warms
# the robot as its spin begins (``RobotHost.warm``: a poll with nothing due
# yet, and gpio's lines written again as they are). And a wait longer than
# LONG_WAIT_NS (a ramp's slow steps, a slow jog) ends in a longer spin: a
# tenth of the wait (LONG_SPIN_SHARE), at most LONG_SPIN_NS, with the robot
# warmed at its start and again ``spin_us`` before the wake-up. After a
# long sleep a machine is slow to come back up to speed (on the bench's
# virtual machine a batch of six steps after more than 3 ms asleep was
# 12.6 us late at the median, after 1 to 3 ms 3.7), and a spin of a tenth
# costs at most a tenth of a core. Only for a robot that times its own
# steps (``RobotHost.times_steps``: sim, gpio); the wake-ups of klipper's
# and the AVR board's drivers are not steps (their boards time those).
# Never early: a poll makes only the steps due.
LONG_WAIT_NS = 1_000_000
LONG_SPIN_SHARE = 10
LONG_SPIN_NS = 1_000_000
STOP_TIMEOUT_S = 2.0  # the longest a stop waits on the other side
_PR_SET_PDEATHSIG = 1

RobotFactory = Callable[[Callable[[], int]], Robot]


def spin_before_ns(now_ns: int, wake_ns: int | None, spin_ns: int) -> int:
    """How long before the robot's wake-up ``wake_ns`` the loop stops
    sleeping and spins: ``spin_ns``, or where sleeping until then would be
    a wait of more than ``LONG_WAIT_NS``, a ``LONG_SPIN_SHARE``-th of the
    time to the wake-up (at most ``LONG_SPIN_NS``; never less than
    ``spin_ns``). With no spin (``spin_us = 0``) never any."""
    if wake_ns is None or spin_ns <= 0:
        return spin_ns
    left = wake_ns - now_ns
    if left - spin_ns <= LONG_WAIT_NS:
        return spin_ns
    return max(spin_ns, min(LONG_SPIN_NS, left // LONG_SPIN_SHARE))


def sleep_ns(now_ns: int, wake_ns: int | None, spin_ns: int, beat_ns: int) -> int:
    """How long the loop sleeps at ``now_ns`` before the robot's wake-up
    ``wake_ns`` (``None``: none), spinning the last ``spin_ns`` (what
    ``spin_before_ns`` gave); the heartbeat is due every ``beat_ns``."""
    if wake_ns is None:
        return beat_ns
    left = wake_ns - now_ns
    if left - spin_ns > beat_ns:
        return beat_ns  # the spin begins after the heartbeat's round, never inside it
    return max(0, left - spin_ns)


def spin_until(t_ns: int, fds: list[int], clock: Callable[[], int]) -> bool:
    """Spin until ``t_ns`` on ``clock``, looking at ``fds`` all along:
    whether it got there (``False``: one of them became ready first)."""
    while clock() < t_ns:
        if select.select(fds, [], [], 0)[0]:
            return False
    return True


class _Terminated(BaseException):
    """SIGTERM reached the child (sent to it, or its parent died)."""


def _on_sigterm(signum: int, frame_: FrameType | None) -> None:
    # Once: a second SIGTERM during the way out must not cut it short.
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise _Terminated


@dataclass(frozen=True, slots=True)
class Job:
    """What the child is given, besides its socket."""

    robot: RobotFactory
    settings: TimingSettings
    log_level: int
    parent_pid: int


def _die_with_parent() -> None:
    """Ask the kernel for SIGTERM when the parent dies (Linux), if it can."""
    prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def child_main(sock: socket.socket, job: Job) -> None:
    # Ctrl-C reaches the whole process group: the server decides the order
    # (motors first), so the child ignores it. SIGTERM stops the motors.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_sigterm)
    # SIGTERM while starting or on the way out: nothing runs any more.
    with contextlib.suppress(_Terminated):
        _child_body(sock, job)
        # Done: a SIGTERM now (the server's exit terminates its children)
        # has nothing left to stop, and must not print a traceback.
        signal.signal(signal.SIGTERM, signal.SIG_IGN)


def _child_body(sock: socket.socket, job: Job) -> None:
    _die_with_parent()
    out = Outbox(sock)
    root = logging.getLogger()
    root.handlers[:] = [_SocketLogHandler(out)]
    root.setLevel(job.log_level)
    clock = time.monotonic_ns
    try:
        if os.getppid() != job.parent_pid:
            return  # the server died while this process was starting
        try:
            robot = job.robot(clock)
            # Opening may take as long as a re-init (a board to connect to):
            # the server waits that long on top of its start-up allowance.
            out.put(("opening", robot.reinit_timeout_ns))
            robot.open()
        except BaseException as error:
            _send_start_error(out, error)
            return
        try:
            mode = setup_scheduling(job.settings)
        except BaseException as error:
            robot.close()
            _send_start_error(out, error)
            return
        Child(sock, out, RobotHost(robot), job, clock).run(mode)
    except _Terminated:
        pass
    finally:
        out.drain(STOP_TIMEOUT_S)
        sock.close()


def _send_start_error(out: Outbox, error: BaseException) -> None:
    import pickle

    try:
        pickle.dumps(error)
    except Exception:  # an exception that does not pickle: say what it was
        error = StepClockStopped(f"{type(error).__name__}: {error}")
    out.put(("failed", error))


class Outbox:
    """The child's writes: never blocking, log records dropped past a backlog."""

    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock
        self._buffer = bytearray()
        self.dropped_logs = 0
        self.broken = False

    @property
    def waiting(self) -> bool:
        return bool(self._buffer)

    def put(self, message: Any) -> None:
        self._buffer += frame(message)
        self.flush()

    def put_log(self, fields: dict[str, Any]) -> None:
        if len(self._buffer) > CHILD_LOG_BACKLOG:
            self.dropped_logs += 1
            return
        self.put(("log", fields))

    def flush(self) -> None:
        if not self._buffer or self.broken:
            return
        try:
            sent = self._sock.send(self._buffer, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self.broken = True
            self._buffer.clear()
            return
        del self._buffer[:sent]

    def drain(self, timeout_s: float) -> None:
        """At exit: write what is left, for at most ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while self._buffer and not self.broken and time.monotonic() < deadline:
            with contextlib.suppress(OSError):
                select.select([], [self._sock], [], 0.05)
            self.flush()


class _SocketLogHandler(logging.Handler):
    """In the child: each record, formatted, to the server (or dropped)."""

    def __init__(self, out: Outbox) -> None:
        super().__init__()
        self.out = out

    def emit(self, record: logging.LogRecord) -> None:
        try:
            exc_text = None
            if record.exc_info:
                exc_text = logging.Formatter().formatException(record.exc_info)
            self.out.put_log(
                {
                    "name": record.name,
                    "levelno": record.levelno,
                    "levelname": record.levelname,
                    "msg": record.getMessage(),
                    "exc_text": exc_text or record.exc_text,
                    "created": record.created,
                    "msecs": record.msecs,
                    "processName": "halfstep-steps",
                }
            )
        except Exception:  # logging must never take the step loop down
            with contextlib.suppress(Exception):
                sys.stderr.write(f"{record.levelname} {record.name}: {record.getMessage()}\n")


class Child:
    """The step loop: one thread, the only owner of the robot and the clock."""

    def __init__(
        self,
        sock: socket.socket,
        out: Outbox,
        host: RobotHost,
        job: Job,
        clock: Callable[[], int],
    ) -> None:
        self._sock = sock
        self.out = out
        self._host = host
        self._clock = clock
        self._parent_pid = job.parent_pid  # no longer the parent: the server died
        self._spin_ns = job.settings.spin_us * 1000
        self._reader = FrameReader()
        self._last_said = 0
        self._reports: list[Report] = []

    def run(self, mode: TimingMode) -> None:
        robot = self._host.robot
        # From "hello" on the server takes commands: a SIGTERM (one right
        # after the start too) stops the motors, says so and closes the robot.
        try:
            self.out.put(("hello", Hello.of(robot, mode, os.getpid())))
            gc.freeze()  # what start-up made is never collected: shorter GC pauses
            self._loop()
        except _Terminated:
            self._halt("SIGTERM received (sent to the step process, or its server died)")
            # The server tells a stop of its own process group from a fault.
            self.out.put(("terminated",))
        finally:
            self._host.robot.close()

    def _loop(self) -> None:
        fd = self._sock.fileno()
        clock = self._clock
        host = self._host
        spin_ns = self._spin_ns
        beat_ns = int(BEAT_S * 1e9)
        fds = [fd, *host.robot.fds()]
        long_spins = host.times_steps  # the others' wake-ups are not steps
        while True:
            now = clock()
            self._reports.extend(host.poll(now))
            self._say(now, beat_ns)
            wake = host.next_wake_ns()
            now = clock()
            spin_here = spin_before_ns(now, wake, spin_ns) if long_spins else spin_ns
            timeout_ns = sleep_ns(now, wake, spin_here, beat_ns)
            writers = [fd] if self.out.waiting else []
            ready = select.select(fds, writers, [], timeout_ns / 1e9)[0]
            if not ready and wake is not None and wake - clock() <= spin_here:
                if timeout_ns > 0:
                    # Slept: the path to the write has gone cold. A poll with
                    # nothing due yet warms it, and the robot's own warming
                    # (StepTimer.warm: the lines written again as they are);
                    # a long spin warms it again as its last spin_us begin.
                    warmed = host.warm(clock())
                    if warmed:
                        # A run ended or the robot faulted: said first, and the
                        # next round spins to what is then the wake-up.
                        self._reports.extend(warmed)
                        continue
                    if spin_here > spin_ns and spin_until(wake - spin_ns, fds, clock):
                        self._reports.extend(host.warm(clock()))
                spin_until(wake, fds, clock)
                ready = select.select(fds, [], [], 0)[0]
            if fd in ready and not self.read():
                return
            if os.getppid() != self._parent_pid:
                self._halt("the server process went away")
                return

    def _say(self, now: int, beat_ns: int) -> None:
        """Send the reports gathered, or a heartbeat when it is time for one."""
        out = self.out
        if self._reports:
            out.put(("reports", self._reports, self._host.progress()))
            self._reports = []
            self._last_said = now
        elif now - self._last_said >= beat_ns:
            if out.dropped_logs:
                dropped, out.dropped_logs = out.dropped_logs, 0
                log.warning("step process: %d log records dropped (server not reading)", dropped)
            out.put(("beat", self._host.progress()))
            self._last_said = now
        else:
            out.flush()

    def read(self) -> bool:
        """Handle every message waiting; ``False`` once the child must exit."""
        try:
            data = self._sock.recv(RECV_BYTES, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            return True
        except OSError:
            data = b""
        if not data:
            self._halt("the server process went away")
            return False
        try:
            messages = self._reader.feed(data)
        except Exception as error:
            self._halt(f"the server sent what cannot be read ({error})")
            return False
        for kind, argument in messages:
            if kind == "plan":
                self._reports.extend(self._host.execute(argument, self._clock()))
            elif kind == "reinit":
                failed, reports = self._host.reinit()
                self._reports.extend(reports)
                self._flush_reports()
                self.out.put(("reinit", failed))
            elif kind == "halt":
                self._flush_reports()  # what the changes before it ended, first
                reports = self._host.halt(argument)
                self.out.put(("halted", reports))
                return False
        return True

    def _flush_reports(self) -> None:
        if self._reports:
            self.out.put(("reports", self._reports))
            self._reports = []

    def _halt(self, why: str) -> None:
        self._reports.extend(self._host.halt(why))
        self._flush_reports()


if sys.platform == "win32":  # pragma: no cover - the project runs on Linux
    raise ImportError("halfstep.realtime.process needs select() on sockets (POSIX)")
