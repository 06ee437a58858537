"""The klipper driver's ramps: commands per ramp and the host CPU to fit them (issue 21).

A ramp of 1,000 and of 10,000 half-steps (a triangle toward 20,000
half-steps/s, so every step is on a ramp; A = 2,000 and 20,000
half-steps/s^2), and a NEMA 17 joint's trapezoid (2,000 half-steps at
A = 20,000 up to 4,000 a second), fitted the way the driver sends them
(``fitting.RampTicks``: one ``queue_step`` a call, the horizon moving on
by the 250 ms the MCU holds, topped up at three quarters) at
``max_error_us = 25``, on 16 and 72 MHz MCU clocks. Printed: the commands
(``reset_step_clock``, ``set_next_step_dir``, ``queue_step``), their bytes on
the wire (the MCU's message encoding, before block framing), the steps per
``queue_step``, and the host CPU (``time.process_time_ns``, best and median
of 5) for the whole ramp. Pure: no MCU.

    .venv/bin/python -m bench.klipper_ramp
"""

from __future__ import annotations

import time
from decimal import Decimal

from bench import heading, human_ns
from halfstep.engine import ramp
from halfstep.engine.plan import Run
from halfstep.engine.ramp_fit import TickClock
from halfstep.protocol.model import Motor
from halfstep.robots.klipper.codec import MessageFormat
from halfstep.robots.klipper.fitting import (
    QueueStep,
    RampTicks,
    ResetStepClock,
    SetNextStepDir,
    StepCommand,
    StepperQueue,
)

QUEUE_MS = 250
REFILL_AT = 0.75
REPEAT = 5
FORMATS = {
    QueueStep: MessageFormat.parse(-40, "queue_step oid=%c interval=%u count=%hu add=%hi"),
    ResetStepClock: MessageFormat.parse(-41, "reset_step_clock oid=%c clock=%u"),
    SetNextStepDir: MessageFormat.parse(-42, "set_next_step_dir oid=%c dir=%c"),
}


def _wire_bytes(command: StepCommand) -> int:
    out = bytearray()
    values: dict[str, int] = {"oid": 3}
    if isinstance(command, QueueStep):
        values |= {"interval": command.interval, "count": command.count, "add": command.add}
    elif isinstance(command, ResetStepClock):
        values["clock"] = command.clock % (1 << 32)
    else:
        values["dir"] = command.dir
    FORMATS[type(command)].encode(out, values)
    return len(out)


def _send_all(run: Run, freq: int) -> list[StepCommand]:
    """Every command for ``run``, as the driver's refills send them."""
    clock = TickClock(0, 1 << 31, freq)
    ticks = RampTicks(run, clock, 25_000)
    stepper = StepperQueue()
    commands: list[StepCommand] = []
    per_ms = freq / 1000
    now_ms = 0.0
    while ticks.queued < (run.count or 0):
        horizon = clock.origin_tick + (now_ms + QUEUE_MS) * per_ms
        while more := ticks.fit_next(stepper, dir_value=1, limit=run.count, horizon=horizon):
            commands += more
        now_ms += QUEUE_MS * (1 - REFILL_AT)
    return commands


def _case(steps: int, accel: int, interval_ns: int, freq: int) -> str:
    (motion,) = ramp.move(
        ramp.at_rest(0), 1, steps, interval_ns, ramp.accel_per_ns2(Decimal(accel))
    )
    run = Run(1, Motor(0), 1, motion.time_of_step(1), interval_ns, steps, motion)
    cpu = []
    commands: list[StepCommand] = []
    for _ in range(REPEAT):
        start = time.process_time_ns()
        commands = _send_all(run, freq)
        cpu.append(time.process_time_ns() - start)
    queue_steps = [c for c in commands if isinstance(c, QueueStep)]
    assert sum(c.count for c in queue_steps) == steps
    wire = sum(_wire_bytes(c) for c in commands)
    return (
        f"  {steps:>6,} steps, A = {accel:>6,}, {freq // 10**6:>2} MHz: "
        f"{len(commands):>4} commands ({len(queue_steps):>4} queue_step, "
        f"{steps / len(queue_steps):5.1f} steps each), {wire:>5,} bytes, "
        f"CPU {human_ns(min(cpu)):>9} best, {human_ns(sorted(cpu)[REPEAT // 2]):>9} median"
    )


def main() -> None:
    heading("Klipper ramps: queue_step with add at max_error_us = 25, as the driver sends them")
    for accel in (2_000, 20_000):
        for freq in (16_000_000, 72_000_000):
            for steps in (1_000, 10_000):
                print(_case(steps, accel, 50_000, freq))  # a triangle: all on a ramp
    print("  NEMA 17 joint, 1/8 microstepping: a trapezoid to 4,000 half-steps/s")
    for freq in (16_000_000, 72_000_000):
        print(_case(2_000, 20_000, 250_000, freq))


if __name__ == "__main__":
    main()
