"""What every real-time benchmark shares: the two designs, their servers, probes, figures.

The designs. ``Design("new")`` is this tree's ``src``; the baseline is main
before the rework ("Plan, then execute"), commit ``BASELINE_COMMIT``, checked
out with ``git worktree add --detach`` into a temporary directory for the
length of the run and removed afterwards (``baseline_tree``). Each runs as a
subprocess, ``python -m bench.realtime.recording OUT serve ...``, with
``PYTHONPATH=<its src>:<this tree>``: the real ``halfstep serve`` of that
tree, its step process and TCP and WebSocket servers as shipped, the only
change the robot (``recording.RecordingRecipe``: the GPIO driver on a fake chip,
recording each step's due and arrival time in the step process).

Probes run here, on a blocking socket with ``TCP_NODELAY``, one ``I!!`` at a
time with a pause between (``probe``); loads run in a process of their own
(``bench._load``). Every time is ``time.monotonic_ns``, one clock for every
process on the machine, so a probe's window selects the steps the robot
recorded meanwhile.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from array import array
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.realtime.recording import CANCEL_LINE, MAGIC

ROOT = Path(__file__).resolve().parent.parent.parent
BASELINE_COMMIT = "59c482f"
HOST = "127.0.0.1"
PERIODS = ("1", "1.03", "1.07", "1.11", "1.13", "1.17")
# Six motors at about 1 kHz each, periods a little apart so steps rarely coincide.
MOTION = "C!W!" + "|".join(f"{motor},R,U,0,{period}" for motor, period in enumerate(PERIODS))
CANCEL = CANCEL_LINE  # the server notes when it hands this line to its step clock
MAX_CLIENTS = 300  # 200 WebSockets and 50 TCP clients at once, with room
START_TIMEOUT_S = 60.0


# -- the designs --------------------------------------------------------------------


# Run first in each child: SIGTERM to it when the benchmark dies (the
# parent-death signal survives the exec), so a benchmark killed by a
# timeout leaves no serve, and no step process jogging motors, behind.
_DIE_WITH_PARENT = (
    "import ctypes, os, signal, sys; "
    "ctypes.CDLL(None).prctl(1, signal.SIGTERM, 0, 0, 0); "  # PR_SET_PDEATHSIG
    "os.execv(sys.executable, [sys.executable, *sys.argv[1:]])"
)


def dies_with_us(command: list[str]) -> list[str]:
    """``command`` (a ``python ...`` command line) run so that it dies with us."""
    assert command[0] == sys.executable
    return [sys.executable, "-c", _DIE_WITH_PARENT, *command[1:]]


@dataclass(frozen=True, slots=True)
class Design:
    key: str  # "base", "new", or "beside" (a commit of this tree: --beside)
    label: str
    src: Path


def new_design() -> Design:
    return Design("new", "plan (this tree)", ROOT / "src")


@contextlib.contextmanager
def baseline_tree() -> Iterator[Design | None]:
    """The baseline's worktree for the length of the block, or ``None`` (said why)."""
    with tree_at(BASELINE_COMMIT, "base", f"baseline ({BASELINE_COMMIT})") as design:
        yield design


