"""The step clock in a process of its own: the dispatcher out of the GIL's way.

Why. In a thread the step clock shares the GIL with the asyncio server: under
a flood of client commands its p99 lateness was several times the 250 us
target (docs/performance.md, "Real-time backend"). In its own process nothing
but the step loop competes for its interpreter.

How this works. ``StepProcess`` starts a child with the ``spawn`` context (no
asyncio state, no threads, no open sockets inherited). The child builds the
robot itself from a picklable description (``RobotSpec``: the driver's name
and its gpio settings; tests may pass a module-level factory), opens it and
reports back either its timing mode or the open failure, which ``start()``
raises in the parent. Then the child runs one loop, single-threaded: wait on
the pipe until ``spin_us`` before the next due instant (``select`` on its fd),
spin to that instant while checking the pipe, hand over what is due, apply
each request in order. The child's ``time.monotonic_ns`` is the only clock.

Requests and replies are small pickled tuples on a ``multiprocessing`` pipe;
the parent serialises its callers with a lock, so one request is in flight at
a time. The child's log records come back on a second pipe, read by a parent
thread that blocks in ``recv`` (no GIL held while waiting) and hands them to
the parent's logging.

Failure paths. The parent gone (EOF on the pipe): the child stops every motor,
closes the robot and exits. The child gone: ``submit`` answers an ``ERR``
saying the step clock stopped and logs CRITICAL once. A bug in the child (an
exception that is not a ``RobotError``) stops the motors first, as the step
thread does, and the child keeps serving.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import multiprocessing
import select
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection
from types import FrameType
from typing import Any, TypeVar

from halfstep.config import TimingSettings
from halfstep.errors import HalfstepError
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.lines import Overlong
from halfstep.protocol.replies import Error, Reply
from halfstep.realtime.dispatcher import StepDispatcher
from halfstep.realtime.thread import TimingMode, setup_scheduling
from halfstep.robots.base import Robot
from halfstep.robots.gpio.settings import GpioSettings

log = logging.getLogger(__name__)

DEFAULT_TIMING = TimingSettings()

T = TypeVar("T")

_IDLE_WAIT_S = 1.0  # with nothing planned the child still looks up once a second
_START_TIMEOUT_S = 60.0  # spawning re-imports halfstep: slow on a loaded machine
_STOP_TIMEOUT_S = 5.0
_REPLY_SPIN_NS = 100_000  # how long the parent spins for a reply before it blocks
# A child that has not answered in this long is hung (no request takes more
# than milliseconds): it is killed, so the server never blocks for ever.
_REPLY_TIMEOUT_S = 10.0

SHUTTING_DOWN = Error("the backend is shutting down; nothing was done")
CLOCK_STOPPED = Error("the step clock stopped; every motor is stopped; restart the server")


class StepClockStopped(HalfstepError):
    """The step process is gone; nothing moves any more."""


@dataclass(frozen=True, slots=True)
class RobotSpec:
    """What the child needs to build the robot: the driver's name and settings."""

    name: str
    gpio: GpioSettings | None = None

    def __call__(self, clock_ns: Callable[[], int]) -> Robot:
        from halfstep.robots.registry import make_robot

        return make_robot(self.name, clock_ns, gpio=self.gpio)


# Anything picklable that builds a robot (not opened) given the clock.
RobotFactory = Callable[[Callable[[], int]], Robot]


