"""The AVR firmware's homing switches (docs/firmware.md, "Homing"), in simavr.

The test drives the switch's input pin from the harness (``set_pin``: a
level from a given cycle on) and checks the coils: a homing run makes each
step only while its switch reads released, stops before the first step due
after the switch reads pressed, and ``motor_at_switch`` gives the step
counter there.
"""

from __future__ import annotations

from halfstep.robots.klipper.codec import Message

from .sim import MS, SimMcu

HOME = 2  # queue_run flags: a homing run
HOME_END = 4  # its last chunk
HOME_START = 8  # its first chunk
R = 1
PULL_UP = 1
ACTIVE_HIGH = 2
INTERVAL = 16_000  # 1 ms a step
PORT_E = ord("E")


def switch_state(answers: list[Message], motor: int) -> int:
    (state,) = [m for m in answers if m.name == "switch_state" and m.int("motor") == motor]
    return state.int("state")


def at_switch(mcu: SimMcu) -> list[tuple[int, int]]:
    return [(m.int("motor"), m.int("steps")) for m in mcu.messages if m.name == "motor_at_switch"]


def test_config_switch_reads_the_pin_with_its_level(mcu: SimMcu) -> None:
    mcu.set_pin("E4", 1)  # released: the pull-up holds it high
    answers = mcu.ask("config_switch", motor=1, port=PORT_E, bit=4, flags=PULL_UP)
    assert switch_state(answers, 1) == 0
    mcu.set_pin("E4", 0)  # pressed: the switch pulls it to GND
    assert switch_state(mcu.ask("get_switch", motor=1), 1) == 1
    # active high (a switch to 5 V, an external pull-down): high is pressed
    mcu.ask("config_switch", motor=1, port=PORT_E, bit=4, flags=ACTIVE_HIGH)
    mcu.set_pin("E4", 1)
    assert switch_state(mcu.ask("get_switch", motor=1), 1) == 1
    mcu.set_pin("E4", 0)
    assert switch_state(mcu.ask("get_switch", motor=1), 1) == 0
    assert switch_state(mcu.ask("get_switch", motor=2), 2) == 2  # none configured


def test_config_switch_refuses_a_coil_the_serial_port_and_no_such_pin(mcu: SimMcu) -> None:
    for port, bit in (("A", 5), ("L", 0), ("E", 0), ("E", 1), ("I", 0), ("E", 8)):
        answers = mcu.ask("config_switch", motor=0, port=ord(port), bit=bit, flags=PULL_UP)
        assert switch_state(answers, 0) == 2, (port, bit)
    # a pin of a coil port's other half is no coil of this board's? PA is all coils
    answers = mcu.ask("config_switch", motor=0, port=ord("F"), bit=0, flags=PULL_UP)
    assert switch_state(answers, 0) in (0, 1)  # A0 (PF0): a switch may be there


def seek(
    mcu: SimMcu, motor: int = 1, count: int = 1000, flags: int = HOME | HOME_START | HOME_END | R
) -> int:
    mcu.ask("config_switch", motor=motor, port=PORT_E, bit=4, flags=PULL_UP)
    mcu.set_pin("E4", 1)
    tick = mcu.clock() + 10 * MS
    mcu.send(
        "queue_run", motor=motor, clock=tick, interval=INTERVAL, count=count, add=0, flags=flags
    )
    return tick


