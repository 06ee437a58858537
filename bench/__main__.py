"""``python -m bench`` (``make bench``): every benchmark, one after the other."""

from __future__ import annotations

import importlib
import time

from bench import machine

MODULES = (
    "bench.parse",
    "bench.simulate",
    "bench.engine",
    "bench.gpio",
    "bench.realtime",
    "bench.play",
)


def main() -> None:
    print(f"halfstep benchmarks on {machine()}")
    start = time.perf_counter_ns()
    for name in MODULES:
        importlib.import_module(name).main()
    print(f"\nall benchmarks: {(time.perf_counter_ns() - start) / 1e9:.1f} s")


if __name__ == "__main__":
    main()