@contextlib.contextmanager
def tree_at(commit: str, key: str, label: str) -> Iterator[Design | None]:
    """``commit`` checked out in a temporary worktree for the length of the
    block, as the design ``key``; or ``None`` (said why)."""
    git = shutil.which("git")
    if git is None:
        print(f"  {label} skipped: git is not installed (needs commit {commit})")
        yield None
        return
    found = subprocess.run(
        [git, "-C", str(ROOT), "rev-parse", "--verify", "--quiet", f"{commit}^{{commit}}"],
        check=False,
        capture_output=True,
        text=True,
    )
    if found.returncode != 0:
        print(f"  {label} skipped: commit {commit} is not in this repository")
        yield None
        return
    where = Path(tempfile.mkdtemp(prefix=f"halfstep-{key}-"))
    tree = where / "tree"
    added = subprocess.run(
        [git, "-C", str(ROOT), "worktree", "add", "--detach", str(tree), commit],
        check=False,
        capture_output=True,
        text=True,
    )
    if added.returncode != 0:
        print(f"  {label} skipped: git worktree add failed: {added.stderr.strip()}")
        shutil.rmtree(where, ignore_errors=True)
        yield None
        return
    try:
        yield Design(key, label, tree / "src")
    finally:
        subprocess.run(
            [git, "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
            check=False,
            capture_output=True,
        )
        shutil.rmtree(where, ignore_errors=True)


# -- a server ----------------------------------------------------------------------------


@dataclass
class Record:
    """What the robot recorded in the step process, read after the server stopped."""

    motor: array[int]
    due: array[int]
    at: array[int]
    positions: list[int]
    marks: list[int] = field(default_factory=list)  # cancel lines handed to the step clock
    cuts: list[int] = field(default_factory=list)  # the new design: cuts reaching the driver

    # Steps are recorded as they are made, so ``at`` never decreases.

    def lateness(self, low: int, high: int) -> list[int]:
        """Arrival minus due of every step that arrived in ``[low, high)``."""
        due, at = self.due, self.at
        return [at[k] - due[k] for k in range(_bisect(at, low), _bisect(at, high))]

    def last_arrival(self, low: int, high: int) -> int | None:
        """The latest arrival of a step arriving in ``[low, high)``, or ``None``."""
        end = _bisect(self.at, high)
        return self.at[end - 1] if end and self.at[end - 1] >= low else None


def _bisect(values: array[int], x: int) -> int:
    low, high = 0, len(values)
    while low < high:
        mid = (low + high) // 2
        if values[mid] < x:
            low = mid + 1
        else:
            high = mid
    return low


def read_record(path: Path) -> Record:
    with path.open("rb") as data:
        if data.read(len(MAGIC)) != MAGIC:
            raise RuntimeError(f"{path}: not a step record")
        head = json.loads(data.read(int.from_bytes(data.read(4), "little")))
        n = head["n"]
        motor, due, at = array("b"), array("q"), array("q")
        motor.fromfile(data, n)
        due.fromfile(data, n)
        at.fromfile(data, n)
    return Record(motor, due, at, head["positions"], cuts=head.get("cuts", []))


@dataclass
class Server:
    """One ``halfstep serve`` of a design, with the recording robot."""

    design: Design
    process: subprocess.Popen[str]
    record_path: Path
    port: int = 0
    http_port: int = 0
    started_line: str = ""
    log: list[str] = field(default_factory=list)
    _reader: threading.Thread | None = None

    def describe_timing(self) -> str:
        text = self.started_line.split("timing: ", 1)[-1]
        return text.split(";")[0]

    def warnings(self) -> list[str]:
        return [line for line in self.log if " WARNING " in line or " ERROR " in line]


def env_for(design: Design) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(design.src), str(ROOT)])
    return env


def start_server(design: Design, workdir: Path, serve_args: Sequence[str] = ()) -> Server:
    record = workdir / f"steps-{design.key}-{time.monotonic_ns()}.bin"
    command = [
        sys.executable,
        "-m",
        "bench.realtime.recording",
        str(record),
        "serve",
        "--host",
        HOST,
        "--port",
        "0",
        "--http-port",
        "0",
        "--max-clients",
        str(MAX_CLIENTS),
        *serve_args,
    ]
    process = subprocess.Popen(
        dies_with_us(command),
        cwd=ROOT,
        env=env_for(design),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # a Ctrl-C of the benchmark is not the server's
    )
    server = Server(design, process, record)
    assert process.stderr is not None
    deadline = time.monotonic() + START_TIMEOUT_S
    for line in process.stderr:
        server.log.append(line.rstrip("\n"))
        if " serving on " in line:
            server.started_line = line.strip()
            break
        if time.monotonic() > deadline:
            break
    if not server.started_line:
        stop_server(server)
        raise RuntimeError(f"{design.label}: serve did not start:\n" + "\n".join(server.log[-20:]))
    # "serving on 127.0.0.1:PORT, web panel http://127.0.0.1:HTTP/ (...)"
    address = server.started_line.split(" serving on ", 1)[1].split(",", 1)[0]
    server.port = int(address.rsplit(":", 1)[1])
    panel = server.started_line.split("web panel ", 1)[1].split(" ", 1)[0]
    server.http_port = int(panel.rstrip("/").rsplit(":", 1)[1])

    def drain() -> None:  # a log nobody reads must not block the server (issue 14)
        assert process.stderr is not None
        for line in process.stderr:
            server.log.append(line.rstrip("\n"))

    server._reader = threading.Thread(target=drain, daemon=True)
    server._reader.start()
    return server


def stop_server(server: Server) -> Record | None:
    """SIGTERM, wait, and the robot's record (``None`` if it wrote none)."""
    process = server.process
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
    try:
        process.wait(30)
    except subprocess.TimeoutExpired:
        process.kill()  # its own session: only the server and its step process
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
        process.wait(10)
    if server._reader is not None:
        server._reader.join(5)
    for _ in range(100):  # the step process writes the record as it exits
        if server.record_path.exists():
            break
        time.sleep(0.05)
    if not server.record_path.exists():
        return None
    record = read_record(server.record_path)
    server.record_path.unlink()
    marks = server.record_path.with_name(server.record_path.name + ".marks")
    with contextlib.suppress(OSError, ValueError):
        record.marks = json.loads(marks.read_text())
        marks.unlink()
    return record


