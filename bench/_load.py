"""Clients for ``bench.realtime``, run in a process of their own.

The load must not share the server's process (its CPU would be counted as
the server's and compete for its GIL), nor the probe's (it would delay the
probe's own reads). So ``bench.realtime`` starts this module as a subprocess:

- ``flood HOST PORT --clients N --depth D``: N connections, each keeping D
  ``I!!`` lines in flight and sending the next as soon as a reply comes (as
  fast as they can; with ``--rate R``, at most R lines a second in all).
  Prints ``ready`` once every client has had a reply, then runs until its
  stdin closes and prints ``{"replies": ..., "seconds": ...}``.
- ``websockets HOST HTTP_PORT --clients N --depth D``: N WebSockets on
  ``/ws?status=0``, each sending D ``I!!`` at once and, once their D replies
  came, the next D; ``ready`` once each had a reply, and the result, as for
  ``flood``.
- ``bulk HOST PORT --bytes B``: one connection writes B bytes of ``I!!``
  lines without reading a reply, and closes; prints when it closed.

Each prints one JSON line on stdout when done. A raw asyncio protocol for the
TCP flood (50 connections in one thread, cheaply); aiohttp's client for the
WebSockets. The probes (one ``I!!`` at a time) run in ``bench.realtime``
itself, on a blocking socket, while it has nothing else to do.
"""

from __future__ import annotations

import argparse
import asyncio
import functools
import json
import os
import socket
import sys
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
            functools.partial(_Flooder, depth, first, interval), host, port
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


async def _websockets(host: str, port: int, clients: int, depth: int) -> dict[str, float]:
    import aiohttp  # the web panel's library: a dependency of halfstep

    replies = 0
    started = 0
    ready = asyncio.Event()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()

    async def one(session: aiohttp.ClientSession) -> None:
        nonlocal replies, started
        async with session.ws_connect(f"http://{host}:{port}/ws?status=0") as ws:
            first = True
            while not stop.is_set():
                for _ in range(depth):
                    await ws.send_str("I!!")
                for _ in range(depth):
                    message = await ws.receive()
                    if message.type != aiohttp.WSMsgType.TEXT:
                        raise ConnectionError(f"WebSocket closed: {message.type!r}")
                    replies += 1
                    if first:  # ready: every socket has had a reply
                        first = False
                        started += 1
                        if started == clients:
                            ready.set()

    def on_stdin() -> None:
        if not os.read(sys.stdin.fileno(), 4096):
            stop.set()

    connector = aiohttp.TCPConnector(limit=0)
    async with aiohttp.ClientSession(connector=connector) as session:
        tasks = [asyncio.create_task(one(session)) for _ in range(clients)]
        waiting = asyncio.create_task(ready.wait())
        await asyncio.wait([waiting, *tasks], return_when=asyncio.FIRST_COMPLETED)
        for task in tasks:
            if task.done() and task.exception() is not None:
                raise task.exception()  # type: ignore[misc]
        loop.add_reader(sys.stdin.fileno(), on_stdin)
        start_replies = replies
        start = time.monotonic()
        print("ready", flush=True)
        await stop.wait()
        seconds = time.monotonic() - start
        counted = replies - start_replies
        await asyncio.wait(tasks, timeout=1)
        for task in tasks:
            task.cancel()
    return {"replies": counted, "seconds": seconds, "clients": clients, "depth": depth}


def _bulk(host: str, port: int, size: int) -> dict[str, object]:
    sock = socket.create_connection((host, port))
    data = REQUEST * (size // len(REQUEST))
    error = ""
    try:
        sock.sendall(data)
    except OSError as failure:  # the server may drop a client that never reads
        error = str(failure)
    sock.close()
    return {"closed_ns": time.monotonic_ns(), "bytes": len(data), "error": error}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench._load", description=__doc__)
    parser.add_argument("mode", choices=("flood", "websockets", "bulk"))
    parser.add_argument("host", nargs="?", default="127.0.0.1")
    parser.add_argument("port", type=int, nargs="?", default=0)
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--depth", type=int, default=1)
    parser.add_argument("--rate", type=float, default=0.0, help="lines/s in all; 0: no limit")
    parser.add_argument("--bytes", type=int, default=4 * 1024 * 1024)
    args = parser.parse_args(argv)
    result: dict[str, object]
    if args.mode == "flood":
        flood = _flood(args.host, args.port, args.clients, args.depth, args.rate)
        result = dict(asyncio.run(flood))
    elif args.mode == "websockets":
        result = dict(asyncio.run(_websockets(args.host, args.port, args.clients, args.depth)))
    else:
        result = _bulk(args.host, args.port, args.bytes)
    print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
