"""A live server for each test: StepClock + TcpServer on 127.0.0.1, port 0.

The server's asyncio loop runs in a background thread (``asyncio.run``, so the
loop is closed cleanly); tests talk to it with plain blocking sockets. Every
socket a test opens through ``ServerRig.connect`` is closed at teardown.
"""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace
from ssl import SSLContext
from typing import Any

import pytest

from halfstep.config import ServerSettings
from halfstep.engine.plan import PlanChange
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.realtime import LocalExecutor, StepClock
from halfstep.robots import SimRobot, StepTimer
from halfstep.server import TcpServer
from halfstep.server.auth import Authenticator, TokenStore
from rigs.line_client import Client

TIMEOUT_S = 15.0  # per socket operation: generous, the VM is noisy


class RecordingExecutor(LocalExecutor):
    """The robot in this process, keeping every batch of plan changes it is sent."""

    def __init__(self, robot: StepTimer, clock_ns: Callable[[], int]) -> None:
        super().__init__(robot, clock_ns)
        self.sent: list[list[PlanChange]] = []

    def send(self, changes: Sequence[PlanChange]) -> None:
        self.sent.append(list(changes))
        super().send(changes)


class ServerRig:
    """A step clock (the robot in this process) and a TCP server, together."""

    def __init__(
        self,
        settings: ServerSettings,
        auth: Authenticator | None = None,
        ssl: SSLContext | None = None,
    ) -> None:
        self.robot = SimRobot(time.monotonic_ns)
        # The robot in this process: these tests are about the server, not timing.
        self.executor = RecordingExecutor(StepTimer(self.robot), time.monotonic_ns)
        self.step_clock = StepClock(DEFAULT_ARM, self.executor)
        self.server = TcpServer(self.step_clock, settings, auth, ssl)
        self.clients: list[Client] = []
        self._ready = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="test-server-loop")
        self.address: tuple[str, int] = ("", 0)
        self.webs: list[Any] = []

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as error:  # reported by start() or stop()
            self._error = error
            self._ready.set()

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        self.step_clock.start()
        await self.server.start()
        self._ready.set()
        try:
            await self._stop.wait()
        finally:
            for web in self.webs:
                await web.close()
            await self.server.close()
            await self.step_clock.close("test over")

    def start(self) -> None:
        self.executor.open()
        self._thread.start()
        assert self._ready.wait(TIMEOUT_S), "server did not start"
        if self._error is not None:
            raise self._error
        self.address = self.server.address

    def stop(self) -> None:
        """Close the clients, then the server; safe to call twice."""
        for client in self.clients:
            client.close()
        if not self._thread.is_alive():
            return
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(TIMEOUT_S)
        assert not self._thread.is_alive(), "server loop did not stop"
        if self._error is not None:
            raise self._error

    def connect(self, *, rcvbuf: int | None = None, source: str | None = None) -> Client:
        """A connected client, closed at teardown (``rcvbuf`` is set before connecting).

        ``source``: the local address to connect from (any 127.x.x.x on Linux).
        """
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        client = Client(sock)
        self.clients.append(client)
        if source is not None:
            sock.bind((source, 0))
        if rcvbuf is not None:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        sock.settimeout(TIMEOUT_S)
        sock.connect(self.address)
        return client

    def start_web(self, ssl: SSLContext | None = None) -> Any:
        """The web panel in this server's loop, on its host, port 0; closed with it.

        ``/ws`` takes its turns in the TCP server's scheduler, as in ``serve``."""
        from halfstep.config import HttpSettings
        from halfstep.server.security import Security
        from halfstep.web import WebServer, make_app

        auth = self.server.auth or Authenticator(TokenStore())
        app = make_app(
            self.step_clock,
            DEFAULT_ARM,
            HttpSettings(port=0),
            self.server.settings,
            security=Security(auth, ssl),
            scheduler=self.server.scheduler,
        )
        web = WebServer(app)
        assert self._loop is not None
        asyncio.run_coroutine_threadsafe(web.start(), self._loop).result(TIMEOUT_S)
        self.webs.append(web)
        return web

    def call(self, function: Callable[[], Any]) -> Any:
        """``function()`` run in the server's loop; its result."""
        assert self._loop is not None

        async def run() -> Any:
            return function()

        return asyncio.run_coroutine_threadsafe(run(), self._loop).result(TIMEOUT_S)

    def wait_clients(self, count: int) -> None:
        wait_for(lambda: self.server.client_count == count, f"{count} clients")


def wait_for(predicate: Callable[[], bool], what: str, timeout_s: float = TIMEOUT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"waited {timeout_s} s for {what}")
        time.sleep(0.005)


ServeFn = Callable[..., ServerRig]


@pytest.fixture
def serve() -> Iterator[ServeFn]:
    """``serve(**server_settings)`` starts a server; all are stopped at teardown."""
    rigs: list[ServerRig] = []

    def serve(
        *, auth: Authenticator | None = None, ssl: SSLContext | None = None, **settings: Any
    ) -> ServerRig:
        rig = ServerRig(replace(ServerSettings(host="127.0.0.1", port=0), **settings), auth, ssl)
        rigs.append(rig)
        rig.start()
        return rig

    yield serve
    for rig in rigs:
        rig.stop()


@pytest.fixture
def server(serve: ServeFn) -> ServerRig:
    return serve()