class StepProcess:
    """Runs a ``StepDispatcher`` in real time in a child process; thread-safe."""

    def __init__(
        self,
        arm: ArmSpec,
        robot: RobotFactory,
        settings: TimingSettings = DEFAULT_TIMING,
    ) -> None:
        self._arm = arm
        self._robot = robot
        self._settings = settings
        self._lock = threading.Lock()
        self._conn: Connection | None = None
        self._process: multiprocessing.process.BaseProcess | None = None
        self._logs: threading.Thread | None = None
        self._mode = TimingMode.NORMAL
        self._stopping = False
        self._dead = False

    @property
    def mode(self) -> TimingMode:
        return self._mode

    @property
    def pid(self) -> int | None:
        """The child's process id, once started."""
        return self._process.pid if self._process is not None else None

    def describe(self) -> str:
        """The timing mode in a few words, for the start-up line."""
        mode = self._mode.value
        if self._mode is TimingMode.FIFO:
            mode += f" priority {self._settings.priority}"
        return f"step process with {mode}, spin {self._settings.spin_us} us"

    def start(self) -> None:
        """Start the child; return once its robot is open and its timing mode known.

        Raises what the child could not get past: the robot's ``RobotError``
        (it would not open), a ``TimingError`` (SCHED_FIFO required, refused).
        """
        context = multiprocessing.get_context("spawn")
        conn, child_conn = context.Pipe(duplex=True)
        log_reader, log_writer = context.Pipe(duplex=False)
        level = logging.getLogger("halfstep").getEffectiveLevel()
        process = context.Process(
            target=_child_main,
            args=(child_conn, log_writer, _Job(self._arm, self._robot, self._settings, level)),
            name="halfstep-steps",
            daemon=True,
        )
        process.start()
        child_conn.close()
        log_writer.close()
        self._logs = threading.Thread(
            target=_relay_logs, args=(log_reader,), name="halfstep-step-logs", daemon=True
        )
        self._logs.start()
        self._process = process
        self._conn = conn
        try:
            if not conn.poll(_START_TIMEOUT_S):
                raise StepClockStopped(f"the step process did not start in {_START_TIMEOUT_S} s")
            ok, value = conn.recv()
        except (EOFError, OSError):
            self._abandon()
            raise StepClockStopped("the step process died while starting") from None
        except StepClockStopped:
            self._abandon()
            raise
        if not ok:
            self._abandon()
            assert isinstance(value, BaseException)
            raise value
        self._mode = TimingMode(value)

    def submit(self, line: bytes | str | Overlong) -> Reply:
        """Apply one client line now; return its reply. Any thread may call."""
        with self._lock:
            if self._stopping:
                return SHUTTING_DOWN
            if self._dead:
                return CLOCK_STOPPED
            try:
                reply: Reply = self._ask(("submit", line))
            except StepClockStopped:
                return CLOCK_STOPPED
            return reply

    def submit_many(self, lines: Sequence[bytes | str | Overlong]) -> list[Reply]:
        """Apply several lines in order, in one round trip; one reply each."""
        with self._lock:
            if self._stopping:
                return [SHUTTING_DOWN] * len(lines)
            if self._dead:
                return [CLOCK_STOPPED] * len(lines)
            try:
                replies: list[Reply] = self._ask(("many", list(lines)))
            except StepClockStopped:
                return [CLOCK_STOPPED] * len(lines)
            return replies

    def call(self, function: Callable[[StepDispatcher, int], T]) -> T:
        """Run ``function(dispatcher, now_ns)`` in the child, between steps.

        ``function`` and its result cross the pipe: a module-level function
        (or a ``functools.partial`` of one) and picklable values. Raises
        ``StepClockStopped`` once the child is gone, and whatever the function
        raised.
        """
        with self._lock:
            if self._dead or self._stopping:
                raise StepClockStopped("the step clock is not running")
            result: T = self._ask(("call", function))
            return result

    def stop(self, why: str = "shutting down") -> None:
        """Stop every motor, then the child, and join it. Safe to call twice."""
        with self._lock:
            first = not self._stopping
            self._stopping = True
            conn = self._conn
            if first and conn is not None and not self._dead:
                try:
                    conn.send(("stop", why))
                    if conn.poll(_STOP_TIMEOUT_S):
                        conn.recv()
                except (EOFError, OSError):
                    pass
        process = self._process
        if process is not None and process.pid is not None:
            process.join(_STOP_TIMEOUT_S)
            if process.is_alive():
                log.error("the step process did not stop in %s s; killing it", _STOP_TIMEOUT_S)
                process.kill()
                process.join(_STOP_TIMEOUT_S)
        if self._logs is not None:
            self._logs.join(_STOP_TIMEOUT_S)
        if conn is not None:
            conn.close()
            self._conn = None

    # -- internals ----------------------------------------------------------

    def _ask(self, request: tuple[str, Any]) -> Any:
        """One round trip, under the lock. Raises what the child raised."""
        conn = self._conn
        assert conn is not None, "start() first"
        try:
            conn.send(request)
            # Spin briefly for the reply before blocking: it mostly comes in
            # well under this, and a blocked parent costs a second wake-up
            # per round trip (measured here: 78 -> 47 us p50 idle).
            fd = conn.fileno()
            give_up = time.monotonic_ns() + _REPLY_SPIN_NS
            while not select.select([fd], [], [], 0)[0] and time.monotonic_ns() < give_up:
                pass
            if not conn.poll(_REPLY_TIMEOUT_S):
                self._hung()
            ok, value = conn.recv()
        except (EOFError, OSError):
            self._died()
            raise StepClockStopped("the step clock stopped") from None
        if not ok:
            raise value
        return value

    def _died(self) -> None:
        if not self._dead:
            self._dead = True
            process = self._process
            code = process.exitcode if process is not None else None
            log.critical(
                "the step process died (exit code %s): every motor is stopped; "
                "commands are refused until the server is restarted",
                code,
            )

    def _hung(self) -> None:
        """The child did not answer: kill it, so nothing waits on it again."""
        log.critical("the step process did not answer in %s s; killing it", _REPLY_TIMEOUT_S)
        process = self._process
        if process is not None and process.is_alive():
            process.kill()
            process.join(_STOP_TIMEOUT_S)
        self._died()
        raise StepClockStopped(f"the step clock did not answer in {_REPLY_TIMEOUT_S} s")

    def _abandon(self) -> None:
        """A child that did not start: make sure it is gone."""
        self._dead = True
        process = self._process
        if process is not None:
            process.join(_STOP_TIMEOUT_S)
            if process.is_alive():
                process.kill()
                process.join(_STOP_TIMEOUT_S)
        if self._logs is not None:
            self._logs.join(_STOP_TIMEOUT_S)
        if self._conn is not None:
            self._conn.close()
            self._conn = None


