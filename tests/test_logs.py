"""Logging never blocks, and expected events in bulk are summed up (halfstep.logs)."""

from __future__ import annotations

import contextlib
import io
import logging
import os
import re
import subprocess
import sys
import time
from collections.abc import Callable, Iterator

import pytest

from halfstep.logs import QUEUE_RECORDS, Logging, Summary, setup_logging


@contextlib.contextmanager
def _logging_to_a_pipe() -> Iterator[tuple[Logging, logging.Logger, int]]:
    """The log set up on a pipe nobody reads yet: its ``Logging``, a logger,
    and the pipe's read end (not blocking)."""
    read_end, write_end = os.pipe()
    os.set_blocking(read_end, False)
    stream = os.fdopen(write_end, "w", buffering=1)
    logs = setup_logging("INFO", stream)
    try:
        yield logs, logging.getLogger("halfstep.test"), read_end
    finally:
        os.close(read_end)  # a stuck writer's writes fail now: it drains silently
        logs.close(timeout_s=10)
        logging.getLogger().handlers.clear()
        with contextlib.suppress(BrokenPipeError):
            stream.close()


def _read_until(read_end: int, text: bytes, waiting: Callable[[], None]) -> bytes:
    """What the pipe gives until ``text`` is in it (20 s at most), calling
    ``waiting`` each time nothing is there to read."""
    got = b""
    deadline = time.monotonic() + 20
    while text not in got and time.monotonic() < deadline:
        try:
            got += os.read(read_end, 1 << 20)
        except BlockingIOError:
            waiting()
    return got


def test_a_log_nobody_reads_never_blocks_the_caller() -> None:
    with _logging_to_a_pipe() as (logs, log, _):
        started = time.monotonic()
        for i in range(50_000):  # some MB: far more than the pipe holds
            log.info("line %d rejected: %s", i, "x" * 100)
        took = time.monotonic() - started
        assert took < 10, f"logging blocked for {took:.1f} s"
        assert logs.handler.dropped > 0
        started = time.monotonic()
        logs.close(timeout_s=0.5)  # the writer is stuck: close does not wait for it
        assert time.monotonic() - started < 3


def test_dropped_records_are_counted_in_the_log_once_it_is_read() -> None:
    with _logging_to_a_pipe() as (_, log, read_end):
        for i in range(30_000):
            log.info("record %d %s", i, "y" * 200)

        def one_more() -> None:
            log.info("one more")
            time.sleep(0.01)

        got = _read_until(read_end, b"log records were dropped", one_more)
        assert b"log records were dropped: the log was not read fast enough" in got


def test_dropped_records_are_counted_once_the_writer_catches_up_with_no_record_after() -> None:
    """The burst is the last thing logged: the count still comes, though no
    record follows it. It follows the records queued before the first drop;
    records queued later, between drops, may follow it (the writer may have
    made room during the burst), and every record is either written or
    counted."""
    burst = 30_000
    with _logging_to_a_pipe() as (logs, log, read_end):
        for i in range(burst):
            log.info("record %d %s", i, "z" * 200)
        assert logs.handler.dropped > 0  # the pipe is full and nobody read it yet
        lines: list[str] = []
        written: list[int] = []
        dropped = 0
        rest = b""
        deadline = time.monotonic() + 20
        while len(written) + dropped < burst and time.monotonic() < deadline:
            try:
                *complete, rest = (rest + os.read(read_end, 1 << 20)).split(b"\n")
            except BlockingIOError:
                time.sleep(0.01)
                continue
            for line in map(bytes.decode, complete):
                lines.append(line)
                if match := re.search(r"(\d+) log records were dropped", line):
                    dropped += int(match[1])
                elif match := re.search(r"record (\d+) z", line):
                    written.append(int(match[1]))
        assert len(written) + dropped == burst, "some records were neither written nor counted"
        said = [n for n, line in enumerate(lines) if "log records were dropped" in line]
        assert written == sorted(written)  # in the order they were logged
        assert written[-1] < burst - 1  # the burst's last were among the dropped
        after = len(lines) - 1 - said[-1]
        assert after < QUEUE_RECORDS  # the count came a queue's length from the end at most
        time.sleep(0.2)
        assert rest == b""
        with pytest.raises(BlockingIOError):
            os.read(read_end, 1 << 20)  # and nothing more comes


