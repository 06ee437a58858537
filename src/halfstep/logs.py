"""Logging that never blocks the server, and never floods (docs/server.md, "Logs").

How this works. ``setup_logging`` puts a ``DroppingQueueHandler`` on the
root logger: a record is put on a bounded queue and the caller goes on at
once; a thread of its own writes the queue to stderr. If stderr blocks (a
pipe nobody reads, a slow terminal) only that thread waits; once the queue
is full, records are dropped and counted, and the count is logged as soon as
the writer catches up (its queue empty), whether or not more records follow,
or, in a flood that never lets the queue empty, once the records that waited
when the drops were seen are written. The event loop and the step clock
never wait on a write.

``Summary`` rate-limits what is expected in bulk, such as rejected lines:
the first is logged in full, the rest of an interval are counted and said in
one line ("N more lines rejected from HOST in the last S s"), per host, so a
client that reconnects for each line is summed up too.
"""

from __future__ import annotations

import enum
import logging
import logging.handlers
import os
import queue
import re
import sys
import threading
import time
from collections.abc import Callable
from typing import TextIO

from halfstep.protocol.lines import Overlong

# Records waiting for stderr at most: a few MB; past it they are dropped.
QUEUE_RECORDS = 10_000
# One summary line per peer and kind of event per this many seconds.
SUMMARY_S = 10.0

_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


class LogLevel(enum.StrEnum):
    """``serve --log-level``: how much is logged."""

    DEBUG = "debug"
    INFO = "info"
    WARNING = "warning"
    ERROR = "error"

    @property
    def number(self) -> int:
        """The ``logging`` module's level."""
        return logging.getLevelNamesMapping()[self.name]


class DroppingQueueHandler(logging.handlers.QueueHandler):
    """A ``QueueHandler`` that drops (and counts) rather than block or complain."""

    def __init__(self, records: queue.Queue[logging.LogRecord]) -> None:
        super().__init__(records)
        self._lock_dropped = threading.Lock()
        self.dropped = 0

    def enqueue(self, record: logging.LogRecord) -> None:
        try:
            self.queue.put_nowait(record)
        except queue.Full:
            with self._lock_dropped:
                self.dropped += 1

    def take_dropped(self) -> int:
        with self._lock_dropped:
            dropped, self.dropped = self.dropped, 0
        return dropped


class _Writer(threading.Thread):
    """Writes the queue out; says how many records were dropped.

    It is no ``logging.Handler``: a handler's lock, held while a write blocks
    on a full pipe, would make ``logging.shutdown`` (at exit) wait for ever.
    It writes to the stream's file descriptor itself, past the stream's
    buffer (whose lock the interpreter's exit would wait for too); a write
    that fails (stderr closed) is dropped, never a traceback.
    """

    def __init__(
        self,
        records: queue.Queue[logging.LogRecord | None],
        stream: TextIO,
        source: DroppingQueueHandler,
    ) -> None:
        super().__init__(name="halfstep-log-writer", daemon=True)
        self._records = records
        self._stream = stream
        self._formatter = logging.Formatter(_FORMAT)
        self._source = source
        try:
            stream.flush()
            self._fd: int | None = stream.fileno()
        except (AttributeError, OSError, ValueError):
            self._fd = None  # no file descriptor (a StringIO in tests): write to it

    def run(self) -> None:
        records = self._records
        # Records written since drops were first seen, while the queue never
        # emptied (a flood): once it has held that many, the records that
        # waited when the drops were seen are all out, and the count follows
        # them, however long the flood goes on.
        waited: int | None = None
        while (record := records.get()) is not None:
            self._write(record)
            if records.empty():
                # Caught up: records are dropped only while the queue is full,
                # so this is where they would have been, and it is said now,
                # not at some later record that may never come.
                self._say_dropped()
                waited = None
            elif waited is not None:
                waited += 1
                if waited >= records.maxsize:
                    self._say_dropped()
                    waited = None
            elif self._source.dropped:  # a peek: the count is taken under its lock
                waited = 0
        self._say_dropped()

    def _say_dropped(self) -> None:
        dropped = self._source.take_dropped()
        if dropped:
            self._write(
                logging.makeLogRecord(
                    {
                        "name": "halfstep.logs",
                        "levelno": logging.WARNING,
                        "levelname": "WARNING",
                        "msg": f"{dropped} log records were dropped: "
                        "the log was not read fast enough",
                    }
                )
            )

    def _write(self, record: logging.LogRecord) -> None:
        try:
            text = self._formatter.format(record) + "\n"
        except Exception:  # a record that does not format is not worth a crash
            text = f"{record.levelname} {record.name}: (a record that did not format)\n"
        data = text.encode("utf-8", "backslashreplace")
        try:
            if self._fd is None:
                self._stream.write(text)
                self._stream.flush()
                return
            while data:
                data = data[os.write(self._fd, data) :]
        except (OSError, ValueError):
            pass  # stderr is gone: nothing to tell it