# -- the parent's log relay ------------------------------------------------


def _relay_logs(reader: Connection) -> None:
    """Hand the child's log records to this process's logging, until EOF."""
    try:
        while True:
            try:
                fields = reader.recv()
            except (EOFError, OSError):
                return
            record = logging.makeLogRecord(fields)
            logging.getLogger(record.name).handle(record)
    finally:
        reader.close()


class _PipeHandler(logging.Handler):
    """In the child: each record, formatted, down the log pipe."""

    def __init__(self, conn: Connection) -> None:
        super().__init__()
        self._conn = conn

    def emit(self, record: logging.LogRecord) -> None:
        try:
            exc_text = None
            if record.exc_info:
                exc_text = logging.Formatter().formatException(record.exc_info)
            self._conn.send(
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
        except OSError:
            # The server is gone (the child is halting for that): no pipe to
            # log to, so the record goes to stderr plainly, not as a
            # "--- Logging error ---" traceback.
            with contextlib.suppress(Exception):
                sys.stderr.write(f"{record.levelname} {record.name}: {record.getMessage()}\n")
        except Exception:  # logging must never take the step loop down
            self.handleError(record)


# -- the child ---------------------------------------------------------------


class _Terminated(BaseException):
    """SIGTERM reached the child itself: stop the motors and leave."""


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise _Terminated


@dataclass(frozen=True, slots=True)
class _Job:
    """What the child is given, besides its two pipes."""

    arm: ArmSpec
    robot: RobotFactory
    settings: TimingSettings
    log_level: int


def _child_main(conn: Connection, log_conn: Connection, job: _Job) -> None:
    # Ctrl-C reaches the whole process group: the parent decides the order
    # (motors first), so the child ignores it. SIGTERM sent to the child
    # itself (a whole-group kill) still stops the motors on the way out.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_sigterm)
    root = logging.getLogger()
    root.handlers[:] = [_PipeHandler(log_conn)]
    root.setLevel(job.log_level)
    clock = time.monotonic_ns
    try:
        robot = job.robot(clock)
        robot.open()
    except BaseException as error:
        _send_start_error(conn, error)
        return
    try:
        try:
            mode = setup_scheduling(job.settings)
        except BaseException as error:
            _send_start_error(conn, error)
            return
        child = _Child(conn, job.arm, robot, job.settings, clock)
        conn.send((True, mode.value))
        gc.freeze()  # what start-up made is never collected: shorter GC pauses
        child.run()
    except _Terminated:
        log.warning("step process: SIGTERM received; stopping every motor")
    finally:
        try:
            robot.stop()
        finally:
            robot.close()
            conn.close()
            log_conn.close()


def _send_start_error(conn: Connection, error: BaseException) -> None:
    try:
        conn.send((False, error))
    except Exception:  # an exception that does not pickle: say what it was
        conn.send((False, StepClockStopped(f"{type(error).__name__}: {error}")))


class _Child:
    """The step loop: one thread, the only owner of the dispatcher and the clock."""

    def __init__(
        self,
        conn: Connection,
        arm: ArmSpec,
        robot: Robot,
        settings: TimingSettings,
        clock: Callable[[], int],
    ) -> None:
        self._conn = conn
        self._clock = clock
        self._spin_ns = settings.spin_us * 1000
        self.dispatcher = StepDispatcher(arm, robot, clock())

    def run(self) -> None:
        conn = self._conn
        fd = conn.fileno()
        clock = self._clock
        spin_ns = self._spin_ns
        dispatcher = self.dispatcher
        while True:
            now = clock()
            try:
                dispatcher.poll(now)
            except Exception as error:
                self.dispatcher.internal_error(now, error)
            wake_at = dispatcher.next_wake_ns()
            if wake_at is None:
                ready = bool(select.select([fd], [], [], _IDLE_WAIT_S)[0])
            else:
                ready = False
                remaining = wake_at - clock()
                if remaining > spin_ns:
                    ready = bool(select.select([fd], [], [], (remaining - spin_ns) / 1e9)[0])
                if not ready:
                    while clock() < wake_at:
                        if select.select([fd], [], [], 0)[0]:
                            ready = True
                            break
            if ready and not self._serve():
                return

    def _serve(self) -> bool:
        """Apply every request waiting, in order; ``False`` once told to stop."""
        conn = self._conn
        while True:
            reply: tuple[bool, Any]
            try:
                request = conn.recv()
            except (EOFError, OSError):
                self._halt("the server process went away")
                return False
            except Exception as error:
                # Read whole but it does not unpickle here (a function this
                # process cannot load): the caller gets the error, the loop
                # serves on.
                reply = (False, _picklable(error))
            else:
                kind, argument = request
                if kind == "stop":
                    self._halt(argument)
                    conn.send((True, None))
                    return False
                reply = self._apply(kind, argument)
            try:
                try:
                    conn.send(reply)
                except (EOFError, OSError):
                    raise
                except Exception as error:
                    # A result that does not pickle (nothing was sent): the
                    # caller gets the error, the loop serves on.
                    conn.send((False, _picklable(error)))
            except (EOFError, OSError):
                self._halt("the server process went away")
                return False
            if not conn.poll(0):
                return True

    def _apply(self, kind: str, argument: Any) -> tuple[bool, Any]:
        if kind == "submit":
            return True, self._command(argument)
        if kind == "many":
            return True, [self._command(line) for line in argument]
        if kind == "call":
            now = self._clock()
            try:
                self.dispatcher.poll(now)
                result = argument(self.dispatcher, now)
            except Exception as error:
                return False, _picklable(error)
            return True, result
        return False, ValueError(f"unknown request {kind!r}")

    def _command(self, line: bytes | str | Overlong) -> Reply:
        now = self._clock()
        try:
            return self.dispatcher.command(line, now)
        except Exception as error:
            self.dispatcher.internal_error(now, error)
            return Error(f"internal error ({type(error).__name__}); every motor was stopped")

    def _halt(self, why: str) -> None:
        try:
            self.dispatcher.halt(self._clock(), why)
        except Exception:
            log.critical("could not halt the engine cleanly", exc_info=True)


def _picklable(error: Exception) -> Exception:
    import pickle

    try:
        pickle.dumps(error)
    except Exception:
        return RuntimeError(f"{type(error).__name__}: {error}")
    return error


if sys.platform == "win32":  # pragma: no cover - the project runs on Linux
    raise ImportError("halfstep.realtime.process needs select() on pipes (POSIX)")
