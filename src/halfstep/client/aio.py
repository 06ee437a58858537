"""The asyncio client: the blocking client's API over asyncio streams (docs/client.md).

How this works. One task reads the connection and hands each reply to the
oldest waiting future: replies come in the order lines were written
(docs/protocol.md, section 1), so a FIFO of futures pairs them, however many
``send`` calls run at once. A send puts its futures in the FIFO and writes its
lines with no ``await`` in between, so the FIFO and the wire always agree. A
send that is cancelled leaves its futures in place, cancelled; their replies
are read and dropped, so the pairing holds.

A watchdog bounds the wait: while replies are owed, one must arrive within
``timeout`` seconds of the last. When it does not, or the connection breaks,
or a line is not a reply, the connection is ended and every owed future fails
with the same ``ClientError``; the next send opens a new connection.
"""

from __future__ import annotations

import asyncio
import contextlib
import ssl
from collections import deque
from collections.abc import Awaitable, Iterable
from types import TracebackType

from halfstep.client import builders, wire
from halfstep.client.base import ClientBase
from halfstep.client.wire import (
    CHUNK_BYTES,
    STOP_ALL,
    ClientError,
    ClientTimeout,
    ConnectError,
    ConnectionLost,
    Sendable,
)
from halfstep.protocol.model import Command
from halfstep.protocol.replies import Reply
from halfstep.tls import is_name_mismatch, peer_names_async

__all__ = ["AsyncClient"]


