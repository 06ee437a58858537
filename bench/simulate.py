"""``halfstep simulate`` of a 100,000-line script: target under 2 s.

The script (bench/mixes.py) is the realistic command mix with times rising by
0 to 250 ms a line, a comment now and then. Timed three ways: ``run_script``
in-process on lines already read (parse, engine and reply formatting), the
reading and checking of the script (``read_script``), and the whole command as
a user runs it, ``halfstep simulate FILE > /dev/null``, in a subprocess
(interpreter start-up and imports included).
"""

from __future__ import annotations

import io
import subprocess
import sys
import tempfile
from pathlib import Path

from bench import heading, measure, measure_each, ratio_row, row
from bench.mixes import script
from halfstep.cli.simulate import read_script, run_script
from halfstep.protocol.arm import DEFAULT_ARM

LINES = 100_000
REPEAT = 3
TARGET_NS = 2_000_000_000


def _halfstep() -> list[str]:
    """The installed ``halfstep`` beside this interpreter, else ``-m halfstep``."""
    exe = Path(sys.executable).with_name("halfstep")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "halfstep"]


def main() -> None:
    heading(f"simulate: a {LINES:,}-line script (target: under 2 s)")
    text = list(script(LINES))
    lines = read_script(text, "bench")
    print(f"  {len(lines):,} commands over {lines[-1].t_ns / 1e9:,.0f} s of virtual time")

    def run() -> None:
        run_script(lines, DEFAULT_ARM, io.StringIO().write)

    read = measure(lambda: read_script(text, "bench"), 1, REPEAT)
    in_process = measure(run, 1, REPEAT)
    print(row("read_script (check every line)", read, "script"))
    print(row("run_script (parse, engine, replies)", in_process, "script"))
    print(ratio_row("read + run / 2 s", (read.median + in_process.median) / TARGET_NS, "<= 1"))

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "script.txt"
        path.write_text("\n".join(text) + "\n", encoding="utf-8")
        command = [*_halfstep(), "simulate", str(path)]
        startup = [*_halfstep(), "--help"]

        def whole() -> None:
            subprocess.run(command, stdout=subprocess.DEVNULL, check=True)

        def bare() -> None:
            subprocess.run(startup, stdout=subprocess.DEVNULL, check=True)

        total = measure_each(whole, lambda: None, REPEAT)
        start = measure_each(bare, lambda: None, REPEAT)
    print(row("halfstep simulate FILE > /dev/null", total, "run"))
    print(row("halfstep --help (start-up alone)", start, "run"))
    print(ratio_row("whole command / 2 s", total.median / TARGET_NS, "<= 1"))


if __name__ == "__main__":
    main()
