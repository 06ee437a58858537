"""halfstep's AVR firmware in simavr: step time error, six motors' fastest rate, wire bytes.

Needs avr-gcc and simavr (``make avr``); without them each row says why it
is skipped. Everything is measured in simulated cycles of a 16 MHz
ATmega2560, exactly, so the figures do not depend on the host's load.

Rows (docs/performance.md, "The AVR firmware"):

1. Step time error at a constant rate: each step's cycle against its tick
   (the plan), less the fixed offset of a lone step; one motor at 1 kHz, then
   six motors at six different constant rates at once.
2. The fastest rate for six motors stepping together: the interval (ticks)
   at which every step of all six still lands within 100 us of its tick.
3. The wire: bytes a run takes (one block a run, as the driver sends), and
   the runs a second the link carries at 250000 and 1000000 baud.
4. Step time error with ramps: a ramp from rest fitted as the driver fits
   it (``engine.ramp_fit``, max_error_us = 25) and run in simavr: each coil
   write's cycle against its command's tick, and each tick against the exact
   step time (never later; at most 25 us earlier).
5. Bytes a ramped run takes: its queue_runs, their bytes (one block each, as
   the driver sends them) and their time on the wire, and the host's CPU to
   fit them, for ramps of 1,000 and 10,000 steps.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

from bench import heading

if TYPE_CHECKING:
    from halfstep.robots.klipper.codec import MessageFormat

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

CYCLES_MS = 16_000


def _skip(why: str) -> None:
    print(f"  skipped: {why}")


def _elf(directory: Path, min_interval: int | None = None) -> Path:
    from halfstep.robots.avr import firmware

    if min_interval is None:
        return firmware.build(directory)
    src = firmware.sources()
    elf = directory / f"halfstep-min{min_interval}.elf"
    subprocess.run(
        [
            firmware.tool("avr-gcc"),
            "-mmcu=atmega2560",
            "-O2",
            "-std=gnu99",
            f"-DMIN_INTERVAL={min_interval}",
            "-o",
            str(elf),
            str(src / "halfstep.c"),
            str(src / "motors.c"),
        ],
        check=True,
        timeout=120,
    )
    return elf


def _origin(sim) -> int:  # type: ignore[no-untyped-def]
    tick = sim.clock() + 5 * CYCLES_MS
    sim.send("queue_run", motor=0, clock=tick, interval=3200, count=1, add=0, flags=1)
    sim.run_to(sim.cycle + 20 * CYCLES_MS)
    ((cycle, _),) = sim.steps(0)
    return cycle - tick  # type: ignore[no-any-return]


def _offsets(sim, plans, base: int, skip_first: bool, strict: bool = True) -> list[list[int]]:  # type: ignore[no-untyped-def]
    result = []
    for motor, (first, interval, count) in enumerate(plans):
        made = sim.steps(motor)
        if skip_first and motor == 0:
            made = made[1:]
        offsets = [cycle - (first + k * interval) - base for k, (cycle, _) in enumerate(made)]
        assert len(offsets) == count or not strict, f"motor {motor}: {len(offsets)} of {count}"
        result.append(offsets)
    return result


def step_error(directory: Path) -> None:
    from firmware.sim import Built, SimMcu
    from halfstep.robots.avr import firmware

    built = Built(_elf(directory), firmware.build_harness(directory))
    run_dir = directory / "one"
    run_dir.mkdir()
    sim = SimMcu(built, run_dir)
    try:
        base = _origin(sim)
        tick = sim.clock() + 10 * CYCLES_MS
        sim.send("queue_run", motor=0, clock=tick, interval=CYCLES_MS, count=500, add=0, flags=1)
        sim.run_to(sim.cycle + 520 * CYCLES_MS)
        (one,) = _offsets(sim, [(tick, CYCLES_MS, 500)], base, skip_first=True)
    finally:
        sim.close()
    spread = max(one) - min(one)
    exact = sum(1 for x in one if x == one[0])
    print(
        f"  one motor, 1 kHz, 500 steps:  {exact} of 500 at the same offset; spread "
        f"{spread} cycles ({spread / 16:.2f} us), offset {min(one)}..{max(one)} cycles"
    )
    run_dir = directory / "six"
    run_dir.mkdir()
    sim = SimMcu(built, run_dir)
    try:
        base = _origin(sim)
        start = sim.clock() + 10 * CYCLES_MS
        plans = []
        for motor in range(6):
            interval = 16_000 + 1_111 * motor  # 1 kHz down to 742 Hz: they meet now and then
            plans.append((start + 97 * motor, interval, 200))
            sim.send(
                "queue_run",
                motor=motor,
                clock=start + 97 * motor,
                interval=interval,
                count=200,
                add=0,
                flags=motor % 2,
            )
        sim.run_to(sim.cycle + 320 * CYCLES_MS)
        six = _offsets(sim, plans, base, skip_first=True)
    finally:
        sim.close()
    for motor, offsets in enumerate(six):
        spread = max(offsets) - min(offsets)
        print(
            f"  six motors at once, motor {motor}:  spread {spread:4d} cycles "
            f"({spread / 16:5.2f} us), latest {max(offsets):4d} cycles after its tick"
        )


def fastest(directory: Path) -> None:
    from firmware.sim import Built, SimMcu
    from halfstep.robots.avr import firmware

    harness = firmware.build_harness(directory)
    elf = _elf(directory, min_interval=400)
    for interval in (1200, 1600, 2000, 2400, 2800, 3200):
        run_dir = directory / f"fast{interval}"
        run_dir.mkdir()
        sim = SimMcu(Built(elf, harness), run_dir)
        try:
            base = _origin(sim)
            start = sim.clock() + 10 * CYCLES_MS
            count = 300
            for motor in range(6):
                sim.send(
                    "queue_run",
                    motor=motor,
                    clock=start,
                    interval=interval,
                    count=count,
                    add=0,
                    flags=1,
                )
            sim.run_to(sim.cycle + 10 * CYCLES_MS + count * interval + 20 * CYCLES_MS)
            offsets = _offsets(
                sim, [(start, interval, count)] * 6, base, skip_first=True, strict=False
            )
        finally:
            sim.close()
        worst = max(max(o) for o in offsets)
        made = sum(len(o) for o in offsets)
        verdict = "on time" if worst < 1600 and made == 6 * count else "falls behind"
        rate = 16_000_000 // interval
        print(
            f"  six motors every {interval} ticks ({rate} half-steps/s each, {6 * rate} in all): "
            f"latest {worst} cycles ({worst / 16:.0f} us): {verdict}"
        )


def _queue_run() -> MessageFormat:
    """queue_run's format and id, as the firmware's dictionary gives them."""
    from halfstep.robots.klipper.codec import MessageFormat

    source = (ROOT / "firmware" / "avr" / "halfstep.c").read_text()
    match = re.search(r'\\"(queue_run [^\\]*)\\":(\d+)', source)
    assert match is not None, "queue_run is not in firmware/avr/halfstep.c"
    return MessageFormat.parse(int(match.group(2)), match.group(1))


def wire() -> None:
    from halfstep.robots.klipper.codec import BLOCK_MIN, encode_message

    queue_run = _queue_run()
    kinds = [
        ("a lone step (count 1)", 1, 0, 1),
        ("a 1 kHz run's chunk of 250 steps", 16_000, 16_000, 250),
        ("a 5 kHz chunk of 65535 steps", 3200, 3200, 65535),
    ]
    for label, _, interval, count in kinds:
        body = len(
            encode_message(
                queue_run,
                motor=5,
                clock=3_000_000_000,
                interval=interval,
                count=count,
                add=0,
                flags=1,
            )
        )
        block = body + BLOCK_MIN
        print(
            f"  {label:<36} {body:2d} bytes, {block:2d} in a block of its own: "
            f"{250_000 // 10 // block:5d} runs/s at 250000 baud, "
            f"{1_000_000 // 10 // block:5d} at 1000000"
        )


RAMPS = [  # (label, steps, interval ns, accel half-steps/s^2)
    ("28BYJ-48: A = 2,000 to 1 kHz, 1,000 steps", 1000, 1_000_000, 2000),
    ("A = 20,000 to 4 kHz, 1,000 steps", 1000, 250_000, 20_000),
    ("A = 20,000 to 4 kHz, 10,000 steps", 10_000, 250_000, 20_000),
    ("A = 2,000 to 1 kHz, 10,000 steps", 10_000, 1_000_000, 2000),
]


def ramp_error(directory: Path) -> None:
    from firmware.ramps import command_ticks, feed, ramp_commands
    from firmware.sim import Built, SimMcu
    from halfstep.robots.avr import firmware

    built = Built(_elf(directory), firmware.build_harness(directory))
    for n, (label, count, interval_ns, accel) in enumerate(RAMPS[:2]):
        run_dir = directory / f"ramp{n}"
        run_dir.mkdir()
        sim = SimMcu(built, run_dir)
        try:
            base = _origin(sim)
            start = sim.clock() + 20 * CYCLES_MS
            motion, clock, commands = ramp_commands(0, start, count, interval_ns, accel, 25_000)
            end_ms = (motion.end_ns or 0) // 1_000_000
            feed(sim, 0, commands, start + (end_ms + 20) * CYCLES_MS)
            made = sim.steps(0)[1:]
        finally:
            sim.close()
        ticks = [t for c in commands for t in command_ticks(c)]
        assert len(made) == len(ticks) == count, f"{len(made)} steps of {count}"
        offsets = [cycle - tick - base for (cycle, _), tick in zip(made, ticks, strict=True)]
        exact = sum(abs(o) <= 1 for o in offsets)
        early = [
            (clock.scaled(motion.time_of_step(k)) - tick * clock.scale) / clock.scale
            for k, tick in enumerate(ticks, start=1)
        ]
        assert min(early) >= 0, "a step late"
        print(
            f"  {label}: {len(commands)} queue_runs; coil write vs its command's tick: "
            f"{exact} of {count} within 1 cycle, worst {max(offsets)} cycles "
            f"({max(offsets) / 16:.1f} us: a serial interrupt in the way); tick vs exact "
            f"time: 0 late, at most {max(early) / 16:.1f} us early, "
            f"mean {sum(early) / count / 16:.1f} us"
        )


def ramp_bytes() -> None:
    import time

    from halfstep.engine.ramp import accel_per_ns2, at_rest, move
    from halfstep.engine.ramp_fit import TickClock, queue_steps
    from halfstep.robots.klipper.codec import BLOCK_MIN, encode_message

    queue_run = _queue_run()
    for label, count, interval_ns, accel in RAMPS:
        (motion,) = move(at_rest(0), 1, count, interval_ns, accel_per_ns2(accel))
        clock = TickClock(0, 0, 16_000_000)
        began = time.perf_counter()
        segments = list(queue_steps(motion, clock, previous_tick=0, previous_ns=0))
        cpu_ms = (time.perf_counter() - began) * 1000
        size = 0
        previous = 0
        for segment in segments:
            single = segment.count == 1
            size += BLOCK_MIN + len(
                encode_message(
                    queue_run,
                    motor=5,
                    clock=(previous + segment.interval) % (1 << 32) + 3_000_000_000,
                    interval=0 if single else segment.interval + segment.add,
                    count=segment.count,
                    add=0 if single else segment.add,
                    flags=1,
                )
            )
            previous = segment.last_tick(previous)
        singles = sum(s.count == 1 for s in segments)
        print(
            f"  {label}: {len(segments)} queue_runs ({singles} of one step), {size} bytes, "
            f"{size * 10 / 250:.0f} ms of the wire at 250000 baud ({size * 10 / 1000:.0f} at "
            f"1000000) over a {(motion.end_ns or 0) / 1e9:.2f} s move; fit {cpu_ms:.1f} ms of CPU"
        )


def main() -> None:
    heading("The AVR firmware in simavr (bench/firmware.py)")
    missing = [t for t in ("avr-gcc", "gcc") if shutil.which(t) is None]
    if missing or not Path("/usr/include/simavr/sim_avr.h").is_file():
        _skip("avr-gcc or simavr is not installed (make avr)")
        return
    with tempfile.TemporaryDirectory(prefix="halfstep-bench-avr-") as folder:
        directory = Path(folder)
        print("1. step time error at a constant rate (cycles of 62.5 ns)")
        step_error(directory)
        print("2. the fastest rate, six motors stepping together")
        fastest(directory)
        print("4. step time error with ramps (max_error_us = 25)")
        ramp_error(directory)
    print("3. the wire: a queue_run")
    wire()
    print("5. the wire: a ramped run (one block a queue_run, as the driver sends)")
    ramp_bytes()


if __name__ == "__main__":
    main()
