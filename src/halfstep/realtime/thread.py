"""The step clock: a thread that runs the dispatcher against the OS clock.

How this works (see ../shared/design/realtime-notes.md for the measurements
behind each choice). One thread owns the dispatcher's time line. It sleeps on
an ``Event`` until ``spin_ns`` before the next due instant, then spins on
``time.monotonic_ns`` to hit it, and hands over what is due. A command from
another thread takes the same lock, reads the clock and applies; if that
moved the next due instant before the one the thread waits for, it sets the
event so the thread re-plans at once. A command that does not (``I!!``, a
later append) leaves the thread asleep: each needless wake-up costs GIL and
lock hand-offs: under a flood of ``I!!`` they halved the replies served and
cost the step thread about a quarter more CPU (docs/performance.md,
"Real-time backend"). asyncio timers are never used: their epoll resolution
is a millisecond.

The thread asks for SCHED_FIFO where permitted (root, or CAP_SYS_NICE) and
falls back to normal scheduling otherwise; ``mode`` says which runs. The GIL
switch interval is made small, because a busy Python thread (a burst of client
commands) would otherwise delay a due step by up to 5 ms.
"""

from __future__ import annotations

import enum
import logging
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import TypeVar

from halfstep.config import TimingSettings
from halfstep.errors import HalfstepError
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.lines import Overlong
from halfstep.protocol.replies import Error, Reply
from halfstep.realtime.dispatcher import StepDispatcher
from halfstep.robots.base import Robot

log = logging.getLogger(__name__)

DEFAULT_TIMING = TimingSettings()

T = TypeVar("T")

# With nothing planned the thread still looks up once a second; it costs
# nothing measurable and bounds any missed wake-up.
_IDLE_WAIT_S = 1.0


class TimingMode(enum.Enum):
    FIFO = "SCHED_FIFO"
    NORMAL = "normal scheduling"


class TimingError(HalfstepError):
    """The timing mode asked for cannot be had here."""


class StepThread:
    """Runs a ``StepDispatcher`` in real time; thread-safe ``submit``."""

    def __init__(
        self,
        arm: ArmSpec,
        robot: Robot,
        settings: TimingSettings = DEFAULT_TIMING,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self._clock_ns = clock_ns
        self._settings = settings
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._planned: int | None = None  # the instant the thread waits for, under the lock
        self._started = threading.Event()
        self._stopping = False
        self._thread: threading.Thread | None = None
        self._mode = TimingMode.NORMAL
        self._start_error: BaseException | None = None
        self.dispatcher = StepDispatcher(arm, robot, clock_ns())

    @property
    def mode(self) -> TimingMode:
        return self._mode

    def describe(self) -> str:
        """The timing mode in a few words, for the start-up line."""
        s = self._settings
        mode = self._mode.value
        if self._mode is TimingMode.FIFO:
            mode += f" priority {s.priority}"
        return (
            f"step thread with {mode}, spin {s.spin_us} us, "
            f"GIL switch interval {s.switch_interval_us} us"
        )

    def start(self) -> None:
        """Start the thread; return once it runs and knows its timing mode."""
        sys.setswitchinterval(self._settings.switch_interval_us / 1e6)
        self._thread = threading.Thread(target=self._main, name="halfstep-steps", daemon=True)
        self._thread.start()
        self._started.wait()
        if self._start_error is not None:
            raise self._start_error

    def submit(self, line: bytes | str | Overlong) -> Reply:
        """Apply one client line now; return its reply. Any thread may call.

        Once ``stop`` has begun nothing moves any more, so a line that comes
        in between (the server is still closing) gets an ``ERR`` saying so
        rather than an ``OK`` for motion that will never happen.
        """
        with self._lock:
            if self._stopping:
                return Error("the backend is shutting down; nothing was done")
            now = self._clock_ns()
            try:
                reply = self.dispatcher.command(line, now)
            except Exception as error:
                self.dispatcher.internal_error(now, error)
                reply = Error(f"internal error ({type(error).__name__}); every motor was stopped")
            wake_at = self.dispatcher.next_wake_ns()
            planned = self._planned
            rouse = wake_at is not None and (planned is None or wake_at < planned)
        if rouse:
            self._wake.set()
        return reply

    def submit_many(self, lines: Sequence[bytes | str | Overlong]) -> list[Reply]:
        """``submit`` each line in order (the step process does it in one round trip)."""
        return [self.submit(line) for line in lines]

    def call(self, function: Callable[[StepDispatcher, int], T]) -> T:
        """Run ``function(dispatcher, now_ns)`` under the lock, e.g. to inspect."""
        with self._lock:
            now = self._clock_ns()
            self.dispatcher.poll(now)
            return function(self.dispatcher, now)

    def stop(self, why: str = "shutting down") -> None:
        """Stop every motor, then the thread. Safe to call twice."""
        with self._lock:
            if not self._stopping:
                self._stopping = True
                self.dispatcher.halt(self._clock_ns(), why)
        self._wake.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)

    # -- the thread ---------------------------------------------------------

    def _main(self) -> None:
        try:
            self._mode = self._setup_scheduling()
        except BaseException as error:
            self._start_error = error
            self._started.set()
            return
        self._started.set()
        spin_ns = self._settings.spin_us * 1000
        clock = self._clock_ns
        while True:
            with self._lock:
                if self._stopping:
                    return
                self._wake.clear()
                now = clock()
                try:
                    self.dispatcher.poll(now)
                except Exception as error:
                    self.dispatcher.internal_error(now, error)
                wake_at = self.dispatcher.next_wake_ns()
                self._planned = wake_at
            if wake_at is None:
                self._wake.wait(_IDLE_WAIT_S)
                continue
            remaining = wake_at - clock()
            if remaining > spin_ns and self._wake.wait((remaining - spin_ns) / 1e9):
                continue
            while clock() < wake_at and not self._wake.is_set():
                pass

    def _setup_scheduling(self) -> TimingMode:
        return setup_scheduling(self._settings)


def setup_scheduling(settings: TimingSettings) -> TimingMode:
    """Ask for SCHED_FIFO for the calling thread as ``settings`` says; the mode had.

    Shared by the step thread and the step process (which calls it in its
    only thread). Raises ``TimingError`` when ``fifo`` is required and refused.
    """
    wanted = settings.realtime
    if wanted == "off":
        return TimingMode.NORMAL
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(settings.priority))
    except (OSError, AttributeError) as error:
        if wanted == "fifo":
            raise TimingError(f"SCHED_FIFO was required but is not permitted: {error}") from None
        log.info("SCHED_FIFO not permitted (%s); using normal scheduling", error)
        return TimingMode.NORMAL
    return TimingMode.FIFO
