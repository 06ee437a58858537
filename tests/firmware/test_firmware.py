"""The AVR firmware (firmware/avr/), built with avr-gcc and run in simavr, cycle by cycle.

Every coil change is read from the harness's log with its cycle. A tick of
the firmware's clock is a cycle; its clock started a fixed number of cycles
after reset, measured once (``origin``: one step made alone, in a quiet
moment), so each step's cycle is checked against its planned tick.
"""

from __future__ import annotations

import itertools
import random

from halfstep.robots.klipper.codec import encode_block, encode_message

from .ramps import command_ticks, feed, ramp_commands
from .sim import MS, PHASES, SimMcu

# How far a step may be from its tick, beyond the constant measured by
# ``origin``: the interrupt's entry waits for the instruction under way (or
# for a byte's interrupt), waking from sleep takes a few cycles less than
# being busy, and the step interrupt walks the motors in order (motor 5 is
# written last when all are due at once). A step the interrupt's loop makes
# without leaving it (due a few cycles after another) skips the interrupt's
# entry, and the homing check sits before the coil write: up to ~72 early.
EARLY = 80  # cycles
LATENCY = 2400  # cycles (150 us)
JITTER = 64  # cycles (4 us): one motor at a constant rate (the overflow interrupt)
SERIAL_JITTER = 128  # cycles (8 us): one motor while runs arrive (a byte's interrupt)
FAULTS = {"queue_full": 1, "deadman": 2, "bad_run": 3, "late": 4}


def origin(mcu: SimMcu) -> int:
    """Cycle minus tick of a lone step on motor 0 (the fixed start-up offset plus the
    interrupt's own constant latency)."""
    tick = mcu.clock() + 10 * MS
    mcu.send("queue_run", motor=0, clock=tick, interval=3200, count=1, add=0, flags=1)
    mcu.run_to(mcu.cycle + 20 * MS)
    ((cycle, _),) = mcu.steps(0)
    return cycle - tick


def faults(mcu: SimMcu) -> list[int]:
    return [m.int("code") for m in mcu.messages if m.name == "fault"]


def test_identify_reports_the_limits(mcu: SimMcu) -> None:
    constants = mcu.dictionary.constants
    assert constants["MCU"] == "atmega2560"
    assert constants["CLOCK_FREQ"] == 16_000_000
    assert constants["MOTORS"] == 6
    assert constants["QUEUE_DEPTH"] == 32
    assert constants["MAX_INTERVAL"] == 2**31 - 1
    assert (constants["MIN_ADD"], constants["MAX_ADD"]) == (-32768, 32767)
    assert mcu.dictionary.raw["version"] == "halfstep-avr 4"
    assert constants["MIN_INTERVAL"] == 3200
    assert constants["TIMER_RESOLUTION"] == 1
    for name in ("queue_run", "stop_all", "reinit", "config_coils", "config_deadman"):
        assert mcu.dictionary.has(name)


def test_a_constant_rate_has_no_jitter(mcu: SimMcu) -> None:
    base = origin(mcu)
    tick = mcu.clock() + 10 * MS
    mcu.send("queue_run", motor=0, clock=tick, interval=16_000, count=40, add=0, flags=0)
    mcu.run_to(mcu.cycle + 50 * MS)
    made = mcu.steps(0)[1:]  # after origin's step
    assert len(made) == 40
    offsets = {cycle - (tick + k * 16_000) for k, (cycle, _) in enumerate(made)}
    assert max(offsets) - min(offsets) <= JITTER
    assert all(abs(offset - base) <= JITTER for offset in offsets)
    assert {direction for _, direction in made} == {-1}


