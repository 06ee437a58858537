"""The TCP serve path in this process: the CPU a pipelined ``I!!`` costs.

``bench.realtime.fairness`` measures ``serve`` as shipped, but on a shared
machine its figures follow where the kernel runs it (docs/performance.md,
issue 20). This measures the code alone: the TCP server's own connections
(``_Connection``), the one ``Scheduler`` and a ``StepClock`` with six
motors jogging, in one event loop, with no sockets. Each connection's
transport is a fake that, for every reply written, sends one more ``I!!``
(at the next loop pass, while reading is on), like ``bench._load flood``:
50 clients keeping 64 lines in flight. The step clock's executor drops the
plan changes (the step process's work is not this process's).

- *replay*: lines answered a second and CPU time (``process_time``) a line,
  turns timed as shipped (0.1 ms of wall time);
- *per line, 16-line turns*: one connection's 16 lines through the server
  (``data_received``, a round of the scheduler, its write) beside the same
  16 lines straight into ``StepClock.enter`` and one ``flush``: the
  difference is what the server adds to the engine's part.

    .venv/bin/python -m bench.serve_path
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Sequence
from typing import Any

from bench import heading, machine, measure
from halfstep.config import ServerSettings
from halfstep.engine.plan import PlanChange
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.realtime import StepClock
from halfstep.realtime.executor import Hello, Listener
from halfstep.realtime.scheduling import TimingMode
from halfstep.robots import SimRobot, StepTimer
from halfstep.server import TcpServer, tcp
from halfstep.server.admission import Admission, Ticket
from halfstep.server.scheduler import Scheduler

CLIENTS = 50
DEPTH = 64
SECONDS = 2.0
ROUNDS = 3
LEAD_NS = 5_000_000  # serve's lead for the simulated robot
LINE = b"I!!\n"
MOTION = "C!W!" + "|".join(
    f"{motor},R,U,0,{period}"
    for motor, period in enumerate(("1", "1.03", "1.07", "1.11", "1.13", "1.17"))
)


class DroppingExecutor:
    """An executor whose robot is elsewhere: plan changes are dropped."""

    def __init__(self) -> None:
        robot = StepTimer(SimRobot(time.monotonic_ns))
        robot.open()
        self.hello = Hello.of(robot, TimingMode.NORMAL, pid=0)
        self.dead: str | None = None

    def describe(self) -> str:
        return "dropping executor"

    def attach(self, listener: Listener) -> None:
        pass

    def send(self, changes: Sequence[PlanChange]) -> None:
        pass

    def reinit(self) -> asyncio.Future[str | None]:
        raise NotImplementedError

    def halt(self, why: str) -> None:
        pass

    async def close(self, why: str = "") -> None:
        pass


class Client(asyncio.Transport):
    """A connection's transport: each reply written brings one more line."""

    def __init__(self, port: int, replies: list[int], echo: bool = True) -> None:
        super().__init__()
        self._loop = asyncio.get_running_loop()
        self._port = port
        self._replies = replies
        self._echo = echo
        self._reading = True
        self._held = b""
        self._closing = False
        self.protocol: Any = None

    def get_extra_info(self, name: str, default: Any = None) -> Any:
        return ("127.0.0.1", self._port) if name == "peername" else default

    def send(self, data: bytes) -> None:
        """What the client sends, read now or once reading resumes."""
        if self._reading:
            self.protocol.data_received(data)
        else:
            self._held += data

    def write(self, data: Any) -> None:
        count = bytes(data).count(b"\n")
        self._replies[0] += count
        if self._echo:
            self._loop.call_soon(self.send, LINE * count)

    def is_reading(self) -> bool:
        return self._reading

    def pause_reading(self) -> None:
        self._reading = False

    def resume_reading(self) -> None:
        self._reading = True
        if self._held:
            held, self._held = self._held, b""
            self._loop.call_soon(self.send, held)

    def get_write_buffer_size(self) -> int:
        return 0

    def is_closing(self) -> bool:
        return self._closing

    def abort(self) -> None:
        self._closing = True

    def close(self) -> None:
        self._closing = True

    def can_write_eof(self) -> bool:
        return True


def _server(scheduler: Scheduler | None = None) -> tuple[StepClock, TcpServer, Admission]:
    clock = StepClock(DEFAULT_ARM, DroppingExecutor(), lead_ns=LEAD_NS)
    clock.start()
    clock.enter(MOTION)
    clock.flush()
    server = TcpServer(clock, ServerSettings(port=0, max_clients=CLIENTS + 10), scheduler=scheduler)
    return clock, server, Admission(tcp.TCP_LIMITS, lambda address: True, "TCP")


def _connect(server: TcpServer, admission: Admission, client: Client) -> None:
    # The server's own connection class: what its listener makes for each accept.
    connection = tcp._Connection(server, Ticket(admission, "127.0.0.1", "127.0.0.1", True))
    client.protocol = connection
    connection.connection_made(client)


async def _replay(seconds: float) -> tuple[float, float]:
    """Lines answered a second, and CPU seconds a line."""
    _clock, server, admission = _server()
    replies = [0]
    for k in range(CLIENTS):
        client = Client(10_000 + k, replies)
        _connect(server, admission, client)
        asyncio.get_running_loop().call_soon(client.send, LINE * DEPTH)
    await asyncio.sleep(0.3)
    lines, cpu, wall = replies[0], time.process_time(), time.perf_counter()
    await asyncio.sleep(seconds)
    lines = replies[0] - lines
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    return lines / wall, cpu / lines


async def _per_line() -> tuple[Callable[[], None], Callable[[], None]]:
    calls: list[Callable[[], None]] = []
    scheduler = Scheduler(call_soon=calls.append, round_ns=10**12)
    saved, tcp._TURN_NS = tcp._TURN_NS, 10**12
    try:
        clock, server, admission = _server(scheduler)
        client = Client(10_000, [0], echo=False)
        _connect(server, admission, client)
    finally:
        tcp._TURN_NS = saved
    lines = LINE * 16

    def served() -> None:
        client.send(lines)
        calls.clear()
        scheduler.run()

    def engine() -> None:
        for _ in range(16):
            clock.enter(b"I!!")
        clock.flush()

    return served, engine


def main() -> None:
    heading("The TCP serve path in process: a pipelined I!!")
    print(f"  {machine()}")
    for _ in range(ROUNDS):
        rate, cpu = asyncio.run(_replay(SECONDS))
        print(
            f"  replay, {CLIENTS} clients x {DEPTH} lines: {rate:10,.0f} lines/s, "
            f"CPU {cpu * 1e6:.2f} us/line"
        )

    async def split() -> None:
        served, engine = await _per_line()
        batches = 500  # of 16 lines each

        def repeated(batch: Callable[[], None]) -> Callable[[], None]:
            def run() -> None:
                for _ in range(batches):
                    batch()

            return run

        best = {"served": float("inf"), "engine": float("inf")}
        for _ in range(7):  # interleaved, so the machine's load hits both alike
            for key, batch in (("served", served), ("engine", engine)):
                timing = measure(repeated(batch), 16 * batches, repeat=1)
                best[key] = min(best[key], timing.best)
        print(f"  per line, 16-line turns, through the server:  best {best['served'] / 1e3:.2f} us")
        print(f"  the same lines into StepClock.enter, flush:   best {best['engine'] / 1e3:.2f} us")
        share = (best["served"] - best["engine"]) / 1e3
        print(f"  the server's share:                                {share:.2f} us")

    asyncio.run(split())


if __name__ == "__main__":
    main()