# -- clients ----------------------------------------------------------------------------


def connect(port: int) -> socket.socket:
    sock = socket.create_connection((HOST, port), timeout=30)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


class Line:
    """A blocking line client."""

    def __init__(self, port: int) -> None:
        self.sock = connect(port)
        self._buffer = b""

    def ask(self, line: str | bytes) -> str:
        data = line.encode() if isinstance(line, str) else line
        self.sock.sendall(data + b"\n")
        return self.reply()

    def reply(self) -> str:
        while b"\n" not in self._buffer:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("the server closed the connection")
            self._buffer += chunk
        line, self._buffer = self._buffer.split(b"\n", 1)
        return line.decode()

    def close(self) -> None:
        self.sock.close()


@dataclass
class Probe:
    starts: list[int]
    rtts: list[int]
    errors: int

    @property
    def window(self) -> tuple[int, int]:
        if not self.starts:
            return (0, 0)
        return self.starts[0], self.starts[-1] + self.rtts[-1]


def probe(port: int, seconds: float, gap_s: float = 0.001) -> Probe:
    """``I!!`` one at a time for ``seconds``, ``gap_s`` apart; send to reply, ns."""
    client = Line(port)
    clock = time.monotonic_ns
    starts: list[int] = []
    rtts: list[int] = []
    errors = 0
    for _ in range(2):  # warm-up: the connection (under load, each may take a second)
        client.ask(b"I!!")
    end = clock() + round(seconds * 1e9)
    while clock() < end:
        start = clock()
        reply = client.ask(b"I!!")
        rtts.append(clock() - start)
        starts.append(start)
        if not reply.startswith("OK"):
            errors += 1
        time.sleep(gap_s)
    client.close()
    return Probe(starts, rtts, errors)


class Load:
    """A ``bench._load`` process: started, ready, then stopped for its result."""

    def __init__(self, design: Design, *args: str) -> None:
        self.process = subprocess.Popen(
            dies_with_us([sys.executable, "-m", "bench._load", *args]),
            cwd=ROOT,
            env=env_for(design),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )

    def wait_ready(self, timeout_s: float = 60.0) -> None:
        assert self.process.stdout is not None
        line = _readline(self.process.stdout, timeout_s)
        if line.strip() != "ready":
            self.process.kill()
            raise RuntimeError(f"load {self.process.args!r} did not start: {line!r}")

    def stop(self, timeout_s: float = 30.0) -> dict[str, Any]:
        assert self.process.stdin is not None and self.process.stdout is not None
        self.process.stdin.close()
        line = _readline(self.process.stdout, timeout_s)
        try:
            self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        if not line:
            raise RuntimeError(f"load ended with status {self.process.returncode}, no result")
        result: dict[str, Any] = json.loads(line)
        return result


def _readline(stream: Any, timeout_s: float) -> str:
    found: list[str] = []
    reader = threading.Thread(target=lambda: found.append(stream.readline()), daemon=True)
    reader.start()
    reader.join(timeout_s)
    return found[0] if found else ""


# -- figures -------------------------------------------------------------------------------


def pct(ordered: Sequence[int], q: float) -> int:
    """The nearest-rank ``q``-quantile of sorted values."""
    if not ordered:
        return 0
    return ordered[min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))]


@dataclass(frozen=True, slots=True)
class Stats:
    n: int
    p50: int
    p99: int
    p999: int
    max: int

    @classmethod
    def of(cls, values: Sequence[int]) -> Stats:
        ordered = sorted(values)
        return cls(
            len(ordered),
            pct(ordered, 0.5),
            pct(ordered, 0.99),
            pct(ordered, 0.999),
            ordered[-1] if ordered else 0,
        )


def ms(ns: float) -> str:
    """Milliseconds with three significant decimals where they mean something."""
    value = ns / 1e6
    if value < 10:
        return f"{value:.3f}"
    if value < 1000:
        return f"{value:.1f}"
    return f"{value:,.0f}"


def verdict(ok: bool | None) -> str:
    if ok is None:
        return "n/a"
    return "met" if ok else "NOT MET"


