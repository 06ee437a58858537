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
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from bench import heading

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
    sim.send("queue_run", motor=0, clock=tick, interval=3200, count=1, add=0, dir=1)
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
        sim.send("queue_run", motor=0, clock=tick, interval=CYCLES_MS, count=500, add=0, dir=1)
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
                dir=motor % 2,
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
                    dir=1,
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


def wire() -> None:
    from halfstep.robots.klipper.codec import BLOCK_MIN, MessageFormat, encode_message

    source = (ROOT / "firmware" / "avr" / "halfstep.c").read_text()
    # The format and id as the firmware's dictionary gives them.
    match = re.search(r'\\"(queue_run [^\\]*)\\":(\d+)', source)
    assert match is not None, "queue_run is not in firmware/avr/halfstep.c"
    queue_run = MessageFormat.parse(int(match.group(2)), match.group(1))
    kinds = [
        ("a lone step (count 1)", 1, 3200, 1),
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
                dir=1,
            )
        )
        block = body + BLOCK_MIN
        print(
            f"  {label:<36} {body:2d} bytes, {block:2d} in a block of its own: "
            f"{250_000 // 10 // block:5d} runs/s at 250000 baud, "
            f"{1_000_000 // 10 // block:5d} at 1000000"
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
    print("3. the wire: a queue_run")
    wire()


if __name__ == "__main__":
    main()
