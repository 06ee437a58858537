"""The avr driver on the firmware in simavr, in lockstep with a test's virtual clock.

``Board`` runs the harness (firmware/avr/sim/harness.c) on an ELF built for
1,000,000 baud (a batch of runs reaches the board within the contract's
millisecond), its UART on a pty the driver opens as its serial port. The
test's virtual time ``V`` is the simulated cycle ``C0 + V * 16 / 1000``:
before each call the board runs up to the caller's time (and ``AHEAD``), taking the bytes
the driver wrote first. ``halt`` and ``reinit`` wait for the board's
answers: while they do, the board runs only as the driver's clock does, one
time domain: each time the driver reads its clock the board runs ``SLICE``
cycles on and the clock says so (the test's clock does not move meanwhile,
so the board is then that far ahead of it: the time the wait took, as on a
real board). ``open`` runs with the board free-running in a thread and the
driver's clock on the simulated one (below 0 during ``open``, which ends
with the board at V = 0).
"""

from __future__ import annotations

import fcntl
import subprocess
import termios
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from struct import unpack

from halfstep.config.avr import AvrSettings, AvrSwitch
from halfstep.engine.plan import PlanChange, RunDone
from halfstep.protocol.model import Motor
from halfstep.robots.avr.driver import AvrRobot
from robots.contract import VirtualClock

from .sim import COILS, MS, Built, SimMcu

CYCLES_PER_MS = 16_000
C0 = 400 * CYCLES_PER_MS  # virtual time 0: well after open's handshake
# Each call sees the board this far past its time: a step due at the call's
# time has been written to the coils by then (the step interrupt's latency).
# The bytes a call writes enter the UART that much later too.
AHEAD = 800  # cycles (50 us)
SLICE = 400  # cycles a free-running step takes (25 us): the clock samples round trip