def test_every_half_step_of_every_motor(mcu: SimMcu) -> None:
    base = origin(mcu)
    start = mcu.clock() + 10 * MS
    plans = []
    for motor in range(6):
        interval, count, direction = 3200 * (motor + 1) + 7 * motor, 9 + motor, motor % 2
        first = start + 333 * motor
        mcu.send(
            "queue_run",
            motor=motor,
            clock=first,
            interval=interval,
            count=count,
            add=0,
            flags=direction,
        )
        plans.append((first, interval, count, 1 if direction else -1))
    mcu.run_to(mcu.cycle + 30 * MS)
    for motor, (first, interval, count, direction) in enumerate(plans):
        made = mcu.steps(motor)[1:] if motor == 0 else mcu.steps(motor)
        patterns = [n for _, n in mcu.coil_changes()[motor] if n][-count:]
        assert len(made) == count, f"motor {motor}"
        assert {d for _, d in made} == {direction}
        assert all(n in PHASES for n in patterns)
        for k, (cycle, _) in enumerate(made):
            late = cycle - (first + k * interval) - base
            assert -EARLY <= late <= LATENCY, f"motor {motor} step {k + 1}: {late} cycles late"
        status = mcu.status(motor)
        assert status.int("position") == direction * count + (1 if motor == 0 else 0)
        assert status.int("queued") == 0


def test_counters_equal_the_coil_steps_after_random_scripts(mcu: SimMcu) -> None:
    rng = random.Random(24)
    for _ in range(3):
        now = mcu.clock() + 30 * MS
        for motor in range(6):
            first = now + rng.randrange(0, 2 * MS)
            for _ in range(rng.randrange(1, 5)):
                interval = rng.randrange(3200, 8000)
                count = rng.randrange(1, 12)
                mcu.send(
                    "queue_run",
                    motor=motor,
                    clock=first,
                    interval=interval,
                    count=count,
                    add=0,
                    flags=rng.randrange(2),
                )
                first += interval * count + rng.randrange(1600, 4000)
        mcu.run_to(mcu.cycle + 70 * MS)
    assert faults(mcu) == []
    for motor in range(6):
        made = mcu.steps(motor)
        status = mcu.status(motor)
        assert status.int("steps") == len(made)
        assert status.int("position") == sum(d for _, d in made)


def test_stop_all_stops_every_motor_at_once(mcu: SimMcu) -> None:
    mcu.ask("config_coils", idle=3 * MS)
    tick = mcu.clock() + 10 * MS
    for motor in range(6):
        mcu.send("queue_run", motor=motor, clock=tick, interval=3200, count=60000, add=0, flags=1)
    mcu.run_to(mcu.cycle + 25 * MS)
    sent = mcu.cycle
    answers = mcu.ask("stop_all", tag=7, wait=20 * MS)
    stopped = [m for m in answers if m.name == "stopped"]
    assert [m.int("tag") for m in stopped] == [7]  # the host matches it to its stop
    counts = stopped[0].bytes("counts")
    for motor in range(6):
        made = mcu.steps(motor)
        assert made and made[-1][0] < sent + 2 * MS  # the command's bytes take ~0.3 ms
        assert int.from_bytes(counts[5 * motor : 5 * motor + 4], "little") == len(made)
        assert counts[5 * motor + 4] == 1  # its run ended (stopped)
        assert mcu.status(motor).int("queued") == 0
        # the coils are released after the idle time, not held
        assert mcu.coil_changes()[motor][-1][1] == 0


def test_coils_are_released_after_the_idle_time(mcu: SimMcu) -> None:
    mcu.ask("config_coils", idle=3 * MS)
    tick = mcu.clock() + 10 * MS
    mcu.send("queue_run", motor=4, clock=tick, interval=3200, count=3, add=0, flags=1)
    mcu.run_to(mcu.cycle + 25 * MS)
    changes = mcu.coil_changes()[4]
    assert [n for _, n in changes] == [PHASES[1], PHASES[2], PHASES[3], 0]
    last_step, released = changes[2][0], changes[3][0]
    assert abs(released - last_step - 3 * MS) <= JITTER


