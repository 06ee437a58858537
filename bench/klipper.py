"""The klipper driver against Klipper's own firmware: timing, counts, stops, CPU, dead man.

Opt-in: ``HALFSTEP_KLIPPER_MCU`` names a ``klipper.elf`` built for Klipper's
Linux MCU (docs/klipper.md, "Testing against the real firmware"); without it
(or without a C compiler for the gpiochip shim) every row says why it is
skipped. The firmware runs unmodified on the shim (tests/shim), which logs
each STEP and DIR edge with a CLOCK_MONOTONIC stamp, the host's time line.

Rows (docs/performance.md, "The klipper driver"):

1. Step time error, six motors: edges against their exact times, through the
   driver, beside the fixture's floor, the same firmware fed by a bare script
   (one hand-made ``queue_step`` per motor, no driver logic).
2. Counts and directions the driver reports against the edges on the lines,
   over random bounded runs, cuts ahead of time, late cuts and STOP ALL.
3. A cancel (a cut one lead after the line's arrival) and a STOP ALL: the
   last edge after the line's arrival.
4. Host CPU for six motors at 1 kHz, in the step process's loop.
5. The dead man's switch: the host killed with SIGKILL; the last edge after
   the kill, against the timeout.
"""

from __future__ import annotations

import contextlib
import os
import random
import select
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from bench import heading

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

MS = 1_000_000
US = 1_000


def _skip(why: str) -> None:
    print(f"  skipped: {why}")


def _setup(directory: Path) -> tuple[Path, Path] | None:
    elf = os.environ.get("HALFSTEP_KLIPPER_MCU")
    if not elf or not os.access(elf, os.X_OK):
        _skip("HALFSTEP_KLIPPER_MCU does not name a klipper.elf built for Klipper's Linux MCU")
        return None
    import shutil

    compiler = shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        _skip("no C compiler to build the gpiochip shim")
        return None
    shim = directory / "shim.so"
    source = ROOT / "tests" / "shim" / "gpiochip_shim.c"
    subprocess.run(
        [compiler, "-shared", "-fPIC", "-O2", "-o", str(shim), str(source), "-ldl", "-lpthread"],
        check=True,
    )
    return Path(elf), shim


