"""``halfstep serve`` never hangs and never goes silent: a log nobody reads, a kill.

Real subprocesses, generous bounds (docs/server.md, "Never hang").
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from rigs.line_client import Client
from rigs.serve_process import STARTUP, TIMEOUT_S

ZEROS = "OK 0:0 1:0 2:0 3:0 4:0 5:0"


def _connect(port: int) -> Client:
    deadline = time.monotonic() + TIMEOUT_S * 3
    while True:
        sock = socket.socket()
        sock.settimeout(TIMEOUT_S)
        try:
            sock.connect(("127.0.0.1", port))
        except OSError:
            sock.close()
            assert time.monotonic() < deadline, "the server never listened"
            time.sleep(0.05)
            continue
        return Client(sock)


def _children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children", encoding="ascii") as file:
            return [int(p) for p in file.read().split()]
    except FileNotFoundError:
        return []


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as file:
            return file.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _base_counter(client: Client) -> int:
    (reply,) = client.ask("I!!")
    assert reply.startswith("OK 0:"), reply
    return int(reply.split()[1].removeprefix("0:"))


@contextlib.contextmanager
def _serving(*, unread_log: bool = False) -> Iterator[tuple[subprocess.Popen[bytes], int]]:
    """``halfstep serve`` on a port the kernel gives (read from its start-up
    line: tests run side by side), no panel, killed at the end; and its port.

    ``unread_log``: a debug log on a pipe this test never reads after the
    start-up line (it fills after a few kB); else the log is read to its end.
    """
    command = [sys.executable, "-m", "halfstep", "serve", "--port", "0", "--no-http"]
    level = "debug" if unread_log else "info"
    with subprocess.Popen(
        [*command, "--log-level", level],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    ) as proc:
        try:
            assert proc.stderr is not None
            port = None
            while port is None:
                line = proc.stderr.readline()
                assert line, "serve exited before it listened"
                found = STARTUP.search(line.decode(errors="replace"))
                port = None if found is None else int(found["port"])
            if not unread_log:
                threading.Thread(target=proc.stderr.read, daemon=True).start()
            yield proc, port
        finally:
            proc.kill()


def test_a_log_nobody_reads_never_stops_the_server() -> None:
    with _serving(unread_log=True) as (proc, port):
        client = _connect(port)
        assert client.ask("C!W!0,R,U,0,1") == ["OK"]
        for _ in range(10):  # 5,000 rejected lines, each a log record
            replies = client.ask(*["bad line"] * 500)
            assert all(r.startswith("ERR ") for r in replies)
        started = time.monotonic()
        assert client.ask("C!W!A,N,H,0,1") == ["OK"]  # stop all still works
        assert time.monotonic() - started < 2
        # A run the step process shifted after a stall (no burst) ends at its
        # cut with fewer steps than planned, and its report corrects the
        # counter down a lead or so later; a motor still turning would count up.
        time.sleep(0.1)
        first = _base_counter(client)
        time.sleep(0.2)
        assert _base_counter(client) <= first, "a motor still turned after the stop"
        client.close()
        proc.send_signal(signal.SIGTERM)
        started = time.monotonic()
        assert proc.wait(TIMEOUT_S) == 0
        assert time.monotonic() - started < 5


def test_the_step_process_stops_and_exits_when_serve_is_killed() -> None:
    with _serving() as (proc, port):
        client = _connect(port)
        assert client.ask("C!W!A,R,U,0,1") == ["OK"]  # every motor turning
        children = _children(proc.pid)
        assert children, "no step process"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(TIMEOUT_S)
        killed = time.monotonic()
        while any(_alive(c) for c in children) and time.monotonic() - killed < 5:
            time.sleep(0.01)
        took = time.monotonic() - killed
        assert not any(_alive(c) for c in children)
        assert took < 1.0, f"the step process outlived serve by {took:.2f} s"
        client.close()


def test_a_motor_faster_than_the_step_clock_is_refused_at_start(tmp_path: Path) -> None:
    path = tmp_path / "arm.toml"
    path.write_text("[motor.2]\ninterval = 0.000005\n")
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "halfstep",
            "serve",
            "--config",
            str(path),
            "--port",
            "0",
            "--no-http",
        ],
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S * 3,
        check=False,
    )
    assert result.returncode == 2
    assert result.stderr.endswith(
        "halfstep: motor 2 (elbow): an interval of 5e-06 s is 200,000 half-steps a second; "
        "the sim robot's step clock keeps up with 100,000 in all "
        '(halfstep docs server, "The step clock\'s limit")\n'
    )
    assert "Traceback" not in result.stderr


def test_serve_exits_on_sigterm_with_a_full_log_pipe() -> None:
    with _serving(unread_log=True) as (proc, port):
        client = _connect(port)
        assert client.ask("C!W!0,R,U,0,1") == ["OK"]
        # Each connection is two debug records: far past a 64 KiB pipe.
        for _ in range(600):
            other = _connect(port)
            assert other.ask("I!!")[0].startswith("OK ")
            other.close()
        assert client.ask("C!W!A,N,H,0,1") == ["OK"]  # the server still answers
        client.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0, "serve did not exit after SIGTERM"


_BENCH_DRIVER = """
import socket, sys, time
from pathlib import Path
from bench.realtime.harness import new_design, start_server
server = start_server(new_design(), Path(sys.argv[1]))
with socket.create_connection(("127.0.0.1", server.port)) as s:
    s.sendall(b"C!W!0,R,U,0,1\\n")
    s.recv(100)
print(server.process.pid, flush=True)
time.sleep(120)
"""


def test_serve_and_its_step_process_do_not_outlive_a_killed_benchmark(tmp_path: Path) -> None:
    root = Path(__file__).resolve().parents[2]
    with subprocess.Popen(
        [sys.executable, "-c", _BENCH_DRIVER, str(tmp_path)],
        cwd=root,
        env={**os.environ, "PYTHONPATH": str(root)},
        stdout=subprocess.PIPE,
        text=True,
    ) as bench:
        assert bench.stdout is not None
        serve_pid = int(bench.stdout.readline())
        try:
            bench.kill()
            bench.wait(TIMEOUT_S)
            deadline = time.monotonic() + 5
            while _alive(serve_pid) and time.monotonic() < deadline:
                time.sleep(0.05)
            assert not _alive(serve_pid), "serve outlived the benchmark that started it"
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(serve_pid, signal.SIGKILL)