def test_reinit_forgets_the_runs_and_the_counts(mcu: SimMcu) -> None:
    tick = mcu.clock() + 10 * MS
    mcu.send("queue_run", motor=2, clock=tick, interval=3200, count=60000, add=0, flags=1)
    mcu.run_to(mcu.cycle + 25 * MS)
    answers = mcu.ask("reinit", wait=5 * MS)
    assert [m.name for m in answers] == ["reinit_done"]
    assert mcu.coil_changes()[2][-1][1] == 0  # released at once
    status = mcu.status(2)
    assert (status.int("steps"), status.int("position"), status.int("queued")) == (0, 0, 0)
    tick = mcu.clock() + 10 * MS
    mcu.send("queue_run", motor=2, clock=tick, interval=3200, count=4, add=0, flags=0)
    mcu.run_to(mcu.cycle + 25 * MS)
    assert mcu.status(2).int("position") == -4
    # The phase is the rotor's: the coils go on from where they were (a
    # jump back to the first pattern would move the rotor uncounted).
    made = mcu.steps(2)  # raises on a jump
    assert [d for _, d in made[-4:]] == [-1] * 4
    assert len(made) > 4 and all(d == 1 for _, d in made[:-4])


def test_a_stop_at_is_answered_with_its_tag_and_a_finished_run_without(mcu: SimMcu) -> None:
    tick = mcu.clock() + 10 * MS
    mcu.send("queue_run", motor=3, clock=tick, interval=3200, count=5, add=0, flags=1)
    mcu.send(
        "queue_run", motor=3, clock=tick + 10 * 3200, interval=3200, count=60000, add=0, flags=1
    )
    mcu.run_to(mcu.cycle + 14 * MS)  # the first run is over, the second under way
    finished = [m for m in mcu.messages if m.name == "motor_status"]
    assert [(m.int("motor"), m.int("done"), m.int("steps")) for m in finished] == [(3, 1, 5)]
    answers = mcu.ask("stop_at", motor=3, steps=40, tag=9, wait=15 * MS)
    (stopped,) = [m for m in answers if m.name == "motor_stopped"]
    assert (stopped.int("motor"), stopped.int("tag"), stopped.int("steps")) == (3, 9, 40)
    assert stopped.int("done") == 2  # the stopped run counts as finished
    assert len(mcu.steps(3)) == 40


def test_the_dead_man_stops_everything_when_the_host_is_silent(mcu: SimMcu) -> None:
    mcu.ask("config_deadman", ticks=20 * MS)
    heard = mcu.cycle  # the last block the firmware gets
    tick = mcu.clock() + 10 * MS
    heard = mcu.cycle
    mcu.send("queue_run", motor=1, clock=tick, interval=3200, count=60000, add=0, flags=1)
    mcu.run_to(mcu.cycle + 100 * MS)  # the host says nothing for 100 ms
    assert faults(mcu) == [FAULTS["deadman"]]
    made = mcu.steps(1)
    assert heard + 20 * MS < made[-1][0] < heard + 25 * MS
    mcu.messages.clear()
    mcu.ask("queue_run", motor=1, clock=mcu.cycle + 5 * MS, interval=3200, count=2, add=0, flags=1)
    assert faults(mcu) == [FAULTS["deadman"]]  # refused until reinit
    assert len(mcu.steps(1)) == len(made)


def test_a_full_queue_is_a_fault_that_stops_every_motor(mcu: SimMcu) -> None:
    # 33 runs are 0.4 kB, 15 ms of the wire at 250000 baud: the first step
    # is after the last run has come.
    tick = mcu.clock() + 100 * MS
    mcu.send("queue_run", motor=5, clock=tick, interval=3200, count=60000, add=0, flags=1)
    depth = mcu.dictionary.constants["QUEUE_DEPTH"]
    assert isinstance(depth, int)
    for k in range(depth + 1):  # one more than the queue holds
        mcu.send(
            "queue_run", motor=0, clock=tick + k * 100_000, interval=3200, count=10, add=0, flags=1
        )
    mcu.run_to(tick - MS)
    assert faults(mcu) == [FAULTS["queue_full"]]
    mcu.run_to(tick + 10 * MS)
    assert faults(mcu) == [FAULTS["queue_full"]]
    assert mcu.steps(0) == [] and mcu.steps(5) == []