def cpu_seconds(pid: int) -> float | None:
    """The CPU time (user and system) process ``pid`` has used so far, its
    threads included, its children not; ``None`` without Linux's ``/proc``."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


class CpuWatch:
    """The share of a CPU a process used from now to ``share()`` (``None``: unknown)."""

    def __init__(self, pid: int) -> None:
        self._pid = pid
        self._start = cpu_seconds(pid)
        self._at = time.monotonic()

    def share(self) -> float | None:
        now = cpu_seconds(self._pid)
        seconds = time.monotonic() - self._at
        if now is None or self._start is None or seconds <= 0:
            return None
        return (now - self._start) / seconds


def load_average() -> str:
    return ", ".join(f"{x:.2f}" for x in os.getloadavg())


def cpu_model() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown CPU"


def describe_machine() -> str:
    return (
        f"nproc {len(os.sched_getaffinity(0))} ({os.cpu_count()} CPUs), {cpu_model()}, "
        f"Linux {platform.release()}, Python {platform.python_version()}"
    )


@dataclass(frozen=True, slots=True)
class Figure:
    """One row of the summary: a figure of each design, and its target."""

    name: str
    base: str
    new: str
    target: str
    met: bool | None  # of the new design; None: no target


def figure_table(figures: Sequence[Figure]) -> None:
    width = max(len(f.name) for f in figures)
    print(f"  {'figure':<{width}}  {'baseline':>16}  {'plan':>16}  target")
    for f in figures:
        mark = "" if f.met is None else f": {verdict(f.met)}"
        print(f"  {f.name:<{width}}  {f.base:>16}  {f.new:>16}  {f.target}{mark}")


# -- a session: one server of one design, for one benchmark ------------------------------


@dataclass
class Session:
    """What one benchmark measured on one design, and what the robot recorded."""

    design: Design
    timing: str
    lead_ns: int
    load_before: str
    raw: Any = None
    record: Record | None = None
    counters: list[int] | None = None  # I!! at the end, every motor stopped
    warnings: list[str] = field(default_factory=list)
    error: str | None = None

    @property
    def counters_equal(self) -> bool | None:
        if self.counters is None or self.record is None:
            return None
        return self.counters == self.record.positions


def finished(
    sessions: dict[str, list[Session]], width: int
) -> Iterator[tuple[str, str, list[Session]]]:
    """Each design's key, label and sessions that measured something; a design
    with none is printed as failed (its first error) and skipped."""
    for key, found in sessions.items():
        label = found[0].design.label
        done = [s for s in found if s.raw is not None]
        if not done:
            print(f"    {label:<{width}} failed: {found[0].error}")
            continue
        yield key, label, done


def pooled(done: Sequence[Session], kind: str) -> tuple[list[Probe], Stats, Stats | None]:
    """The probes of ``kind``, their round trips pooled, and the step lateness
    the recording robots saw meanwhile (``None`` without a recording)."""
    probes: list[Probe] = [s.raw[kind] for s in done]
    rtts = Stats.of([x for p in probes for x in p.rtts])
    recorded = [s for s in done if s.record is not None]
    late = (
        Stats.of([x for s in recorded for x in s.record.lateness(*s.raw[kind].window)])  # type: ignore[union-attr]
        if recorded
        else None
    )
    return probes, rtts, late


def parse_counters(reply: str) -> list[int]:
    """``OK 0:n 1:n ... 5:n`` to the six counters."""
    if not reply.startswith("OK "):
        raise RuntimeError(f"I!! answered {reply!r}")
    return [int(item.split(":", 1)[1]) for item in reply[3:].split()]


def lead_of(timing: str) -> int:
    """The lead from the start-up line's timing (``..., lead 3 ms``); 0 if none."""
    if "lead " not in timing:
        return 0
    return round(float(timing.rsplit("lead ", 1)[1].split(maxsplit=1)[0]) * 1e6)


def run_session(
    design: Design, workdir: Path, body: Any, serve_args: Sequence[str] = ()
) -> Session:
    """Start a server of ``design``, six motors stepping; ``body(server)``; then the check
    every session ends with: every motor stopped, ``I!!`` against the steps made."""
    load = load_average()
    server = start_server(design, workdir, serve_args)
    timing = server.describe_timing()
    session = Session(design, timing, lead_of(timing), load)
    try:
        control = Line(server.port)
        if control.ask(MOTION) != "OK":
            raise RuntimeError("the motion line was refused")
        session.raw = body(server)
        control = Line(server.port)
        control.ask(CANCEL)
        time.sleep(0.3)  # past the lead, and every late step
        session.counters = parse_counters(control.ask("I!!"))
        control.close()
    except Exception as error:  # one design failing must not hide the other's figures
        session.error = f"{type(error).__name__}: {error}"
    finally:
        session.record = stop_server(server)
        session.warnings = server.warnings()
    return session
