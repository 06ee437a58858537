"""The step process: the robot driver in a process of its own, out of the GIL.

Why. A driver that toggles lines per step needs a loop that nothing else
competes with for its interpreter; in the server's process it would share the
GIL with the event loop, and under a flood of clients its p99 lateness was
several times the target (docs/performance.md).

How this works. ``StepProcess.start()`` spawns a child (the ``spawn``
context: no asyncio state, threads or sockets inherited) with one end of a
socket pair. The child builds the robot from a picklable description
(``RobotRecipe``), opens it and answers ``hello`` with its timing mode, lead
and step-rate limit, or the open failure, which ``start()`` raises. From then
on nothing waits for an answer in the normal path: the server sends batches
of plan changes; the child sends back reports (runs over, faults), its log
records, and a heartbeat every ``BEAT_S``.

The child's loop, single-threaded: ``select`` on its socket until
``spin_us`` before the robot's next wake-up (after a wait longer than 1 ms,
a tenth of it before, at most 1 ms: ``child.spin_before_ns``), spin to it
while checking the socket, poll the robot (a bounded amount of work), read
every message waiting, write what it can. It never blocks on a write: what the server has
not read waits in a buffer; log records past ``CHILD_LOG_BACKLOG`` bytes are
dropped and counted.

Failure paths, none of which blocks the event loop:
- the server gone (EOF, a parent that is no longer its parent, or the
  parent-death signal): the child stops every motor and exits at once;
- the child gone (EOF): the server's ``on_dead`` is told, with the child's
  last progress (the steps each run had made, sent with every heartbeat and
  report), so the counters count no further than that; every later line
  gets ``CLOCK_STOPPED``;
- the child silent for ``SILENT_S``: the server's ``on_silent`` is told (the
  plan stops every motor, so the counters count no further than the child's
  last progress); silent for ``HANG_S`` (stopped, or stuck in a driver): it
  is killed with SIGKILL and treated as gone; while a re-init is under way
  the robot's ``reinit_timeout_ns`` is added to both (a board reconnecting is
  silent);
- SIGTERM sent to the child itself: it stops every motor and exits.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import multiprocessing
import os
import signal
import socket
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from halfstep.config import TimingSettings
from halfstep.engine.plan import PlanChange
from halfstep.realtime.child import (
    BEAT_S,
    RECV_BYTES,
    STOP_TIMEOUT_S,
    Job,
    RobotFactory,
    child_main,
)
from halfstep.realtime.executor import Hello, Listener, StepClockStopped
from halfstep.realtime.scheduling import TimingMode
from halfstep.realtime.wire import FrameReader, WireError, frame
from halfstep.robots.base import Robot

log = logging.getLogger(__name__)

DEFAULT_TIMING = TimingSettings()

# Silent for this long and the child is hung (SIGSTOP, a driver stuck in a
# system call): it is killed. Far above a machine stall (up to 120 ms seen
# here), well below the 1 s a client waits at most for its ERR.
HANG_S = 0.6
# Silent for this long (three heartbeats missed) and the child is taken for
# not stepping: the plan stops, so the counters stop too (decisions.md 9).
SILENT_S = 0.3
_START_TIMEOUT_S = 60.0  # spawning re-imports halfstep: slow on a loaded machine
# A child that stopped on SIGTERM (it said so): a SIGTERM reaches the whole
# process group as a rule (``systemctl stop``, ``timeout``, ``kill -- -PGID``),
# so the server's own, which shuts it down, follows within this; only a
# child stopped alone (the server goes on without it) is then worth a CRITICAL.
TERM_GRACE_S = 0.5
# Bytes the server may have queued for a child that does not read before it
# counts as hung: thousands of turns of plan changes.
_OUTBOX_LIMIT = 8 * 1024 * 1024


@dataclass(frozen=True, slots=True)
class RobotRecipe:
    """A picklable recipe for the robot the child builds: the driver's name and settings."""

    name: str
    settings: object | None = None  # the driver's own, opaque here

    def __call__(self, clock_ns: Callable[[], int]) -> Robot:
        from halfstep.robots.registry import make_robot

        return make_robot(self.name, clock_ns, self.settings)


