"""Benchmarks of halfstep's pure core (docs/performance.md).

Each module measures one thing and prints its figures beside a baseline
measured in the same run, so the ratios mean something on any machine. They do
not assert timings: ``make bench`` (``python -m bench``) runs them all, and each
runs alone as ``python -m bench.<name>``.
"""

from __future__ import annotations

import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Timing:
    """Nanoseconds per operation over several repetitions."""

    samples: tuple[float, ...]

    @property
    def best(self) -> float:
        return min(self.samples)

    @property
    def median(self) -> float:
        return statistics.median(self.samples)


def measure(batch: Callable[[], object], ops: int, repeat: int = 7) -> Timing:
    """Run ``batch`` (which does ``ops`` operations) ``repeat`` times.

    Each repetition is timed with ``perf_counter_ns``; the result is the time
    per operation of every repetition.
    """
    samples = []
    for _ in range(repeat):
        start = time.perf_counter_ns()
        batch()
        samples.append((time.perf_counter_ns() - start) / ops)
    return Timing(tuple(samples))


def measure_with_cpu(batch: Callable[[], object], repeat: int) -> tuple[Timing, Timing]:
    """Wall-clock and CPU time of each of ``repeat`` runs of ``batch``."""
    wall = []
    cpu = []
    for _ in range(repeat):
        cpu_start = time.process_time_ns()
        start = time.perf_counter_ns()
        batch()
        wall.append(float(time.perf_counter_ns() - start))
        cpu.append(float(time.process_time_ns() - cpu_start))
    return Timing(tuple(wall)), Timing(tuple(cpu))


def run_child(command: list[str], repeat: int) -> tuple[Timing, Timing]:
    """Wall-clock and CPU time (user + system) of each of ``repeat`` runs of ``command``."""
    wall = []
    cpu = []
    for _ in range(repeat):
        start = time.perf_counter_ns()
        child = subprocess.Popen(command, stdout=subprocess.DEVNULL)
        _, status, usage = os.wait4(child.pid, 0)
        wall.append(float(time.perf_counter_ns() - start))
        child.returncode = os.waitstatus_to_exitcode(status)
        if child.returncode != 0:
            raise subprocess.CalledProcessError(child.returncode, command)
        cpu.append((usage.ru_utime + usage.ru_stime) * 1e9)
    return Timing(tuple(wall)), Timing(tuple(cpu))


def measure_each(run: Callable[[], None], setup: Callable[[], object], repeat: int) -> Timing:
    """Time ``run`` alone, ``repeat`` times, calling ``setup`` untimed before each."""
    samples = []
    for _ in range(repeat):
        setup()
        start = time.perf_counter_ns()
        run()
        samples.append(float(time.perf_counter_ns() - start))
    return Timing(tuple(samples))


def count_calls(run: Callable[[], object]) -> int:
    """How many functions (Python and built-in) ``run`` calls: work, free of noise."""
    calls = 0

    def profile(frame: object, event: str, arg: object) -> None:
        nonlocal calls
        if event in ("call", "c_call"):
            calls += 1

    sys.setprofile(profile)
    try:
        run()
    finally:
        sys.setprofile(None)
    return calls - 1  # the call that turns profiling off


def human_ns(ns: float) -> str:
    """A duration in the unit that reads best."""
    if ns < 1_000:
        return f"{ns:.0f} ns"
    if ns < 1_000_000:
        return f"{ns / 1_000:.2f} us"
    if ns < 1_000_000_000:
        return f"{ns / 1_000_000:.2f} ms"
    return f"{ns / 1_000_000_000:.3f} s"


def row(label: str, timing: Timing, per: str = "op") -> str:
    return (
        f"  {label:<44} best {human_ns(timing.best):>10}/{per}"
        f"   median {human_ns(timing.median):>10}/{per}"
    )


def ratio_row(label: str, ratio: float, target: str = "") -> str:
    suffix = f"   ({target})" if target else ""
    return f"  {label:<44} {ratio:10.2f}x{suffix}"


def heading(title: str) -> None:
    print()
    print(title)
    print("-" * len(title))


def machine() -> str:
    """The machine the figures come from, and how busy it is, for the report."""
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    return (
        f"{os.cpu_count()} CPUs, {platform.machine()}, "
        f"Python {platform.python_version()} ({sys.implementation.name}); load average {load}"
    )