class Firmware:
    """klipper.elf on the shim, serving a pty."""

    def __init__(self, elf: Path, shim: Path, directory: Path, name: str) -> None:
        self.port = directory / f"{name}.pty"
        self.log = directory / f"{name}.log"
        env = dict(os.environ, LD_PRELOAD=str(shim), HALFSTEP_SHIM_LOG=str(self.log))
        command = [str(elf), "-I", str(self.port)]
        if os.geteuid() == 0:
            command.insert(1, "-r")
        self.process = subprocess.Popen(
            command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        deadline = time.monotonic() + 10
        while not self.port.exists():
            if time.monotonic() > deadline or self.process.poll() is not None:
                raise RuntimeError("klipper.elf did not start")
            time.sleep(0.02)

    def edges(self, motor: int) -> list[tuple[int, int]]:
        return self.all_edges()[motor]

    def all_edges(self) -> list[list[tuple[int, int]]]:
        """Each motor's STEP edges (time, DIR), read from the log once."""
        from shim.shim import read_log, steps

        changes = read_log(self.log)
        return [steps(changes, 2 * motor + 2, 2 * motor + 3) for motor in range(6)]

    def close(self) -> None:
        self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(5)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(5)


def _robot(port: Path, **settings: int) -> object:
    from halfstep.config.klipper import KlipperSettings
    from halfstep.robots.klipper.driver import KlipperRobot
    from robots.klipper.real_mcu import motors

    robot = KlipperRobot(KlipperSettings(str(port), motors=motors(), **settings))  # type: ignore[arg-type]
    robot.open()
    return robot


def _loop(robot, seconds: float, done: list, on_tick: Callable[[int], None] | None = None) -> None:  # type: ignore[no-untyped-def]
    """The step process's loop: select on the robot's fds until its next wake, poll."""
    end = time.monotonic_ns() + int(seconds * 1e9)
    fds = list(robot.fds())
    while (now := time.monotonic_ns()) < end:
        done += robot.poll(now)
        if on_tick is not None:
            on_tick(now)
        wake = robot.next_wake_ns()
        timeout = 0.1 if wake is None else max(0.0, min(0.1, (wake - time.monotonic_ns()) / 1e9))
        select.select(fds, [], [], timeout)


def _percentiles(errors: list[int]) -> str:
    errors = sorted(abs(e) for e in errors)
    p50 = errors[len(errors) // 2]
    p99 = errors[min(len(errors) - 1, int(len(errors) * 0.99))]
    return f"p50 {p50 / 1000:7.1f} us   p99 {p99 / 1000:7.1f} us   max {errors[-1] / 1000:7.1f} us"


# -- 1. timing -----------------------------------------------------------------

STEPS = 2000


def _runs(now: int) -> list:  # type: ignore[type-arg]
    from halfstep.engine.plan import Run
    from halfstep.protocol.model import Motor

    return [
        Run(n + 1, Motor(n), 1 if n % 2 else -1, now + 50 * MS, (1000 + 37 * n) * US, STEPS)
        for n in range(6)
    ]


def _errors(firmware: Firmware, runs: list) -> list[int]:  # type: ignore[type-arg]
    errors = []
    edges = firmware.all_edges()
    for n, run in enumerate(runs):
        made = edges[n]
        errors += [t - run.step_ns(k + 1) for k, (t, _) in enumerate(made)]
    return errors


@contextlib.contextmanager
def _six_runs(elf: Path, shim: Path, directory: Path, name: str) -> Iterator[Any]:
    """A fresh firmware, a driver on it, the six runs to make from now; yields
    ``(robot, now, runs, errors)``, ``errors()`` being each step's error once made."""
    firmware = Firmware(elf, shim, directory, name)
    try:
        robot = _robot(firmware.port)
        now = time.monotonic_ns()
        runs = _runs(now)
        yield robot, now, runs, lambda: _errors(firmware, runs)
    finally:
        firmware.close()


def _bare(elf: Path, shim: Path, directory: Path, name: str) -> list[int]:
    """The fixture's floor: each motor's run as one hand-made queue_step, sent at once."""
    with _six_runs(elf, shim, directory, name) as (robot, now, runs, errors):
        sync = robot._ctx.sync  # type: ignore[attr-defined]
        send = robot._send  # type: ignore[attr-defined]
        for n, run in enumerate(runs):
            axis = robot._axes[n]  # type: ignore[attr-defined]
            axis.feed.arm(now)
            ticks = round(run.interval_ns * sync.rate)
            first = round(sync.tick_at(run.first_ns))
            send("reset_step_clock", oid=axis.feed.oid, clock=(first - ticks) % (1 << 32))
            send("set_next_step_dir", oid=axis.feed.oid, dir=1 if run.direction > 0 else 0)
            send("queue_step", oid=axis.feed.oid, interval=ticks, count=STEPS, add=0)
        deadline = now + 100 * MS

        def renew(t: int) -> None:
            nonlocal deadline
            if t > deadline:
                clock = int(sync.tick_at(t + 500 * MS)) % (1 << 32)
                for axis in robot._axes:  # type: ignore[attr-defined]
                    send("trsync_set_timeout", oid=axis.feed.trsync, clock=clock)
                deadline = t + 100 * MS

        robot._link.write(now)  # type: ignore[attr-defined]
        _loop(robot, 2.6, [], renew)
        robot.close()  # type: ignore[attr-defined]
        return errors()  # type: ignore[no-any-return]


def _driven(elf: Path, shim: Path, directory: Path, name: str) -> list[int]:
    from halfstep.engine.plan import RunStarted

    with _six_runs(elf, shim, directory, name) as (robot, now, runs, errors):
        done: list = []  # type: ignore[type-arg]
        done += robot.execute([RunStarted(r) for r in runs], now)
        _loop(robot, 2.6, done)
        robot.close()
        return errors()  # type: ignore[no-any-return]


def timing(elf: Path, shim: Path, directory: Path) -> None:
    print("1. step time error, 6 motors x 2000 steps at about 1 kHz (two runs each, alternated)")
    floor: list[int] = []
    errors: list[int] = []
    failures: list[str] = []
    for index in range(2):
        for name, run, into in (("bare", _bare, floor), ("driver", _driven, errors)):
            try:
                into.extend(run(elf, shim, directory, f"{name}{index}"))
            except Exception as error:  # the Linux MCU shuts itself down on a loaded machine
                failures.append(f"{name}: {error}")
    for failure in failures:
        print(f"  a run failed: {failure}")
    if not floor or not errors:
        return
    print(f"  {'bare script (the fixture floor)':<34} {len(floor):6} edges  {_percentiles(floor)}")
    print(f"  {'klipper driver':<34} {len(errors):6} edges  {_percentiles(errors)}")
    p99 = sorted(abs(e) for e in errors)[int(len(errors) * 0.99)]
    p99_floor = sorted(abs(e) for e in floor)[int(len(floor) * 0.99)]
    print(f"  {'p99 driver / p99 floor':<34} {p99 / max(1, p99_floor):10.2f} x   (target <= 1.1 x)")
    median = statistics.median(errors)
    print(f"  {'median signed error, driver':<34} {median / 1000:10.1f} us")


# -- 2, 3. counts and stops ------------------------------------------------------


def counts_and_stops(elf: Path, shim: Path, directory: Path, lead_ms: int = 5) -> None:
    from halfstep.engine.plan import Halt, Run, RunCut, RunStarted
    from halfstep.protocol.model import Motor

    print(
        "2. counts and directions against the lines; 3. cancel and STOP ALL to the last edge"
        f" (lead_ms = {lead_ms})"
    )
    rng = random.Random(13)
    firmware = Firmware(elf, shim, directory, f"counts{lead_ms}")
    mismatches = 0
    runs_total = 0
    cancel_tail: list[int] = []
    stop_tail: list[int] = []
    try:
        robot = _robot(firmware.port, lead_ns=lead_ms * MS)
        lead = robot.lead_ns  # type: ignore[attr-defined]
        next_id = 1
        expected = dict.fromkeys(range(6), 0)  # edges per motor the runs' ends add up to
        for _round in range(8):
            now = time.monotonic_ns()
            runs = []
            for n in range(6):
                count = rng.choice([None, rng.randint(1, 400)])
                direction = rng.choice([1, -1])
                interval = rng.randint(400, 2500) * US
                runs.append(Run(next_id, Motor(n), direction, now + 20 * MS, interval, count))
                next_id += 1
            done: list = []  # type: ignore[type-arg]
            done += robot.execute([RunStarted(r) for r in runs], now)  # type: ignore[attr-defined]
            _loop(robot, rng.uniform(0.1, 0.4), done)
            arrival = time.monotonic_ns()
            if _round % 2:
                changes = [Halt()]
            else:
                at = arrival + lead
                changes = []
                for run in runs[:3]:
                    changes.append(RunCut(run.run_id, run.motor, run.steps_until(at), at))
                late = arrival - 30 * MS
                for run in runs[3:]:
                    changes.append(RunCut(run.run_id, run.motor, run.steps_until(late), late))
            done += robot.execute(changes, arrival)  # type: ignore[attr-defined]
            _loop(robot, 0.15, done)
            if not _round % 2:  # the runs not cut end too
                done += robot.execute([Halt()], time.monotonic_ns())  # type: ignore[attr-defined]
                _loop(robot, 0.1, done)
            ends = {d.run_id: d for d in done}
            edges = firmware.all_edges()  # the host polls nothing meanwhile: keep it short
            for n, run in enumerate(runs):
                runs_total += 1
                end = ends.get(run.run_id)
                made = edges[n]
                if end is None:
                    mismatches += 1
                    continue
                expected[n] += end.steps
                if len(made) != expected[n]:
                    mismatches += 1
                    expected[n] = len(made)
                new = made[len(made) - end.steps :] if end.steps else []
                if any(d != (1 if run.direction > 0 else 0) for _, d in new):
                    mismatches += 1
                tail = made[-1][0] - arrival if made and end.steps else None
                if tail is not None:
                    if _round % 2:
                        stop_tail.append(tail)
                    elif not _round % 2 and n < 3:
                        cancel_tail.append(tail)
        robot.close()  # type: ignore[attr-defined]
    finally:
        firmware.close()
    print(
        f"  {'runs, counts or directions off':<34} {runs_total:6} runs   "
        f"{mismatches} off (target 0)"
    )
    if cancel_tail:
        print(
            f"  {'cancel: last edge after arrival':<34} max {max(cancel_tail) / MS:6.2f} ms  "
            f"(lead {lead / MS:g} ms; target <= 2 ms)"
        )
    if stop_tail:
        print(
            f"  {'STOP ALL: last edge after arrival':<34} max {max(stop_tail) / MS:6.2f} ms  "
            "(target <= 2 ms)"
        )


# -- 4. CPU ----------------------------------------------------------------------


def cpu(elf: Path, shim: Path, directory: Path) -> None:
    from halfstep.engine.plan import Run, RunStarted
    from halfstep.protocol.model import Motor

    print("4. host CPU, 6 motors x 1 kHz for 10 s, in the step process's loop")
    firmware = Firmware(elf, shim, directory, "cpu")
    try:
        robot = _robot(firmware.port)
        now = time.monotonic_ns()
        runs = [Run(n + 1, Motor(n), 1, now + 20 * MS, MS, None) for n in range(6)]
        done: list = []  # type: ignore[type-arg]
        done += robot.execute([RunStarted(r) for r in runs], now)  # type: ignore[attr-defined]
        start_cpu = time.process_time_ns()
        start = time.monotonic_ns()
        _loop(robot, 10.0, done)
        share = 100 * (time.process_time_ns() - start_cpu) / (time.monotonic_ns() - start)
        made = sum(len(e) for e in firmware.all_edges())
        robot.close()  # type: ignore[attr-defined]
    finally:
        firmware.close()
    print(f"  {'CPU of one core (host side)':<34} {share:8.2f} %   ({made} steps; target <= 5 %)")


# -- 5. dead man's switch ------------------------------------------------------------

_HOST = """
import sys, time
sys.path.insert(0, {tests!r})
from halfstep.engine.plan import Run
from halfstep.engine.plan import RunStarted
from halfstep.protocol.model import Motor
from halfstep.robots.klipper.driver import KlipperRobot
from halfstep.config.klipper import KlipperSettings
from robots.klipper.real_mcu import motors
robot = KlipperRobot(KlipperSettings({port!r}, motors=motors(), deadman_ns={deadman}))
robot.open()
now = time.monotonic_ns()
runs = [Run(n + 1, Motor(n), 1, now + 20_000_000, 1_000_000, None) for n in range(6)]
robot.execute([RunStarted(run) for run in runs], now)
print("moving", flush=True)
while True:
    robot.poll(time.monotonic_ns())
    time.sleep(0.002)
"""


def deadman(elf: Path, shim: Path, directory: Path) -> None:
    print("5. dead man's switch: the host killed with SIGKILL")
    firmware = Firmware(elf, shim, directory, "deadman")
    deadman_ns = 500 * MS
    try:
        script = _HOST.format(
            tests=str(ROOT / "tests"), port=str(firmware.port), deadman=deadman_ns
        )
        host = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
        assert host.stdout is not None
        host.stdout.readline()
        time.sleep(0.5)
        killed = time.monotonic_ns()
        host.send_signal(signal.SIGKILL)
        host.wait()
        time.sleep(deadman_ns / 1e9 + 0.5)
        last = max(e[-1][0] for e in firmware.all_edges())
    finally:
        firmware.close()
    print(
        f"  {'last edge after the kill':<34} {(last - killed) / MS:8.1f} ms  "
        f"(queue 250 ms, timeout {deadman_ns / MS:g} ms; target <= timeout + 10 ms)"
    )


def main() -> None:
    import logging

    logging.getLogger("halfstep").setLevel(logging.ERROR)  # late cuts are on purpose here
    heading("The klipper driver on Klipper's Linux MCU + gpiochip shim (opt-in)")
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        found = _setup(directory)
        if found is None:
            return
        elf, shim = found
        parts: list[Callable[[Path, Path, Path], None]] = [
            timing,
            counts_and_stops,
            lambda e, s, d: counts_and_stops(e, s, d, lead_ms=2),
            cpu,
            deadman,
        ]
        for part in parts:
            try:
                part(elf, shim, directory)
            except Exception as error:  # a bench row that fails says so, the rest run
                print(f"  failed: {type(error).__name__}: {error}")


if __name__ == "__main__":
    main()