def run_until_step(mcu: SimMcu, motor: int, n: int) -> int:
    """Run until the motor's ``n``-th step is made (a quarter interval at most
    past it): its cycle."""
    while len(mcu.steps(motor)) < n:
        mcu.run_to(mcu.cycle + INTERVAL // 4)
    made = mcu.steps(motor)
    assert len(made) == n, "the steps went past n"
    return made[n - 1][0]


def test_a_homing_run_stops_before_the_first_step_after_the_switch(mcu: SimMcu) -> None:
    seek(mcu)
    made_37 = run_until_step(mcu, 1, 37)
    # pressed a cycle after the 37th step's coils changed: the 38th is not made
    mcu.set_pin("E4", 0, made_37 + 1)
    mcu.run_to(mcu.cycle + 20 * MS)
    assert len(mcu.steps(1)) == 37
    assert at_switch(mcu) == [(1, 37)]
    status = mcu.status(1)
    assert (status.int("steps"), status.int("position"), status.int("queued")) == (37, 37, 0)


CONFIRM = 1600  # ticks between the reads that confirm a press (0.1 ms)


def spiked(mcu: SimMcu, low: int, high: int) -> tuple[int, list[int]]:
    """A seek of 60 steps whose switch reads pressed from ``low`` to ``high``
    ticks around the tick the 38th step's coils would change on: that tick,
    and the cycle of each step made."""
    seek(mcu, count=60)
    made_37 = run_until_step(mcu, 1, 37)
    write_38 = made_37 + INTERVAL
    mcu.set_pin("E4", 0, write_38 + low)
    mcu.set_pin("E4", 1, write_38 + high)
    mcu.run_to(mcu.cycle + 40 * MS)
    return write_38, [cycle for cycle, _ in mcu.steps(1)]


def test_a_spike_over_by_the_second_read_does_not_stop_a_homing_run(mcu: SimMcu) -> None:
    """A read that says pressed is read again twice, 0.1 ms apart, the step
    waiting: a spike on the wire (a coil switching beside it) over by then
    ends nothing. The step it held is made at once, the rest of the run at
    its interval after it: never two steps closer than that."""
    write_38, made = spiked(mcu, -800, 800)  # covers the first read, not the next
    assert len(made) == 60
    assert at_switch(mcu) == []
    assert CONFIRM <= made[37] - write_38 <= CONFIRM + 200  # held for one more read
    assert made[38] == made[37] + INTERVAL  # the 39th an interval after the held one
    assert made[59] == made[37] + 22 * INTERVAL


def test_a_press_over_by_the_third_read_does_not_stop_it_either(mcu: SimMcu) -> None:
    write_38, made = spiked(mcu, -800, CONFIRM + 800)
    assert len(made) == 60
    assert at_switch(mcu) == []
    assert 2 * CONFIRM <= made[37] - write_38 <= 2 * (CONFIRM + 200)
    assert made[38] == made[37] + INTERVAL


def test_a_press_held_through_every_confirming_read_stops_it(mcu: SimMcu) -> None:
    _, made = spiked(mcu, -800, 2 * CONFIRM + 800)
    assert len(made) == 37
    assert at_switch(mcu) == [(1, 37)]


def test_pressed_at_the_start_makes_no_step(mcu: SimMcu) -> None:
    tick = seek(mcu, motor=3)
    mcu.set_pin("E4", 0)
    mcu.run_to(tick + 5 * MS)
    assert mcu.steps(3) == []
    assert at_switch(mcu) == [(3, 0)]


def test_a_homing_run_without_the_switch_ends_as_any_run(mcu: SimMcu) -> None:
    tick = seek(mcu, count=20)
    mcu.run_to(tick + 30 * MS)
    assert len(mcu.steps(1)) == 20
    assert at_switch(mcu) == []
    finished = [m for m in mcu.messages if m.name == "motor_status"]
    assert [(m.int("steps"), m.int("done")) for m in finished] == [(20, 1)]


def test_the_last_step_pressing_the_switch_counts(mcu: SimMcu) -> None:
    """The switch is read once more an interval after the homing run's last step."""
    seek(mcu, count=20)
    last = run_until_step(mcu, 1, 20)
    mcu.set_pin("E4", 0, last + INTERVAL // 2)
    mcu.run_to(mcu.cycle + 5 * MS)
    assert at_switch(mcu) == [(1, 20)]
    assert len(mcu.steps(1)) == 20


def test_a_homing_run_of_several_chunks_ends_whole_and_what_follows_goes_on(
    mcu: SimMcu,
) -> None:
    tick = seek(mcu, count=10, flags=HOME | HOME_START | R)
    for k in (1, 2):  # the same homing run, two more chunks, the last marked
        last = HOME_END if k == 2 else 0
        mcu.send(
            "queue_run",
            motor=1,
            clock=tick + 10 * k * INTERVAL,
            interval=INTERVAL,
            count=10,
            add=0,
            flags=HOME | R | last,
        )
    after = tick + 40 * INTERVAL
    mcu.send("queue_run", motor=1, clock=after, interval=INTERVAL, count=5, add=0, flags=0)
    run_until_step(mcu, 1, 15)
    mcu.set_pin("E4", 0)
    mcu.run_to(after + 10 * INTERVAL)
    made = mcu.steps(1)
    assert [d for _, d in made] == [1] * 15 + [-1] * 5  # the run after it: made
    assert at_switch(mcu) == [(1, 15)]
    status = mcu.status(1)
    assert (status.int("steps"), status.int("position"), status.int("done")) == (20, 10, 4)


def test_a_chunk_of_a_homing_run_the_switch_ended_is_dropped(mcu: SimMcu) -> None:
    tick = seek(mcu, count=10, flags=HOME | HOME_START | R)
    run_until_step(mcu, 1, 5)
    mcu.set_pin("E4", 0)
    mcu.run_to(mcu.cycle + 2 * MS)
    assert at_switch(mcu) == [(1, 5)]
    mcu.set_pin("E4", 1)  # it bounced off again: the chunk still makes no step
    late = tick + 10 * INTERVAL
    mcu.send("queue_run", motor=1, clock=late, interval=INTERVAL, count=10, add=0, flags=HOME | R)
    mcu.run_to(mcu.cycle + 25 * MS)
    assert len(mcu.steps(1)) == 5
    status = mcu.status(1)
    assert (status.int("steps"), status.int("done"), status.int("queued")) == (5, 2, 0)
    # a new homing run starts afresh
    mcu.send(
        "queue_run",
        motor=1,
        clock=mcu.clock() + 5 * MS,
        interval=INTERVAL,
        count=3,
        add=0,
        flags=HOME | HOME_START | HOME_END | R,
    )
    mcu.run_to(mcu.cycle + 15 * MS)
    assert len(mcu.steps(1)) == 8


def test_a_run_that_is_no_homing_run_ignores_the_switch(mcu: SimMcu) -> None:
    tick = seek(mcu, count=10, flags=R)
    mcu.set_pin("E4", 0)
    mcu.run_to(tick + 15 * INTERVAL)
    assert len(mcu.steps(1)) == 10
    assert at_switch(mcu) == []


def test_a_stop_at_during_a_homing_run_is_answered(mcu: SimMcu) -> None:
    tick = seek(mcu, count=1000)
    mcu.run_to(tick + 5 * MS)
    answers = mcu.ask("stop_at", motor=1, steps=12, tag=7, wait=15 * MS)
    (stopped,) = [m for m in answers if m.name == "motor_stopped"]
    assert (stopped.int("tag"), stopped.int("steps")) == (7, 12)
    assert at_switch(mcu) == []


def test_the_switch_before_an_armed_stop_at_answers_both(mcu: SimMcu) -> None:
    tick = seek(mcu, count=1000)
    mcu.run_to(tick + 3 * MS)
    mcu.send("stop_at", motor=1, steps=30, tag=5)
    run_until_step(mcu, 1, 10)
    mcu.set_pin("E4", 0)
    mcu.run_to(mcu.cycle + 10 * MS)
    assert at_switch(mcu) == [(1, 10)]
    (stopped,) = [m for m in mcu.messages if m.name == "motor_stopped"]
    assert (stopped.int("tag"), stopped.int("steps")) == (5, 10)
    assert len(mcu.steps(1)) == 10


def test_reinit_forgets_the_switch(mcu: SimMcu) -> None:
    seek(mcu, count=5)
    mcu.ask("reinit", wait=5 * MS)
    assert switch_state(mcu.ask("get_switch", motor=1), 1) == 2
