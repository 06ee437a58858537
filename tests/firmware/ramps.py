"""A ramp as the driver sends it to the board, and fed to it as its queue has
room: shared by the firmware's tests and bench/firmware.py."""

from __future__ import annotations

from halfstep.engine.ramp import RampRun, accel_per_ns2, at_rest, move
from halfstep.engine.ramp_fit import TickClock, queue_steps

from .sim import MS, SimMcu


def ramp_commands(  # noqa: PLR0917
    motor: int, start_tick: int, count: int, interval_ns: int, accel: int, max_error_ns: int
) -> tuple[RampRun, TickClock, list[dict[str, int]]]:
    """A ramp from rest at ``start_tick`` as the driver sends it: ramp_fit's segments,
    each a queue_run (first tick, interval from step 1 to 2, count, add)."""
    (motion,) = move(at_rest(0), 1, count, interval_ns, accel_per_ns2(accel))
    clock = TickClock(0, start_tick, 16_000_000)  # ns 0 is start_tick, exactly
    commands = []
    previous = start_tick
    for segment in queue_steps(
        motion, clock, previous_tick=previous, previous_ns=0, max_error_ns=max_error_ns
    ):
        n = segment.count
        commands.append(
            {
                "motor": motor,
                "clock": previous + segment.interval,
                "interval": segment.interval + segment.add if n > 1 else 0,
                "count": n,
                "add": segment.add if n > 1 else 0,
                "flags": 1,
            }
        )
        previous = segment.last_tick(previous)
    return motion, clock, commands


def command_ticks(command: dict[str, int]) -> list[int]:
    """Every step's tick as the firmware makes a queue_run: step j (0-based) is
    ``j`` intervals and ``add * j (j - 1) / 2`` after the first."""
    first, interval, add = command["clock"], command["interval"], command["add"]
    return [first + j * interval + add * j * (j - 1) // 2 for j in range(command["count"])]


def feed(mcu: SimMcu, motor: int, commands: list[dict[str, int]], until: int) -> None:
    """Send the commands as the motor's queue has room (its motor_status says
    how many are done), running the firmware up to cycle ``until``.

    A command a block, the next once the board has acked the last: a window
    of blocks is longer on the 250000-baud wire than the transport's shortest
    retransmit timeout, and its retransmits would pile up behind it."""
    depth = mcu.dictionary.constants["QUEUE_DEPTH"]
    assert isinstance(depth, int)
    before = mcu.status(motor).int("done")  # runs the motor finished before these
    sent = done = 0
    while mcu.cycle < until:
        if sent < len(commands) and sent - done < depth and mcu.transport.idle:
            mcu.send("queue_run", **commands[sent])
            sent += 1
        for message in mcu.run_to(min(until, mcu.cycle + MS // 4)):
            if message.name == "motor_status" and message.int("motor") == motor:
                done = (message.int("done") - before) % 256
    assert sent == len(commands), "the ramp was not all sent"
