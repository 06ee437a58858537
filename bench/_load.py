"""TCP clients for ``bench.realtime``, run in a process of their own.

The load and the probes must not share the server's process: their CPU would
be counted as the server's and they would compete for its GIL. So
``bench.realtime`` starts this module as a subprocess:

- ``flood HOST PORT --clients N --depth D``: N connections, each keeping D
  ``I!!`` lines in flight and sending the next as soon as a reply comes (as
  fast as they can; with ``--rate R``, at most R lines a second in all).
  Prints ``ready`` once every client has had a reply, then runs until its
  stdin closes and prints ``{"replies": ..., "seconds": ...}``.
- ``rtt HOST PORT --requests N --warmup W``: one connection, one ``I!!`` at a
  time; prints when each was sent and its round trip (send to reply
  received), in ns.
- ``cancels HOST PORT --cycles N --motion LINE --cancel LINE``: one
  connection; each cycle sends the motion, waits a random 5-15 ms and sends
  the cancel, both waiting for their replies. Prints the cycles done.
- ``bare --seconds S --spin-us U``: the floor of any Python step clock: a
  plain loop at SCHED_FIFO (where permitted) over the benchmark's six-motor
  schedule, sleeping on an ``Event`` until U us before each due step, then
  spinning; no dispatcher, no lock, no other thread. Prints the due and
  arrival time of every step and the CPU it used. ``bench.realtime`` also
  runs ``bare_steps`` as a thread inside a server process.
- ``stalls --cpu N``: a watchdog pinned to CPU N, at SCHED_FIFO priority 1
  (below the step thread's, above every normal task) where permitted, waking
  every 2 ms; every gap over 3 ms is a time this CPU ran nothing of ours (on
  this VM: the whole machine stops for 5-120 ms, several times a second).
  Prints ``ready``, runs until stdin closes, prints the gaps as
  ``[start_ns, end_ns]``. Each wake-up costs some 50 us of CPU on this VM, so
  waking more often would disturb what is measured (every 0.5 ms: 10% of a
  CPU; every 2 ms: 3%).

Each prints one JSON line on stdout when done. Blocking sockets with
``TCP_NODELAY`` for the probes (the least client overhead); a raw asyncio
protocol for the flood (50 connections in one thread, cheaply).
"""

from __future__ import annotations

import argparse
import asyncio
import heapq
import json
import os
import random
import socket
import sys
import threading
import time

REQUEST = b"I!!\n"


class _Flooder(asyncio.Protocol):
    def __init__(self, depth: int, first_reply: asyncio.Future[None], interval_s: float) -> None:
        self.depth = depth
        self.replies = 0
        self._first = first_reply
        self._interval = interval_s
        self._next = 0.0
        self._transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self._transport = transport
        transport.write(REQUEST * self.depth)

    def data_received(self, data: bytes) -> None:
        count = data.count(b"\n")
        if count:
            if not self._first.done():
                self._first.set_result(None)
            self.replies += count
            if not self._interval:
                self._send(count)
                return
            loop = asyncio.get_running_loop()
            for _ in range(count):  # paced: one line per interval at most
                self._next = max(self._next + self._interval, loop.time())
                loop.call_at(self._next, self._send, 1)

    def _send(self, count: int) -> None:
        if self._transport is not None and not self._transport.is_closing():
            self._transport.write(REQUEST * count)

    def connection_lost(self, exc: Exception | None) -> None:
        if not self._first.done():
            self._first.set_exception(ConnectionError(f"connection lost: {exc}"))


async def _flood(host: str, port: int, clients: int, depth: int, rate: float) -> dict[str, float]:
    interval = clients / rate if rate > 0 else 0.0
    loop = asyncio.get_running_loop()
    flooders: list[_Flooder] = []
    firsts: list[asyncio.Future[None]] = []
    for _ in range(clients):
        first: asyncio.Future[None] = loop.create_future()
        _, protocol = await loop.create_connection(
            lambda f=first: _Flooder(depth, f, interval), host, port
        )
        flooders.append(protocol)
        firsts.append(first)
    await asyncio.gather(*firsts)
    stop = asyncio.Event()

    def on_stdin() -> None:
        if not os.read(sys.stdin.fileno(), 4096):
            stop.set()

    loop.add_reader(sys.stdin.fileno(), on_stdin)
    start_replies = sum(f.replies for f in flooders)
    start = time.monotonic()
    print("ready", flush=True)
    await stop.wait()
    seconds = time.monotonic() - start
    replies = sum(f.replies for f in flooders) - start_replies
    return {"replies": replies, "seconds": seconds, "clients": clients, "depth": depth}


