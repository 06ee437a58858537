"""``python -m bench`` (``make bench``): every benchmark, one after the other.

``python -m bench --quick`` (under 2 minutes): the real-time benchmarks in
their short form (``bench.realtime --quick``, still beside the baseline) and
``bench.gpio``; the pure-core benchmarks (``bench.parse``, ``bench.simulate``,
``bench.engine``, ``bench.ramp``, about 90 s together) have no short form and run only in the
full mode.
"""

from __future__ import annotations

import argparse
import importlib
import time

from bench import machine

MODULES = (
    "bench.parse",
    "bench.simulate",
    "bench.engine",
    "bench.ramp",  # the ramp core, not yet wired into the Session
    "bench.limits",  # soft limits: the check per line
    "bench.gpio",
    "bench.realtime",
    "bench.serve_path",  # the TCP serve path in process: CPU a pipelined I!!
    "bench.play",
    "bench.mqtt",  # Debian's mosquitto (make mosquitto); skipped without it
    "bench.klipper",  # opt-in rows: HALFSTEP_KLIPPER_MCU names a klipper.elf
    "bench.klipper_ramp",  # the klipper driver's ramps as queue_step with add (pure)
    "bench.firmware",  # our AVR firmware in simavr (make avr); skipped without it
)
QUICK = ("bench.gpio", "bench.realtime")


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="the short form, under 2 minutes")
    args = parser.parse_args()
    print(f"halfstep benchmarks on {machine()}")
    start = time.perf_counter_ns()
    for name in QUICK if args.quick else MODULES:
        module = importlib.import_module(name)
        if name == "bench.realtime":
            module.main(["--quick"] if args.quick else [])
        else:
            module.main()
    print(f"\nall benchmarks: {(time.perf_counter_ns() - start) / 1e9:.1f} s")


if __name__ == "__main__":
    main()
