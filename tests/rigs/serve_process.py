"""``halfstep serve`` as a real subprocess.

``Serve`` reads its log (stderr) as it comes, for tests that wait for a line;
``LoggedServe`` writes it to a file and knows the start-up line's addresses,
for tests that keep one server for a module (``play``, ``pose``, the browser)
or read the log as a whole. For the tests of the command itself (tests/cli/)
and of what runs only behind it (a driver end to end, the panel in a browser).
"""

from __future__ import annotations

import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from rigs.line_client import Client

TIMEOUT_S = 15.0  # per wait: generous, the VM is noisy
COUNTERS = re.compile(r"OK 0:(-?\d+) 1:(-?\d+) 2:(-?\d+) 3:(-?\d+) 4:(-?\d+) 5:(-?\d+)")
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

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = TIMEOUT_S) -> int:
        """Send ``sig`` and wait for the exit status; the whole log is then in ``self.log``."""
        self.proc.send_signal(sig)
        return self.finish(timeout_s)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(TIMEOUT_S)
        self._reader.join(TIMEOUT_S)
        if self.proc.stderr is not None:
            self.proc.stderr.close()


def connect(address: tuple[str, int]) -> Client:
    return Client(socket.create_connection(address, timeout=TIMEOUT_S))


def counts(reply: str) -> list[int]:
    """The six counters of an ``I!!`` reply."""
    assert reply.startswith("OK "), reply
    return [int(field.split(":")[1]) for field in reply[3:].split()]


def wait_idle(client: Client, pause_s: float = 0.05) -> list[int]:
    """``I!!`` every ``pause_s`` until the counters stop changing."""
    last = None
    for _ in range(200):
        now = counts(client.ask("I!!")[0])
        if now == last:
            return now
        last = now
        time.sleep(pause_s)
    pytest.fail("the motors never stopped")


@contextmanager
def served(
    *args: str, startup: re.Pattern[str], client_timeout_s: float = TIMEOUT_S
) -> Iterator[tuple[Serve, Client]]:
    """``halfstep serve args`` once it logs ``startup`` (with the groups host and
    port), and a client connected to it. After the block: the client closed, the
    server stopped with exit status 0, no traceback in its log (``process.log``)."""
    process = Serve(*args)
    try:
        match = process.wait_log(startup, timeout_s=60)
        client = connect((match["host"], int(match["port"])))
        client.sock.settimeout(client_timeout_s)
        try:
            yield process, client
        finally:
            client.close()
        assert process.stop() == 0
    finally:
        process.close()
    assert "Traceback" not in "\n".join(process.log)


# The start-up line's addresses: TCP, then the panel's URL (or "off").
ADDRESSES = re.compile(r"serving on (\S+):(\d+), web panel (\S+) \(")


class LoggedServe:
    """``halfstep serve`` on free ports, real-time off; its output goes to a file.

    For tests that keep a server for a whole module (``play``, ``pose``, the
    browser) or read its log as a whole (the panel's options).
    """

    def __init__(self, log_path: Path, *args: str, wait: bool = True) -> None:
        self.log_path = log_path
        command = [sys.executable, "-m", "halfstep", "serve", "--port", "0", "--realtime", "off"]
        if "--http-port" not in args and "--no-http" not in args:
            # A free one: two test runs side by side must not meet on 7601.
            command += ["--http-port", "0"]
        with open(log_path, "wb") as log:
            self.process = subprocess.Popen(
                [*command, *args], stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
            )
        self.tcp: tuple[str, int] = ("", 0)
        self.url = ""
        if wait:
            self.started()

    @property
    def port(self) -> int:
        return self.tcp[1]

    @property
    def log(self) -> str:
        return self.log_path.read_text(encoding="utf-8", errors="replace")

    def started(self, timeout_s: float = 20.0) -> re.Match[str]:
        """Wait for the start-up line; it gives ``tcp`` and ``url``."""
        deadline = time.monotonic() + timeout_s
        while (match := ADDRESSES.search(self.log)) is None:
            assert self.process.poll() is None, f"exited: {self.log}"
            assert time.monotonic() < deadline, f"no start-up line: {self.log}"
            time.sleep(0.05)
        self.tcp = (match.group(1), int(match.group(2)))
        self.url = match.group(3)
        return match

    def ask(self, *lines: str) -> list[str]:
        """Send ``lines`` over a new TCP connection; return their replies."""
        with socket.create_connection(self.tcp, timeout=10) as tcp:
            tcp.sendall("".join(f"{line}\n" for line in lines).encode())
            data = b""
            while data.count(b"\n") < len(lines):
                chunk = tcp.recv(65536)
                assert chunk, "connection closed"
                data += chunk
        return data.decode().splitlines()

    def counters(self) -> tuple[int, ...]:
        (reply,) = self.ask("I!!")
        match = COUNTERS.fullmatch(reply)
        assert match is not None, reply
        return tuple(int(n) for n in match.groups())

    def stop(self) -> int:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
        return self.process.wait(15)