class Board:
    def __init__(
        self,
        built: Built,
        directory: Path,
        clock: object,
        origin: int,
        baud: int = 1_000_000,
        *,
        switches: tuple[AvrSwitch | None, ...] = (),
        harness_args: tuple[str, ...] = (),
    ) -> None:
        self.directory = directory
        self.clock = clock
        self.origin = origin  # cycle minus tick of a step, for this ELF
        self.pty = directory / "avr.pty"
        self.log = directory / "coils.log"
        self._errors = (directory / "harness.err").open("w")
        self.process = subprocess.Popen(
            [
                str(built.harness),
                "--control",
                "--pty",
                str(self.pty),
                "--log",
                str(self.log),
                *harness_args,
                str(built.elf),
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._errors,
            text=True,
        )
        assert self.process.stdout is not None
        while not self.process.stdout.readline().startswith("ready"):
            pass
        self.cycle = 0
        self.free = False
        self.waiting = False
        self._lock = threading.Lock()
        self.robot = AvrRobot(
            AvrSettings(str(self.pty), baud=baud, connect_timeout_ns=20 * 10**9, switches=switches),
            self.host_ns,
        )

    def host_ns(self) -> int:
        if self.waiting:
            self.run_to(self.cycle + SLICE)  # time passes as the driver reads it
        if self.free or self.waiting:
            return self.board_ns()
        return self.clock.now  # type: ignore[attr-defined,no-any-return]

    def board_ns(self) -> int:
        """Where the board is, in the test's time (past its clock after a wait)."""
        return (self.cycle - C0) * 1000 // 16

    def run_to(self, cycle: int) -> None:
        with self._lock:
            if cycle <= self.cycle:
                return
            assert self.process.stdin is not None and self.process.stdout is not None
            self.process.stdin.write(f"run {cycle} {self.robot.bytes_written}\n")
            self.process.stdin.flush()
            answer = self.process.stdout.readline().split()
            assert answer and answer[0] == "at", f"the harness: {answer}"
            self.cycle, sent = int(answer[1]), int(answer[2])
            fds = self.robot.fds()
            if self.free:
                # Free-running (the driver waits for an answer): no further
                # before the driver has read what came, so the board is not
                # far past the answer when the call returns.
                deadline = time.monotonic() + 0.05
                while fds and self.robot.bytes_read < sent and time.monotonic() < deadline:
                    time.sleep(0.0001)
            while not self.free and fds and self.robot.bytes_read + _waiting(fds[0]) < sent:
                time.sleep(0)  # the pty hands the bytes over a moment later

    def at(self, now_ns: int) -> None:
        self.run_to(C0 + now_ns * 16 // 1000 + AHEAD)

    def stepping(self, call: object) -> object:
        """``call()`` with the board running as far as the driver's clock reads go."""
        self.waiting = True
        try:
            return call()  # type: ignore[operator]
        finally:
            self.waiting = False

    def serving(self, call: object) -> object:
        """``call()`` with the board free-running meanwhile."""
        stop = threading.Event()

        def serve() -> None:
            while not stop.is_set():
                self.run_to(self.cycle + SLICE)

        self.free = True
        thread = threading.Thread(target=serve, daemon=True)
        thread.start()
        try:
            return call()  # type: ignore[operator]
        finally:
            stop.set()
            thread.join()
            self.free = False

    def steps(self) -> list[tuple[Motor, int, int]]:
        """Every step the coils made: (motor, direction, host ns of the tick it was made for)."""
        sim = SimMcu.__new__(SimMcu)  # only its log readers
        sim.log = self.log
        made = []
        for motor in range(len(COILS)):
            for cycle, direction in sim.steps(motor):
                made.append((Motor(motor), direction, self.robot.ns_at(cycle - self.origin)))
        return sorted(made, key=lambda s: (s[2], s[0]))

    def close(self) -> None:
        self.robot.close()
        assert self.process.stdin is not None
        try:
            self.process.stdin.write("quit\n")
            self.process.stdin.flush()
        except BrokenPipeError:
            pass  # it has already ended
        try:
            self.process.wait(5)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        for stream in (self.process.stdin, self.process.stdout):
            if stream is not None:
                stream.close()
        self._errors.close()


def _waiting(fd: int) -> int:
    return int(unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0])


class SteppedRobot:
    """The AvrRobot with its board run up to each call's time."""

    def __init__(self, board: Board) -> None:
        self.board = board
        self.robot = board.robot

    @property
    def name(self) -> str:
        return self.robot.name

    @property
    def lead_ns(self) -> int:
        return self.robot.lead_ns

    @property
    def max_step_rate(self) -> int:
        return self.robot.max_step_rate

    @property
    def reinit_timeout_ns(self) -> int:
        return self.robot.reinit_timeout_ns

    def fds(self) -> Sequence[int]:
        return self.robot.fds()

    def open(self) -> None:
        self.board.serving(self.robot.open)
        self.board.run_to(C0)

    def execute(self, changes: Sequence[PlanChange], now_ns: int) -> list[RunDone]:
        self.board.at(now_ns)
        return self.robot.execute(changes, now_ns)

    def poll(self, now_ns: int) -> list[RunDone]:
        self.board.at(now_ns)
        return self.robot.poll(now_ns)

    def next_wake_ns(self) -> int | None:
        return self.robot.next_wake_ns()

    def halt(self) -> list[RunDone]:
        return self.board.stepping(self.robot.halt)  # type: ignore[return-value]

    def reinit(self) -> None:
        self.board.stepping(self.robot.reinit)

    def close(self) -> None:
        self.robot.close()


def lone_step_origin(built: Built, directory: Path) -> int:
    """The ELF's cycle-minus-tick of a lone step: ``Board``'s ``origin``."""
    sim = SimMcu(built, directory)
    try:
        tick = sim.clock() + 5 * MS
        sim.send("queue_run", motor=0, clock=tick, interval=3200, count=1, add=0, flags=1)
        sim.run_to(sim.cycle + 20 * MS)
        ((cycle, _),) = sim.steps(0)
    finally:
        sim.close()
    return cycle - tick


@contextmanager
def stepped_robot(
    built: Built,
    directory: Path,
    clock: VirtualClock,
    origin: int,
    baud: int = 1_000_000,
    *,
    switches: tuple[AvrSwitch | None, ...] = (),
    harness_args: tuple[str, ...] = (),
) -> Iterator[SteppedRobot]:
    """A ``Board`` and its ``SteppedRobot``, open; the board closed after."""
    rig = Board(built, directory, clock, origin, baud, switches=switches, harness_args=harness_args)
    try:
        stepped = SteppedRobot(rig)
        stepped.open()
        yield stepped
    finally:
        rig.close()


def drive(robot: SteppedRobot, clock: VirtualClock, end_ns: int) -> list[RunDone]:
    """Poll ``robot`` at each of its wakes up to ``end_ns``, the clock following."""
    done: list[RunDone] = []
    while True:
        wake = robot.next_wake_ns()
        if wake is None or wake > end_ns:
            break
        clock.now = max(wake, clock.now)
        done += robot.poll(clock.now)
    clock.now = max(end_ns, clock.now)
    return done + robot.poll(clock.now)
