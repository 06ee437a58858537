"""``halfstep play`` against ``halfstep serve``: live counters against simulate's.

A live server (the simulated robot, its default step clock, a process of its
own) is started fresh; the script turns the base at full speed (1 ms per
half-step) and reads the counters every 50 ms for 2 s, then stops. Each live
``I!!`` counter minus simulate's, in half-steps, is how much later (positive)
or earlier the ``I!!`` took effect than the move, relative to their script
times, in ms: what a user sees between ``halfstep play`` and ``halfstep
simulate`` of one script. Runs ``RUNS`` times; nothing is asserted
(docs/teach.md, "How close live and simulated are").
"""

from __future__ import annotations

import io
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

from bench import heading
from halfstep.cli.play import Progress, play_live
from halfstep.cli.simulate import read_script, run_script
from halfstep.client import Client
from halfstep.protocol.arm import DEFAULT_ARM

RUNS = 10
POLLS = 40
_STARTED = re.compile(r"serving on (\S+):(\d+), web panel")


def _script() -> list[str]:
    lines = ["0 C!W!0,R,U,0,1"]
    lines += [f"{k * 0.05:.2f} I!!" for k in range(1, POLLS + 1)]
    lines.append(f"{POLLS * 0.05 + 0.01:.2f} C!W!A,N,H,0,1")
    return lines


def _base(reply_line: str) -> int:
    return int(reply_line.split(" 0:", 1)[1].split(" ", 1)[0])


def main() -> None:
    heading(f"play: live counters against simulate's ({RUNS} runs of {POLLS} polls)")
    script = read_script(_script(), "bench")
    simulated = io.StringIO()
    run_script(script, DEFAULT_ARM, simulated.write)
    expected = [_base(line) for line in simulated.getvalue().splitlines() if " 0:" in line]
    log = Path("/tmp") / f"bench-play-{time.monotonic_ns()}.log"
    with open(log, "wb") as out:
        server = subprocess.Popen(
            [sys.executable, "-m", "halfstep", "serve", "--port", "0", "--no-http"],
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    try:
        while (match := _STARTED.search(log.read_text())) is None:
            if server.poll() is not None:
                raise SystemExit(f"serve exited: {log.read_text()}")
            time.sleep(0.05)
        port = int(match.group(2))
        differences: list[int] = []
        for _ in range(RUNS):
            out_text = io.StringIO()
            with Client("127.0.0.1", port) as client:
                client.send("C!!")  # each run from 0, as simulate starts
                play_live(script, client, out_text, Progress(None, 0, 0))
            live = [_base(line) for line in out_text.getvalue().splitlines() if " 0:" in line]
            differences += [a - b for a, b in zip(live, expected, strict=True)]
    finally:
        server.terminate()
        server.wait(15)
        log.unlink(missing_ok=True)
    ordered = sorted(differences)
    p99 = ordered[min(len(ordered) - 1, round(0.99 * len(ordered)))]
    print(f"  I!! readings: {len(differences)}; live minus simulated, half-steps (= ms here):")
    print(
        f"  median {statistics.median(differences):+.1f}   min {ordered[0]:+d}   "
        f"99th percentile {p99:+d}   max {ordered[-1]:+d}   "
        f"largest |difference| {max(abs(d) for d in differences)}"
    )


if __name__ == "__main__":
    main()