class Logging:
    """What ``setup_logging`` installed; ``close`` writes out what is queued."""

    def __init__(
        self,
        handler: DroppingQueueHandler,
        records: queue.Queue[logging.LogRecord | None],
        writer: _Writer,
    ) -> None:
        self.handler = handler
        self._records = records
        self._writer = writer

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop logging here; wait ``timeout_s`` at most for what is queued."""
        logging.getLogger().removeHandler(self.handler)
        try:
            self._records.put(None, timeout=timeout_s)
        except queue.Full:
            return  # stderr blocks: what is left is dropped with the process
        self._writer.join(timeout_s)


def setup_logging(level: str | int, stream: TextIO | None = None) -> Logging:
    """Log at ``level`` to ``stream`` (stderr) through a queue; see the module doc."""
    records: queue.Queue[logging.LogRecord | None] = queue.Queue(QUEUE_RECORDS)
    handler = DroppingQueueHandler(records)  # type: ignore[arg-type]
    writer = _Writer(records, stream if stream is not None else sys.stderr, handler)
    root = logging.getLogger()
    for old in list(root.handlers):
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(level)
    writer.start()
    return Logging(handler, records, writer)


# What may be a token (server/auth.py: ``hs_`` and 43 URL-safe characters):
# the prefix with a few of them, or a long run of them alone (a token pasted
# without its prefix).
_TOKENISH = re.compile(rb"hs_[A-Za-z0-9_\-]{8}|^\s*[A-Za-z0-9_\-]{32,}\s*$", re.IGNORECASE)


def secret(line: bytes | Overlong) -> bool:
    """Whether a client's line may hold a token: an AUTH line, or one that looks like one.

    Neither such a line nor anything quoting it (an ``ERR``'s reason) is ever logged.
    """
    if isinstance(line, Overlong):
        return False
    return line.lstrip()[:4].upper() == b"AUTH" or _TOKENISH.search(line) is not None


def shown(line: bytes | Overlong, overlong: str = "an over-long line") -> str:
    """A client's line as a log shows it: cut short, and never a token (``secret``)."""
    if isinstance(line, Overlong):
        return overlong
    if line.lstrip()[:4].upper() == b"AUTH":
        return "an AUTH line"  # it may hold a token: never logged
    if _TOKENISH.search(line) is not None:
        return "a line that looks like a token"
    text = line[:60].decode("latin-1")
    return repr(text + ("..." if len(line) > 60 else ""))


def host_of(peer: str) -> str:
    """``host`` of ``host:port``: events are summed up per host, whatever its ports."""
    return peer.rsplit(":", 1)[0]


class Summary:
    """Says the first event of an interval in full, then counts the rest."""

    def __init__(
        self,
        logger: logging.Logger,
        what: str,
        interval_s: float = SUMMARY_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._log = logger
        self._what = what
        self._interval = interval_s
        self._clock = clock
        self._started: dict[str, float] = {}
        self._counts: dict[str, int] = {}

    def event(self, peer: str, level: int, message: str, *args: object) -> None:
        """One event from ``peer``: logged now, or counted for the summary."""
        now = self._clock()
        self._sweep(now)
        started = self._started.get(peer)
        if started is not None and now - started < self._interval:
            self._counts[peer] = self._counts.get(peer, 0) + 1
            return
        self.flush(peer)
        self._started[peer] = now
        self._log.log(level, message, *args)

    def _sweep(self, now: float) -> None:
        """Say and forget every interval that is over, oldest first: only the
        peers of the last interval are kept (``_started`` is in start order)."""
        started = self._started
        while started:
            peer, since = next(iter(started.items()))
            if now - since < self._interval:
                return
            self.flush(peer)

    def flush_all(self) -> None:
        """Say every count still open (at shutdown)."""
        for peer in list(self._started):
            self.flush(peer)

    def flush(self, peer: str) -> None:
        """Say what was counted for ``peer`` (when it goes, or its interval is over)."""
        count = self._counts.pop(peer, 0)
        started = self._started.pop(peer, None)
        if count and started is not None:
            self._log.info(
                "%d more %s from %s in the last %.0f s",
                count,
                self._what,
                peer,
                self._clock() - started,
            )