# Anything picklable that builds a robot (not opened) given the clock.


class StepProcess:
    """The server's side of the step process. Use from the event loop's thread."""

    def __init__(
        self,
        robot: RobotFactory,
        settings: TimingSettings = DEFAULT_TIMING,
    ) -> None:
        self._robot = robot
        self._settings = settings
        self._process: multiprocessing.process.BaseProcess | None = None
        self._sock: socket.socket | None = None
        self._reader = FrameReader()
        self._outbox = bytearray()
        self._hello: Hello | None = None
        self._listener: Listener | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._watchdog: asyncio.TimerHandle | None = None
        self._last_heard = 0.0
        self._reinits: deque[asyncio.Future[str | None]] = deque()
        self._halted: asyncio.Future[None] | None = None  # the child's "halted", or EOF
        self._closing = False
        self._terminated = False  # the child said it stopped on SIGTERM
        self._broken: str | None = None  # why a write to the child failed
        self._reading = False  # _readable is under way (a write may fail inside it)
        self._silent_told = False  # on_silent said, since the child was last heard
        self.dead: str | None = None  # why, once the child is gone
        # What the child said last of its runs not over: run id -> steps made.
        self.progress: dict[int, int] | None = None

    # -- facts ------------------------------------------------------------------

    @property
    def hello(self) -> Hello:
        assert self._hello is not None, "start() first"
        return self._hello

    @property
    def pid(self) -> int | None:
        return self._process.pid if self._process is not None else None

    def describe(self) -> str:
        """The timing mode in a few words, for the start-up line."""
        hello = self.hello
        mode = hello.mode.value
        if hello.mode is TimingMode.FIFO:
            mode += f" priority {self._settings.priority}"
        return f"step process with {mode}, spin {self._settings.spin_us} us"

    # -- life -------------------------------------------------------------------

    def start(self) -> Hello:
        """Spawn the child; return once its robot is open (before the loop runs).

        Raises what the child could not get past: the robot's ``RobotError``
        (it would not open), a ``TimingError`` (SCHED_FIFO required, refused).
        """
        context = multiprocessing.get_context("spawn")
        ours, theirs = socket.socketpair()
        level = logging.getLogger("halfstep").getEffectiveLevel()
        process = context.Process(
            target=child_main,
            args=(theirs, Job(self._robot, self._settings, level, os.getpid())),
            name="halfstep-steps",
            daemon=True,
        )
        process.start()
        theirs.close()
        self._process = process
        self._sock = ours
        try:
            hello = self._wait_hello(ours)
        except BaseException:
            self._abandon()
            raise
        self._hello = hello
        return hello

    def attach(self, listener: Listener) -> None:
        """Start listening from the running event loop."""
        sock = self._sock
        assert sock is not None, "start() first"
        self._listener = listener
        self._loop = asyncio.get_running_loop()
        sock.setblocking(False)
        self._loop.add_reader(sock.fileno(), self._readable)
        self._last_heard = time.monotonic()
        self._halted = self._loop.create_future()
        self._watchdog = self._loop.call_later(BEAT_S, self._watch)
        if self._outbox:
            self._loop.add_writer(sock.fileno(), self._writable)

    def send(self, changes: Sequence[PlanChange]) -> None:
        """Hand plan changes to the child. Never blocks."""
        self._put(("plan", list(changes)))

    @property
    def hang_limit_s(self) -> float:
        """How long the child may be silent now before it is taken for hung."""
        if self._reinits and self._hello is not None:
            return HANG_S + self._hello.reinit_timeout_ns / 1e9
        return HANG_S

    def reinit(self) -> asyncio.Future[str | None]:
        """``R!!`` in the robot: the future's result is why it failed, or ``None``."""
        assert self._loop is not None, "attach() first"
        future: asyncio.Future[str | None] = self._loop.create_future()
        if self.dead is not None:
            future.set_result(f"the step clock stopped ({self.dead})")
            return future
        self._reinits.append(future)
        self._put(("reinit", None))
        return future

    async def close(self, why: str = "shutting down") -> None:
        """Stop every motor, then the child; wait for it (never for long)."""
        self.halt(why)
        if self._halted is not None and not self._halted.done():
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(asyncio.shield(self._halted), STOP_TIMEOUT_S)
        await self._reap()
        self._detach()

    def halt(self, why: str) -> None:
        """Tell the child to stop every motor and exit, at once. Safe to call twice."""
        if self._closing:
            return
        self._closing = True
        if self.dead is None and self._sock is not None:
            self._put(("halt", why))
            if self._outbox and self._loop is None:  # not attached: write it out now
                with contextlib.suppress(OSError):
                    self._sock.setblocking(True)
                    self._sock.settimeout(STOP_TIMEOUT_S)
                    self._sock.sendall(self._outbox)
                self._outbox.clear()
                if self._process is not None:  # and let it finish (no event loop to wait in)
                    self._process.join(STOP_TIMEOUT_S)

    # -- the server's side of the socket -------------------------------------------

    def _put(self, message: Any) -> None:
        if self.dead is not None or self._sock is None or self._broken is not None:
            return
        self._outbox += frame(message)
        if len(self._outbox) > _OUTBOX_LIMIT:
            self._hung(f"it read nothing of {len(self._outbox):,} bytes")
            return
        self._flush()

    def _flush(self) -> None:
        sock = self._sock
        if sock is None or not self._outbox:
            return
        try:
            sent = sock.send(self._outbox)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as error:
            # Nothing more goes out; its last words first (a child that
            # stopped on SIGTERM says so), then it is gone. A write made
            # while _readable handles a message leaves them to it, which
            # finds it gone before it returns: what it holds came first (a
            # read from here would take what came after, "terminated" too).
            self._broken = f"its socket failed: {error}"
            self._outbox.clear()
            if self._loop is not None:  # attached: the socket does not block
                self._readable()  # (or the read under way) ends in _gone
            else:
                self._gone(self._broken)
            return
        del self._outbox[:sent]
        if self._outbox and self._loop is not None:
            self._loop.add_writer(sock.fileno(), self._writable)

    def _writable(self) -> None:
        self._flush()
        if not self._outbox and self._loop is not None and self._sock is not None:
            self._loop.remove_writer(self._sock.fileno())

    def _readable(self) -> None:
        sock = self._sock
        if sock is None or self._reading:
            return
        self._reading = True
        try:
            self._read(sock)
        finally:
            self._reading = False
            if self._broken is not None:  # a write failed meanwhile
                self._gone(self._broken)  # (nothing if the read found it gone)

    def _read(self, sock: socket.socket) -> None:
        while True:
            try:
                data = sock.recv(RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as error:
                self._gone(f"its socket failed: {error}")
                return
            if not data:
                self._gone("it closed its end")
                return
            self._last_heard = time.monotonic()
            self._silent_told = False
            try:
                messages = self._reader.feed(data)
            except (WireError, Exception) as error:
                self._hung(f"it sent what cannot be read ({error})")
                return
            for message in messages:
                self._receive(message)
            if self._sock is None:
                return

    def _receive(self, message: tuple[Any, ...]) -> None:
        kind = message[0]
        listener = self._listener
        if kind == "reports":
            if len(message) > 2:
                self.progress = message[2]
            if listener is not None:
                listener.on_reports(message[1])
        elif kind == "log":
            record = logging.makeLogRecord(message[1])
            logging.getLogger(record.name).handle(record)
        elif kind == "reinit":
            if self._reinits:
                self._reinits.popleft().set_result(message[1])
        elif kind == "halted":
            if listener is not None and message[1]:
                listener.on_reports(message[1])
            if self._halted is not None and not self._halted.done():
                self._halted.set_result(None)
        elif kind == "terminated":
            self._terminated = True
        elif kind == "beat" and len(message) > 1:
            self.progress = message[1]  # and the time it came, noted above

    def _watch(self) -> None:
        limit = self.hang_limit_s
        silent_limit = limit - (HANG_S - SILENT_S)
        silent = time.monotonic() - self._last_heard
        if silent > silent_limit:
            self._readable()  # what came meanwhile counts, if anything did
            silent = time.monotonic() - self._last_heard
        if self.dead is not None:
            return
        if silent > limit:
            self._hung(f"it said nothing for {silent:.1f} s")
            return
        if silent > silent_limit and not self._silent_told and not self._closing:
            self._silent_told = True
            if self._listener is not None:
                self._listener.on_silent(f"it said nothing for {silent:.1f} s", self.progress)
            if self.dead is not None:
                return
        assert self._loop is not None
        self._watchdog = self._loop.call_later(BEAT_S, self._watch)

    def _hung(self, why: str) -> None:
        """Kill the child (never waits): nothing may wait on it again."""
        process = self._process
        if process is not None and process.pid is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(process.pid, signal.SIGKILL)
        self._gone(f"it did not answer: {why}; killed")

    def _gone(self, why: str) -> None:
        if self.dead is not None:
            return
        if self._terminated:
            why = "it received SIGTERM"
        self.dead = why
        if self._terminated and not self._closing and self._loop is not None:
            # Said once the server's own SIGTERM had its chance to come first.
            self._loop.call_later(TERM_GRACE_S, self._say_gone, why)
        else:
            self._say_gone(why)
        self._detach()
        for future in self._reinits:
            if not future.done():
                future.set_result(f"the step clock stopped ({why})")
        self._reinits.clear()
        if self._halted is not None and not self._halted.done():
            self._halted.set_result(None)
        if self._listener is not None:
            self._listener.on_dead(why, self.progress)

    def _say_gone(self, why: str) -> None:
        if self._closing:  # shutting down too: the way out, not a fault
            log.debug("the step process is gone (%s)", why)
            return
        log.critical(
            "the step process stopped (%s): every motor is stopped; "
            "commands are refused until the server is restarted",
            why,
        )

    def _detach(self) -> None:
        if self._watchdog is not None:
            self._watchdog.cancel()
            self._watchdog = None
        sock = self._sock
        if sock is not None:
            if self._loop is not None:
                self._loop.remove_reader(sock.fileno())
                self._loop.remove_writer(sock.fileno())
            sock.close()
            self._sock = None
        self._outbox.clear()

    async def _reap(self) -> None:
        process = self._process
        if process is None or process.pid is None:
            return
        deadline = time.monotonic() + STOP_TIMEOUT_S
        while process.is_alive() and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        if process.is_alive():
            log.error("the step process did not stop in %s s; killing it", STOP_TIMEOUT_S)
            process.kill()
            while process.is_alive() and time.monotonic() < deadline + STOP_TIMEOUT_S:
                await asyncio.sleep(0.01)

    def _wait_hello(self, sock: socket.socket) -> Hello:
        deadline = time.monotonic() + _START_TIMEOUT_S
        reader = FrameReader()
        try:
            while True:
                sock.settimeout(max(0.001, deadline - time.monotonic()))
                data = sock.recv(RECV_BYTES)
                if not data:
                    raise StepClockStopped("the step process died while starting")
                for message in reader.feed(data):
                    if message[0] == "log":
                        record = logging.makeLogRecord(message[1])
                        logging.getLogger(record.name).handle(record)
                    elif message[0] == "opening":
                        deadline += message[1] / 1e9  # the robot's own connect time
                    elif message[0] == "hello":
                        hello: Hello = message[1]
                        return hello
                    elif message[0] == "failed":
                        raise message[1]
        except TimeoutError:
            raise StepClockStopped(
                f"the step process did not start in {_START_TIMEOUT_S} s (plus the robot's "
                "connect time)"
            ) from None
        except OSError as error:
            raise StepClockStopped(f"the step process died while starting: {error}") from None

    def _abandon(self) -> None:
        """A child that did not start: make sure it is gone."""
        self.dead = "it did not start"
        process = self._process
        if process is not None:
            process.join(STOP_TIMEOUT_S)
            if process.is_alive():
                process.kill()
                process.join(STOP_TIMEOUT_S)
        if self._sock is not None:
            self._sock.close()
            self._sock = None
