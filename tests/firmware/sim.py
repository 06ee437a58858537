"""The firmware in simavr, in lockstep with a test (firmware/avr/sim/harness.c).

``SimMcu`` starts the harness on the built ELF with its UART on a pty and
speaks to the firmware with halfstep's Klipper codec and transport. Time is
the AVR's: the test says up to which cycle the firmware runs; the bytes it
wrote before enter the UART at the start of that run. Every change of a
motor's four coil lines is read back from the harness's log with its cycle.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import termios
import tty
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from halfstep.robots.avr import firmware
from halfstep.robots.klipper.codec import (
    IDENTIFY,
    Dictionary,
    Message,
    encode_message,
)
from halfstep.robots.klipper.transport import Transport

CLOCK = 16_000_000
MS = CLOCK // 1000  # cycles in a millisecond
PHASES = (0x1, 0x3, 0x2, 0x6, 0x4, 0xC, 0x8, 0x9)
# Motor n's coils: (port, shift) on the Mega (firmware/avr/board.h).
COILS = (("A", 0), ("A", 4), ("C", 0), ("C", 4), ("L", 0), ("L", 4))
INSTALL = "make avr (sudo apt-get install gcc-avr avr-libc binutils-avr simavr libsimavr-dev)"


@dataclass(frozen=True, slots=True)
class Built:
    elf: Path
    harness: Path


def build(directory: Path) -> Built:
    """The ELF and the harness, or a skip naming what to install."""
    missing = [name for name in ("avr-gcc", "avr-objcopy", "gcc") if shutil.which(name) is None]
    if missing or not Path("/usr/include/simavr/sim_avr.h").is_file():
        pytest.skip(f"the AVR toolchain or simavr is not installed; {INSTALL}")
    return Built(firmware.build(directory), firmware.build_harness(directory))


class SimMcu:
    """One run of the firmware in the harness, driven cycle by cycle."""

    def __init__(self, built: Built, directory: Path, harness_args: tuple[str, ...] = ()) -> None:
        self.pty = directory / "avr.pty"
        self.log = directory / "coils.log"
        self.errors_path = directory / "harness.err"
        self._errors = self.errors_path.open("w")
        self.process = subprocess.Popen(
            [
                str(built.harness),
                "--control",
                "--pty",
                str(self.pty),
                "--log",
                str(self.log),
                *harness_args,
                str(built.elf),
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._errors,
            text=True,
        )
        assert self.process.stdout is not None
        ready = ""
        while not ready.startswith("ready"):  # simavr says "Loaded ..." first
            ready = self.process.stdout.readline()
            if not ready:
                pytest.fail(f"the harness did not start: {self._stderr()}")
        self.fd = os.open(self.pty, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.fd, termios.TCSANOW)
        self.transport = Transport()
        self.cycle = 0
        self.written = 0
        self.read_bytes = 0
        self.messages: list[Message] = []
        self.dictionary = Dictionary.from_json(b"{}")
        self.run_to(5 * MS, send=False)  # reset and start-up (clearing 3 kB of RAM takes 1 ms)
        self.run_to(6 * MS)  # the transport's probe: it learns the sequence number
        assert self.transport.synced, "the firmware did not answer the probe"
        self.dictionary = self.identify()
        self.messages.clear()

    def _stderr(self) -> str:
        return self.errors_path.read_text()

    # -- the wire ------------------------------------------------------------

    def now_ns(self) -> int:
        return self.cycle * 1000 // 16

    def write(self, data: bytes) -> None:
        os.write(self.fd, data)
        self.written += len(data)

    def send(self, name: str, **values: int) -> None:
        """Queue one command (sent by the next ``run_to``)."""
        message = self.dictionary.command(name) if name != "identify" else IDENTIFY
        self.transport.queue(encode_message(message, **values))

    def run_to(self, cycle: int, *, send: bool = True) -> list[Message]:
        """Run the firmware up to ``cycle``, sending what is queued as the window
        allows (every 0.5 ms, as a host polls); the messages it sent."""
        messages = []
        while True:
            end = min(cycle, self.cycle + MS // 2) if send else cycle
            messages += self._slice(end, send)
            if self.cycle >= cycle:
                return messages

    def _slice(self, cycle: int, send: bool) -> list[Message]:
        out = self.transport.output(self.now_ns()) if send else b""
        if out:
            self.write(out)
        assert self.process.stdin is not None and self.process.stdout is not None
        self.process.stdin.write(f"run {cycle} {self.written}\n")
        self.process.stdin.flush()
        answer = self.process.stdout.readline().split()
        assert answer and answer[0] == "at", f"the harness: {answer} {self._stderr()}"
        self.cycle, sent = int(answer[1]), int(answer[2])
        data = bytearray()
        while self.read_bytes + len(data) < sent:
            try:
                data += os.read(self.fd, 4096)
            except BlockingIOError:
                os.sched_yield()
        self.read_bytes += len(data)
        payloads, urgent = self.transport.receive(bytes(data), self.now_ns())
        if urgent:
            self.write(urgent)
        messages = [m for p in payloads for m in self.dictionary.decode(p)]
        self.messages += messages
        return messages

    def set_pin(self, pin: str, level: int, cycle: int = 0) -> None:
        """Input ``pin`` (``"E4"``: port E, bit 4) reads ``level`` from ``cycle``
        on (at once if it is past): a switch the test presses or releases."""
        assert self.process.stdin is not None and self.process.stdout is not None
        self.process.stdin.write(f"pin {cycle} {pin} {level}\n")
        self.process.stdin.flush()
        answer = self.process.stdout.readline()
        assert answer.strip() == "ok", f"the harness: {answer} {self._stderr()}"

    def ask(self, name: str, wait: int = 2 * MS, **values: int) -> list[Message]:
        self.send(name, **values)
        return self.run_to(self.cycle + wait)

    def identify(self) -> Dictionary:
        data = bytearray()
        while True:
            self.send("identify", offset=len(data), count=40)
            answers = [m for m in self.run_to(self.cycle + 4 * MS) if m.name == "identify_response"]
            assert answers, "no identify_response"
            chunk = answers[-1].bytes("data")
            if not chunk:
                return Dictionary.from_json(bytes(data))
            data += chunk

    def clock(self) -> int:
        """The firmware's clock about now: its answer, and the wait for it since."""
        self.send("get_clock")
        asked = self.cycle
        for _ in range(5):  # the answer may wait behind others on the wire
            answers = [m for m in self.run_to(self.cycle + 2 * MS) if m.name == "clock"]
            if answers:  # made after it was asked: now is at most this far on
                return answers[-1].int("clock") + self.cycle - asked
        raise AssertionError("no answer to get_clock")

    def status(self, motor: int) -> Message:
        self.send("get_status", motor=motor)
        for _ in range(5):  # the answer may wait behind others on the wire
            answers = [m for m in self.run_to(self.cycle + 2 * MS) if m.name == "motor_status"]
            if answers:
                return answers[-1]
        raise AssertionError("no answer to get_status")

    def close(self) -> None:
        os.close(self.fd)
        if self.process.poll() is None:
            assert self.process.stdin is not None
            try:
                self.process.stdin.write("quit\n")
                self.process.stdin.flush()
            except BrokenPipeError:
                pass  # it has already ended
            try:
                self.process.wait(5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        for stream in (self.process.stdin, self.process.stdout):
            if stream is not None:
                stream.close()
        self._errors.close()

    # -- the coils -----------------------------------------------------------

    def coil_changes(self) -> dict[int, list[tuple[int, int]]]:
        """Each motor's coil patterns, in order: (cycle, IN1..IN4 as bits 0..3)."""
        last: dict[str, int] = {}
        changes: dict[int, list[tuple[int, int]]] = {m: [] for m in range(len(COILS))}
        for line in self.log.read_text().splitlines():
            if line.startswith("#"):
                continue
            cycle, port, value = line.split()
            byte = int(value, 16)
            before = last.get(port)
            last[port] = byte
            for motor, (name, shift) in enumerate(COILS):
                if name != port:
                    continue
                nibble = (byte >> shift) & 0xF
                if before is None or (before >> shift) & 0xF != nibble:
                    if before is None and nibble == 0:
                        continue  # the port's first write at start-up: coils off
                    changes[motor].append((int(cycle), nibble))
        return changes

    def steps(self, motor: int) -> list[tuple[int, int]]:
        """Motor's half-steps: (cycle, +1 or -1), from consecutive energized patterns."""
        made = []
        phase = 0  # at reset: coils off, the sequence at its first pattern
        for cycle, nibble in self.coil_changes()[motor]:
            if nibble == 0:
                continue  # released: the phase is kept
            index = PHASES.index(nibble)
            delta = (index - phase) % 8
            assert delta in (1, 7), f"motor {motor} jumped {phase}->{index} at {cycle}"
            made.append((cycle, 1 if delta == 1 else -1))
            phase = index
        return made


@pytest.fixture(scope="session")
def built(tmp_path_factory: pytest.TempPathFactory) -> Built:
    return build(tmp_path_factory.mktemp("avr-build"))


@pytest.fixture
def mcu(built: Built, tmp_path: Path) -> Iterator[SimMcu]:
    sim = SimMcu(built, tmp_path)
    try:
        yield sim
    finally:
        sim.close()