class _Connection:
    """One open connection: its streams, reader task and the futures it owes."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader = reader
        self.writer = writer
        self.decoder = wire.ReplyDecoder()
        self.owed: deque[asyncio.Future[Reply]] = deque()
        self.failure: ClientError | None = None
        self.watchdog: asyncio.TimerHandle | None = None
        self.task: asyncio.Task[None] | None = None


class AsyncClient(ClientBase[Awaitable[Reply]]):
    """``async with AsyncClient() as c: await c.send("I!!")``.

    The same arguments and methods as ``halfstep.client.Client``, awaited.
    Several tasks may send at once; each gets its own replies.
    """

    def _init_connection(self) -> None:
        self._connection: _Connection | None = None
        self._connecting = asyncio.Lock()

    # -- connection ---------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self._connection is not None and self._connection.failure is None

    async def connect(self) -> None:
        """Open the connection if it is not open; ``ConnectError`` if it cannot be."""
        await self._connected()

    async def close(self) -> None:
        """Close the connection; sends still waiting fail with ``ClientError``."""
        connection = self._connection
        self._connection = None
        if connection is not None:
            self._fail(connection, ClientError(f"the connection to {self.address} was closed"))
            await self._dispose(connection)

    async def __aenter__(self) -> AsyncClient:
        await self.connect()
        return self

    async def __aexit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        await self.close()

    # -- sending ------------------------------------------------------------

    async def send(self, command: Sendable, *, check: bool | None = None) -> Reply:
        """Send one command (a ``Command``, an instruction, or a raw line); return its reply."""
        return (await self.send_many((command,), check=check))[0]

    async def send_many(
        self, commands: Iterable[Sendable], *, check: bool | None = None
    ) -> list[Reply]:
        """Send every command pipelined; return their replies in order.

        Every command is encoded (and a bad one refused) before any is sent.
        """
        lines = [wire.encode_line(command, self.arm) for command in commands]
        if not lines:
            return []
        connection = await self._connected()
        loop = asyncio.get_running_loop()
        futures = [loop.create_future() for _ in lines]
        # No await from here to the write: the FIFO and the wire stay in step.
        if not connection.owed:
            self._arm_watchdog(connection)
        connection.owed.extend(futures)
        connection.writer.write(b"".join(lines))
        try:
            await connection.writer.drain()
        except OSError as error:
            reason = error.strerror or str(error)
            self._fail(connection, ConnectionLost(f"connection to {self.address} lost: {reason}"))
        try:
            replies = list(await asyncio.gather(*futures))
        except ClientError as error:
            done = []
            for future in futures:
                if not future.done() or future.cancelled() or future.exception() is not None:
                    break
                done.append(future.result())
            raise type(error)(str(error), done) from None
        if self._checks(check):
            wire.raise_for_errors(lines, replies)
        return replies

    async def counters(self) -> tuple[int, ...]:
        """The six half-step counters (``I!!``); ``CommandError`` if refused."""
        return wire.counters_of(await self.send(builders.info(), check=False))

    async def emergency_stop(self) -> Reply:
        """Send stop-all, ``C!W!A,N,H,0,1``, behind what was sent and ahead of the rest."""
        return await self.send(STOP_ALL, check=False)

    def _submit_line(self, line: str) -> Awaitable[Reply]:
        return self.send(line)

    def _submit(self, command: Command) -> Awaitable[Reply]:
        return self.send(command)

    # -- inside -------------------------------------------------------------

    async def _connected(self) -> _Connection:
        connection = self._connection
        if connection is not None and connection.failure is None:
            return connection
        async with self._connecting:
            connection = self._connection
            if connection is not None and connection.failure is None:
                return connection
            if connection is not None:
                self._connection = None
                await self._dispose(connection)
            try:
                reader, writer = await asyncio.wait_for(
                    asyncio.open_connection(self.host, self.port, ssl=self.ssl), self.timeout
                )
            except TimeoutError:
                raise ConnectError(f"cannot connect to {self.address}: timed out") from None
            except ssl.SSLCertVerificationError as error:
                names = None
                if is_name_mismatch(error):
                    names = await peer_names_async(self.host, self.port)  # to say why
                raise self._untrusted(error, names) from None
            except OSError as error:
                raise wire.connect_error(self.address, error) from None
            if self._auth is not None:
                await self._authenticate(reader, writer)
            connection = _Connection(reader, writer)
            connection.task = asyncio.create_task(self._read(connection))
            self._connection = connection
            return connection

    async def _authenticate(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        """Send the ``AUTH`` line and wait for its answer; close and raise if refused."""
        assert self._auth is not None
        error: ClientError | None = None
        try:
            writer.write(self._auth)
            line = await asyncio.wait_for(reader.readline(), self.timeout)
            if not line.endswith(b"\n"):
                raise ConnectionLost(
                    f"connection to {self.address} lost: the server closed it before answering AUTH"
                )
            (reply,) = wire.ReplyDecoder().feed(line)
            refused = self._auth_refused(reply)
            if refused is not None:
                error = ConnectError(str(refused))
        except TimeoutError:
            error = ClientTimeout(f"no answer to AUTH from {self.address}")
        except ClientError as failure:
            error = failure
        except (OSError, ValueError) as failure:
            error = ConnectionLost(f"connection to {self.address} lost: {failure}")
        if error is not None:
            writer.close()
            with contextlib.suppress(Exception):  # closed, as far as it goes
                await asyncio.wait_for(writer.wait_closed(), self.timeout)
            raise error

    async def _read(self, connection: _Connection) -> None:
        try:
            while connection.failure is None:
                data = await connection.reader.read(CHUNK_BYTES)
                if not data:
                    raise ConnectionLost(f"connection to {self.address} lost: the server closed it")
                for reply in connection.decoder.feed(data):
                    self._deliver(connection, reply)
        except ClientError as error:
            self._fail(connection, error)
        except OSError as error:
            reason = error.strerror or str(error)
            self._fail(connection, ConnectionLost(f"connection to {self.address} lost: {reason}"))

    def _deliver(self, connection: _Connection, reply: Reply) -> None:
        if not connection.owed:
            raise ClientError(
                f"{self.address} sent more replies than commands: is it a halfstep server?"
            )
        future = connection.owed.popleft()
        if not future.done():  # a cancelled send's reply is read and dropped
            future.set_result(reply)
        if connection.watchdog is not None:
            connection.watchdog.cancel()
            connection.watchdog = None
        if connection.owed:
            self._arm_watchdog(connection)

    def _arm_watchdog(self, connection: _Connection) -> None:
        if self.timeout is None:
            return
        timeout = self.timeout
        error = ClientTimeout(
            f"no reply from {self.address} within {timeout:g} s; the connection is closed"
        )
        connection.watchdog = asyncio.get_running_loop().call_later(
            timeout, self._fail, connection, error
        )

    def _fail(self, connection: _Connection, error: ClientError) -> None:
        """End ``connection``: every owed future fails with ``error``."""
        if connection.failure is not None:
            return
        connection.failure = error
        if connection.watchdog is not None:
            connection.watchdog.cancel()
            connection.watchdog = None
        connection.writer.close()
        while connection.owed:
            future = connection.owed.popleft()
            if not future.done():
                future.set_exception(error)
                # Its send awaits it and sees the error; if that send is gone,
                # say nothing (no "exception was never retrieved" at exit).
                future.exception()

    async def _dispose(self, connection: _Connection) -> None:
        task = connection.task
        if task is not None and not task.done():
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        connection.writer.close()
        with contextlib.suppress(OSError):
            await connection.writer.wait_closed()