def test_dropped_records_are_counted_while_a_flood_keeps_the_queue_from_emptying() -> None:
    """Records come faster than they are written, for ever (here: each write
    logs one more, after a burst that filled the queue and dropped 5): the
    queue is never empty, and the count is said all the same, once the
    records that waited before the drops are written."""
    flood = 3 * QUEUE_RECORDS
    log = logging.getLogger("halfstep.test")

    class Flooded(io.StringIO):
        def __init__(self) -> None:
            super().__init__()
            self.lines = 0

        def write(self, text: str) -> int:
            self.lines += 1
            if self.lines == 1:
                for i in range(QUEUE_RECORDS + 5):  # fills the queue: 5 dropped
                    log.info("burst %d", i)
            elif self.lines < flood:
                log.info("flood %d", self.lines)  # the queue stays full
            return super().write(text)

    stream = Flooded()
    logs = setup_logging("INFO", stream)
    try:
        log.info("first")
        deadline = time.monotonic() + 60
        while stream.lines < flood and time.monotonic() < deadline:
            time.sleep(0.05)
        lines = stream.getvalue().splitlines()
        said = [n for n, line in enumerate(lines) if "log records were dropped" in line]
        assert said, "the count never came"
        assert lines[said[0] - 1].endswith(f"burst {QUEUE_RECORDS - 1}")  # after those that waited
        assert lines[said[0]].split(" WARNING halfstep.logs: ")[1].startswith("5 log records")
    finally:
        logs.close(timeout_s=10)
        logging.getLogger().handlers.clear()


class _Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_a_summary_says_the_first_in_full_and_counts_the_rest(
    caplog: pytest.LogCaptureFixture,
) -> None:
    clock = _Clock()
    summary = Summary(logging.getLogger("halfstep.test"), "lines rejected", 10, clock)
    with caplog.at_level(logging.INFO, logger="halfstep.test"):
        for i in range(1000):
            summary.event("peer-a", logging.INFO, "peer-a: rejected %d", i)
            clock.now += 0.001
        summary.event("peer-b", logging.INFO, "peer-b: rejected %d", 0)
        clock.now += 10
        summary.event("peer-a", logging.INFO, "peer-a: rejected %s", "again")
        summary.flush("peer-a")
    messages = [r.getMessage() for r in caplog.records]
    assert messages == [
        "peer-a: rejected 0",
        "peer-b: rejected 0",
        "999 more lines rejected from peer-a in the last 11 s",
        "peer-a: rejected again",
    ]


def test_a_host_that_goes_quiet_gets_its_sum_when_its_interval_is_over_and_is_forgotten(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Not only at shutdown: and a host seen once is not kept for ever (a
    client that never authenticates can come from ever new addresses)."""
    clock = _Clock()
    summary = Summary(logging.getLogger("halfstep.test"), "lines refused", 10, clock)
    with caplog.at_level(logging.INFO, logger="halfstep.test"):
        for i in range(5):
            summary.event("peer-a", logging.INFO, "peer-a: refused %d", i)
        clock.now += 11
        summary.event("peer-b", logging.INFO, "peer-b: refused %d", 0)
    messages = [r.getMessage() for r in caplog.records]
    assert messages == [
        "peer-a: refused 0",
        "4 more lines refused from peer-a in the last 11 s",
        "peer-b: refused 0",
    ]
    for i in range(10_000):  # a new address a second, each seen once
        summary.event(f"peer-{i}", logging.DEBUG, "refused")
        clock.now += 1
    assert len(summary._started) <= 11 and len(summary._counts) <= 11


_EXIT_WITH_A_FULL_PIPE = """
import logging
from halfstep.logs import setup_logging
logs = setup_logging("INFO")
for i in range(5000):  # about 600 kB: the pipe takes 64 kB
    logging.getLogger("halfstep.test").info("record %d %s", i, "x" * 100)
logs.close(timeout_s=0.5)
"""


def test_the_process_exits_with_a_log_nobody_reads() -> None:
    # logging.shutdown at exit once waited for ever on a handler's lock that
    # the blocked writer held.
    with subprocess.Popen(
        [sys.executable, "-c", _EXIT_WITH_A_FULL_PIPE],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,  # never read
    ) as proc:
        try:
            assert proc.wait(20) == 0
        finally:
            proc.kill()