def test_a_run_already_late_or_too_fast_is_refused(mcu: SimMcu) -> None:
    mcu.ask(
        "queue_run", motor=3, clock=mcu.clock() - 10 * MS, interval=3200, count=3, add=0, flags=1
    )
    assert faults(mcu) == [FAULTS["late"]]
    mcu.ask("reinit")
    mcu.messages.clear()
    mcu.ask(
        "queue_run", motor=3, clock=mcu.clock() + 10 * MS, interval=3199, count=3, add=0, flags=1
    )
    mcu.run_to(mcu.cycle + 25 * MS)
    assert faults(mcu) == [FAULTS["bad_run"]]
    assert mcu.steps(3) == []


def test_garbled_bytes_are_dropped_and_the_link_goes_on(mcu: SimMcu) -> None:
    message = encode_message(
        mcu.dictionary.command("queue_run"),
        motor=1,
        clock=mcu.clock() + 10 * MS,
        interval=3200,
        count=3,
        add=0,
        flags=1,
    )
    block = bytearray(encode_block(0, message))
    block[4] ^= 0x40  # a bit flipped on the wire: the CRC no longer matches
    mcu.write(bytes(block) + b"\x99\x12garbage")
    naks = mcu.run_to(mcu.cycle + 25 * MS)
    assert naks == []  # naks are empty blocks: no message
    assert mcu.transport.errors == 0  # every block the firmware sent was good
    mcu.run_to(mcu.cycle + 25 * MS)
    assert mcu.steps(1) == []  # the damaged run was not taken
    mcu.send(
        "queue_run", motor=1, clock=mcu.clock() + 10 * MS, interval=3200, count=3, add=0, flags=1
    )
    mcu.run_to(mcu.cycle + 25 * MS)
    assert len(mcu.steps(1)) == 3


# -- ramps: runs whose interval changes by add each step ---------------------


def test_a_ramp_steps_at_the_fitted_ticks_none_late_none_more_than_max_error_early(
    mcu: SimMcu,
) -> None:
    base = origin(mcu)
    max_error_ns = 25_000
    start = mcu.clock() + 20 * MS
    motion, clock, commands = ramp_commands(0, start, 500, 250_000, 40_000, max_error_ns)
    assert len(commands) < 500 // 10  # a few dozen runs, not one a step
    assert any(c["add"] != 0 for c in commands)
    feed(mcu, 0, commands, start + 260 * MS)
    made = mcu.steps(0)[1:]  # after origin's step
    ticks = [t for c in commands for t in command_ticks(c)]
    assert len(made) == len(ticks) == 500
    assert {d for _, d in made} == {1}
    # Each coil change at its command's tick (the offset of a lone step): to
    # the cycle but where the step waited for the serial port's interrupt (the
    # runs arrive while the motor steps) or the clock's overflow.
    offsets = [cycle - tick - base for (cycle, _), tick in zip(made, ticks, strict=True)]
    assert sum(abs(o) <= 1 for o in offsets) >= 0.8 * len(offsets)
    assert max(abs(o) for o in offsets) <= SERIAL_JITTER
    # And each tick is the exact step time's, never after it, at most max_error before.
    error = clock.scaled_ns(max_error_ns)
    for k, tick in enumerate(ticks, start=1):
        exact = clock.scaled(motion.time_of_step(k))  # scaled ticks
        early = exact - tick * clock.scale
        assert 0 <= early <= error, f"step {k}: {early / clock.scale:.1f} ticks early"
    status = mcu.status(0)
    assert (status.int("steps"), status.int("position")) == (501, 501)
    assert faults(mcu) == []


