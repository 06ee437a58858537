"""Start-up cost: ``halfstep --help``, ``simulate`` and ``check`` against bare Python.

Target: each within 0.1 s of ``python -c pass`` (the interpreter's own
start-up), both taken in the same run. A hyperfine-like loop: every command
is run ``REPEAT`` times, round-robin (the baseline, then each command, then
again), so that a busy spell of the machine falls on all of them alike; one
untimed warm-up round first fills the page cache and writes the bytecode
cache (``__pycache__``, which ``PYTHONDONTWRITEBYTECODE`` would prevent: it
is unset for the runs, as it is on a user's machine). Each run's wall-clock time
(``perf_counter_ns`` around spawn and ``wait4``) and CPU time (the child's
user + system, from ``wait4``) are kept; the median and the best are shown,
and the median's excess over the baseline's is what the target is about:
in CPU time, which is what the start costs; on a busy machine the wall-clock
median mostly measures the wait for a CPU (the figures show both).
The commands are the installed ``halfstep`` script, as a user types them,
reading their input from a file: ``simulate`` a three-line script, ``check``
one line.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench import Timing, heading, human_ns, machine

REPEAT = 31
TARGET_NS = 100_000_000  # over bare Python, median

# As on a user's machine, the bytecode is cached (the warm-up round writes
# it): without that every run compiles halfstep's sources anew.
_ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}

SIMULATE = "0 C!W!0,L,H,200,1\n0.1 I!!\n0.2005 I!!\n"
CHECK = "C!W!0,L,D,40,1\n"


def _halfstep() -> list[str]:
    """The installed ``halfstep`` beside this interpreter, else ``-m halfstep``."""
    exe = Path(sys.executable).with_name("halfstep")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "halfstep"]


def _run(command: list[str], stdin: Path | None) -> tuple[float, float]:
    """Wall-clock and CPU nanoseconds of one run of ``command``."""
    with open(stdin or os.devnull, "rb") as source:
        start = time.perf_counter_ns()
        child = subprocess.Popen(command, stdin=source, stdout=subprocess.DEVNULL, env=_ENV)
        _, status, usage = os.wait4(child.pid, 0)
        wall = time.perf_counter_ns() - start
    if os.waitstatus_to_exitcode(status) != 0:
        raise subprocess.CalledProcessError(os.waitstatus_to_exitcode(status), command)
    return float(wall), (usage.ru_utime + usage.ru_stime) * 1e9


def measure(
    commands: dict[str, tuple[list[str], Path | None]], repeat: int
) -> dict[str, tuple[Timing, Timing]]:
    """Each command ``repeat`` times, round-robin, after one warm-up round."""
    for command, stdin in commands.values():
        _run(command, stdin)
    wall: dict[str, list[float]] = {name: [] for name in commands}
    cpu: dict[str, list[float]] = {name: [] for name in commands}
    for _ in range(repeat):
        for name, (command, stdin) in commands.items():
            w, c = _run(command, stdin)
            wall[name].append(w)
            cpu[name].append(c)
    return {name: (Timing(tuple(wall[name])), Timing(tuple(cpu[name]))) for name in commands}


def main(repeat: int = REPEAT) -> None:
    heading(f"start-up against bare `python -c pass` (target: within 0.1 s), {repeat} runs each")
    halfstep = _halfstep()
    with tempfile.TemporaryDirectory() as folder:
        script = Path(folder) / "three.script"
        script.write_text(SIMULATE)
        lines = Path(folder) / "one.txt"
        lines.write_text(CHECK)
        commands = {
            "python -c pass": ([sys.executable, "-c", "pass"], None),
            "halfstep --help": ([*halfstep, "--help"], None),
            "halfstep simulate (3 lines)": ([*halfstep, "simulate"], script),
            "halfstep check (1 line)": ([*halfstep, "check"], lines),
            "halfstep serve --help": ([*halfstep, "serve", "--help"], None),
        }
        results = measure(commands, repeat)
    base_wall, base_cpu = results["python -c pass"]
    print(
        f"  {'command':<30} {'wall median':>12} {'best':>10} {'over bare':>10}"
        f" {'cpu median':>11} {'over bare':>10}"
    )
    for name, (wall, cpu) in results.items():
        over = wall.median - base_wall.median
        over_cpu = cpu.median - base_cpu.median
        verdict = ""
        if name not in {"python -c pass", "halfstep serve --help"}:
            verdict = "   met" if over_cpu < TARGET_NS else "   MISSED"
        print(
            f"  {name:<30} {human_ns(wall.median):>12} {human_ns(wall.best):>10}"
            f" {'' if name == 'python -c pass' else human_ns(over):>10}"
            f" {human_ns(cpu.median):>11}"
            f" {'' if name == 'python -c pass' else human_ns(over_cpu):>10}{verdict}"
        )


if __name__ == "__main__":
    print(f"halfstep start-up benchmark on {machine()}")
    main(int(sys.argv[1]) if len(sys.argv) > 1 else REPEAT)