def _connect(host: str, port: int) -> socket.socket:
    sock = socket.create_connection((host, port))
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def _ask(sock: socket.socket, line: bytes) -> bytes:
    sock.sendall(line)
    reply = b""
    while not reply.endswith(b"\n"):
        chunk = sock.recv(4096)
        if not chunk:
            raise ConnectionError("server closed the connection")
        reply += chunk
    return reply


def _rtt(host: str, port: int, requests: int, warmup: int) -> dict[str, object]:
    sock = _connect(host, port)
    clock = time.monotonic_ns
    starts, samples = [], []
    for i in range(warmup + requests):
        start = clock()
        _ask(sock, REQUEST)
        if i >= warmup:
            starts.append(start)
            samples.append(clock() - start)
    sock.close()
    return {"start_ns": starts, "rtt_ns": samples}


def _cancels(host: str, port: int, cycles: int, motion: bytes, cancel: bytes) -> dict[str, object]:
    sock = _connect(host, port)
    rng = random.Random(7)
    for _ in range(cycles):
        _ask(sock, motion)
        time.sleep(rng.uniform(0.005, 0.015))
        _ask(sock, cancel)
    sock.close()
    return {"cycles": cycles}


INTERVALS_NS = (1_000_000, 1_030_000, 1_070_000, 1_110_000, 1_130_000, 1_170_000)


def bare_steps(seconds: float, spin_us: int, priority: int = 50) -> dict[str, object]:
    """Step the six-motor schedule for ``seconds`` with the least code there is."""
    fifo = True
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError:
        fifo = False
    clock = time.monotonic_ns
    wait = threading.Event().wait
    spin_ns = spin_us * 1000
    cpu0 = time.thread_time_ns()
    start = clock() + 1_000_000
    end = start + round(seconds * 1e9)
    heap = [(start + interval, motor) for motor, interval in enumerate(INTERVALS_NS)]
    heapq.heapify(heap)
    dues: list[int] = []
    arrivals: list[int] = []
    while heap[0][0] <= end:
        wake_at = heap[0][0]
        remaining = wake_at - clock()
        if remaining > spin_ns:
            wait((remaining - spin_ns) / 1e9)
        while clock() < wake_at:
            pass
        now = clock()
        while heap[0][0] <= min(now, end):
            due, motor = heap[0]
            dues.append(due)
            arrivals.append(clock())
            heapq.heapreplace(heap, (due + INTERVALS_NS[motor], motor))
    expected = sum((end - start) // interval for interval in INTERVALS_NS)
    return {
        "due": dues,
        "at": arrivals,
        "expected": expected,
        "fifo": fifo,
        "cpu_ns": time.thread_time_ns() - cpu0,
        "wall_ns": clock() - start,
    }


def _stalls(cpu: int, period_s: float, threshold_ns: int) -> dict[str, object]:
    os.sched_setaffinity(0, {cpu})
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        fifo = True
    except OSError:
        fifo = False
    done = threading.Event()

    def wait_for_eof() -> None:
        sys.stdin.buffer.read()
        done.set()

    threading.Thread(target=wait_for_eof, daemon=True).start()
    print("ready", flush=True)
    gaps = []
    clock = time.monotonic_ns
    sleep = time.sleep
    previous = clock()
    while not done.is_set():
        sleep(period_s)
        now = clock()
        if now - previous > threshold_ns:
            gaps.append((previous, now))
        previous = now
    return {"cpu": cpu, "fifo": fifo, "gaps": gaps}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench._load", description=__doc__)
    parser.add_argument("mode", choices=("flood", "rtt", "cancels", "stalls", "bare"))
    parser.add_argument("host", nargs="?", default="127.0.0.1")
    parser.add_argument("port", type=int, nargs="?", default=0)
    parser.add_argument("--cpu", type=int, default=0)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--spin-us", type=int, default=60)
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--depth", type=int, default=1)
    parser.add_argument("--rate", type=float, default=0.0, help="lines/s in all; 0: no limit")
    parser.add_argument("--requests", type=int, default=3000)
    parser.add_argument("--warmup", type=int, default=200)
    parser.add_argument("--cycles", type=int, default=200)
    parser.add_argument("--motion", default="")
    parser.add_argument("--cancel", default="")
    args = parser.parse_args(argv)
    result: dict[str, object]
    if args.mode == "flood":
        flood = _flood(args.host, args.port, args.clients, args.depth, args.rate)
        result = dict(asyncio.run(flood))
    elif args.mode == "bare":
        print("ready", flush=True)
        result = bare_steps(args.seconds, args.spin_us)
    elif args.mode == "stalls":
        result = _stalls(args.cpu, 0.002, 3_000_000)
    elif args.mode == "rtt":
        result = _rtt(args.host, args.port, args.requests, args.warmup)
    else:
        motion = args.motion.encode("ascii") + b"\n"
        cancel = args.cancel.encode("ascii") + b"\n"
        result = _cancels(args.host, args.port, args.cycles, motion, cancel)
    print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