def test_a_stop_mid_ramp_counts_the_steps_the_coils_made(mcu: SimMcu) -> None:
    start = mcu.clock() + 20 * MS
    _, _, commands = ramp_commands(2, start, 500, 250_000, 40_000, 25_000)
    feed(mcu, 2, commands[:20], start + 20 * MS)  # 8 steps made, speeding up
    answers = mcu.ask("stop_at", motor=2, steps=17, tag=5, wait=30 * MS)
    (stopped,) = [m for m in answers if m.name == "motor_stopped"]
    assert (stopped.int("tag"), stopped.int("steps")) == (5, 17)
    assert len(mcu.steps(2)) == 17
    # The rest of the ramp, then a stop of everything while it slows down.
    start = mcu.clock() + 20 * MS
    _, _, commands = ramp_commands(2, start, 400, 250_000, 40_000, 25_000)
    feed(mcu, 2, commands, start + 150 * MS)
    answers = mcu.ask("stop_all", tag=6, wait=10 * MS)
    (stopped,) = [m for m in answers if m.name == "stopped"]
    counts = stopped.bytes("counts")
    made = len(mcu.steps(2))
    assert 17 < made < 17 + 400
    assert int.from_bytes(counts[10:14], "little") == made == mcu.status(2).int("steps")


def test_a_ramp_that_would_go_faster_than_the_board_is_refused(mcu: SimMcu) -> None:
    tick = mcu.clock() + 10 * MS
    # 4,000 ticks, then 3,900, 3,800, ...: the 10th interval is 3,100 < MIN_INTERVAL.
    mcu.ask("queue_run", motor=1, clock=tick, interval=4000, count=11, add=-100, flags=1)
    mcu.run_to(mcu.cycle + 20 * MS)
    assert faults(mcu) == [FAULTS["bad_run"]]
    assert mcu.steps(1) == []
    mcu.ask("reinit")
    mcu.messages.clear()
    mcu.ask(
        "queue_run",
        motor=1,
        clock=mcu.clock() + 10 * MS,
        interval=4000,
        count=10,
        add=-100,
        flags=1,
    )
    mcu.run_to(mcu.cycle + 20 * MS)
    assert faults(mcu) == []
    made = [cycle for cycle, _ in mcu.steps(1)]
    assert [b - a for a, b in itertools.pairwise(made)] == [4000 - 100 * j for j in range(9)]


def test_a_run_queued_after_a_stop_at_goes_on_after_it(mcu: SimMcu) -> None:
    # A cut and what follows it (a slow-down, the next instruction) come
    # together: the stop ends the runs queued before it, not the one after.
    tick = mcu.clock() + 10 * MS
    mcu.send("queue_run", motor=3, clock=tick, interval=3200, count=60000, add=0, flags=1)
    mcu.run_to(mcu.cycle + 14 * MS)  # some 20 steps made
    after = tick + 39 * 3200 + 6400  # two intervals after the 40th step
    mcu.send("stop_at", motor=3, steps=40, tag=9)
    mcu.send("queue_run", motor=3, clock=after, interval=4000, count=5, add=-200, flags=0)
    mcu.run_to(mcu.cycle + 20 * MS)
    (stopped,) = [m for m in mcu.messages if m.name == "motor_stopped"]
    assert (stopped.int("tag"), stopped.int("steps")) == (9, 40)
    made = mcu.steps(3)
    assert [d for _, d in made] == [1] * 40 + [-1] * 5
    # At their ticks: the same offset as the motor's steps before the stop
    # (motor 3's, a few motors into the interrupt's walk).
    before = made[39][0] - (tick + 39 * 3200)
    ticks = [after + j * 4000 - 200 * j * (j - 1) // 2 for j in range(5)]
    assert all(abs(c - t - before) <= JITTER for (c, _), t in zip(made[40:], ticks, strict=True))
    status = mcu.status(3)
    assert (status.int("steps"), status.int("position"), status.int("queued")) == (45, 35, 0)
    assert faults(mcu) == []
