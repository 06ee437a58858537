"""``halfstep serve`` as a real subprocess, its log (stderr) read as it comes.

For the tests of the command itself (tests/cli/) and of what runs only behind
it (a driver end to end, TLS as the README sets it up).
"""

from __future__ import annotations

import queue
import re
import socket
import subprocess
import sys
import threading
import time

import pytest

from rigs.line_client import Client

TIMEOUT_S = 15.0  # per wait: generous, the VM is noisy
STARTUP = re.compile(r"serving on (?P<host>[0-9.]+):(?P<port>\d+)\b.*\(robot: sim; timing: [^;]*;")


class Serve:
    """A ``halfstep serve`` process and its log (stderr), read as it comes."""

    def __init__(self, *args: str) -> None:
        command = [sys.executable, "-m", "halfstep", "serve", "--log-level", "info", *args]
        self.proc = subprocess.Popen(
            command,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.log: list[str] = []
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self._lines.put(line.rstrip("\n"))
        self._lines.put(None)

    def wait_log(
        self, pattern: str | re.Pattern[str], timeout_s: float = TIMEOUT_S
    ) -> re.Match[str]:
        """The first log line (from now on) that matches ``pattern``."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                line = self._lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                pytest.fail(f"no log line matching {pattern!r} in {timeout_s} s; log: {self.log}")
            if line is None:
                pytest.fail(f"the server exited before logging {pattern!r}; log: {self.log}")
            self.log.append(line)
            match = re.search(pattern, line)
            if match is not None:
                return match

    def finish(self, timeout_s: float = TIMEOUT_S) -> int:
        """Wait for exit; the whole log is then in ``self.log``."""
        status = self.proc.wait(timeout_s)
        self._reader.join(timeout_s)
        while (line := self._lines.get_nowait()) is not None:
            self.log.append(line)
        return status

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(TIMEOUT_S)
        self._reader.join(TIMEOUT_S)
        if self.proc.stderr is not None:
            self.proc.stderr.close()


def connect(address: tuple[str, int]) -> Client:
    return Client(socket.create_connection(address, timeout=TIMEOUT_S))
