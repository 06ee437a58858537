"""Ramped runs through the klipper driver to the fake MCU, in virtual time.

The fake MCU checks every step it makes against the exact instant the run's
motion gives it (``FakeMcu.expect``): never late, at most ``max_error_us``
early (25 us by default), at most half its interval early; it rejects what
the firmware would (an ``add`` or an interval out of range, a step in the
past). The counts each run ends with are the steps on the MCU.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from fractions import Fraction
from pathlib import Path

import pytest

from halfstep.engine.plan import Halt, Run, RunCut
from halfstep.engine.ramp import RampRun, accel_per_ns2, at_rest, keep_rate, move, slow_to_rest
from halfstep.protocol.model import Motor
from halfstep.robots.klipper.codec import encode_block

from .fake_mcu import FakeMcu
from .rig import MS, Rig, VirtualClock, step_pin

US = 1000


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    rig = Rig.make(tmp_path)
    yield rig
    rig.robot.close()
    rig.mcu.close()


def ramped(rig: Rig, motor: int, motion: RampRun, interval_ns: int) -> Run:
    run = Run(
        rig.next_id,
        Motor(motor),
        motion.direction,
        motion.time_of_step(1),
        interval_ns,
        motion.count,
        motion,
    )
    rig.next_id += 1
    return run


def expect(rig: Rig, motor: int, runs: Sequence[Run], counts: Sequence[int] | None = None) -> None:
    """The fake MCU checks each step of ``runs`` (their first ``counts``) on ``motor``."""
    mcu = rig.mcu
    ticks = []
    for index, run in enumerate(runs):
        count = run.count if counts is None else counts[index]
        assert count is not None
        ticks += [mcu.exact_tick(run.step_ns(k)) for k in range(1, count + 1)]
    early = Fraction(rig.robot.settings.ramp_error_ns * mcu.freq, 10**9)
    mcu.expect(step_pin(motor), ticks, early=early)


def start_at(rig: Rig, ms: int) -> int:
    return rig.clock.now + ms * MS


def test_a_trapezoid_is_made_step_for_step_never_late_never_too_early(rig: Rig) -> None:
    (motion,) = move(at_rest(start_at(rig, 20)), 1, 800, 500 * US, accel_per_ns2(8000))
    run = ramped(rig, 0, motion, 500 * US)
    expect(rig, 0, [run])
    rig.start(run)
    rig.advance(800 * MS)
    assert len(rig.steps(0)) == 800
    assert rig.mcu.unchecked(step_pin(0)) == 0
    assert rig.done_for([run]) == {run.run_id: 800}
    sent = rig.mcu.sent("queue_step")
    assert any(p["add"] for p in sent)
    assert len(sent) < 800 // 5
    rig.assert_healthy()


@pytest.mark.parametrize("freq", [16_000_000, 72_000_000])
@pytest.mark.parametrize(
    ("accel", "interval_us", "count"), [(2000, 1000, 600), (50_000, 100, 3000)]
)
def test_triangles_and_trapezoids_at_several_clocks(
    tmp_path: Path, freq: int, accel: int, interval_us: int, count: int
) -> None:
    rig = Rig.make(tmp_path, freq=freq)
    try:
        runs = [
            ramped(
                rig,
                m,
                move(at_rest(start_at(rig, 20)), 1 - 2 * (m % 2), count, interval_us * US, a)[0],
                interval_us * US,
            )
            for m, a in enumerate([accel_per_ns2(accel), accel_per_ns2(accel * 7 // 3)])
        ]
        for m, run in enumerate(runs):
            expect(rig, m, [run])
        rig.start(*runs)
        rig.advance(2500 * MS, step_ns=2 * MS)
        assert rig.done_for(runs) == {run.run_id: count for run in runs}
        for m in range(2):
            assert len(rig.steps(m)) == count
            assert rig.mcu.unchecked(step_pin(m)) == 0
        rig.assert_healthy()
    finally:
        rig.robot.close()
        rig.mcu.close()


def test_a_slow_down_then_a_reversal_follow_each_other(rig: Rig) -> None:
    accel = accel_per_ns2(4000)
    (cruise,) = keep_rate(at_rest(start_at(rig, 20)), 1, 500 * US, accel)
    # Cut while cruising (ahead of the steps sent), then back 300 the other way.
    at = start_at(rig, 20) + 400 * MS
    kept, state = cruise.cut(at)
    down, back = move(state, -1, 300, 500 * US, accel)
    first = ramped(rig, 2, cruise, 500 * US)
    slow = ramped(rig, 2, down, 500 * US)
    turn = ramped(rig, 2, back, 500 * US)
    expect(rig, 2, [first, slow, turn], [kept, slow.count or 0, turn.count or 0])
    rig.start(first)
    # The cut and the runs after it arrive before any step past it is queued
    # (queue_ms ahead), as the engine's lead makes them.
    rig.advance(at - rig.clock.now - 260 * MS)
    rig.execute([RunCut(first.run_id, first.motor, kept, at)])
    rig.start(slow, turn)
    rig.advance(3000 * MS, step_ns=2 * MS)
    made = rig.steps(2)
    total = kept + (slow.count or 0)
    assert [s.dir for s in made] == [1] * total + [0] * 300
    assert rig.done_for([first, slow, turn]) == {
        first.run_id: kept,
        slow.run_id: slow.count,
        turn.run_id: 300,
    }
    assert rig.mcu.stepper_on(step_pin(2)).position == total - 300
    assert rig.mcu.unchecked(step_pin(2)) == 0
    rig.assert_healthy()


def test_a_cut_inside_a_fitted_segment_stops_at_the_cut_step(rig: Rig) -> None:
    accel = accel_per_ns2(3000)
    (motion,) = move(at_rest(start_at(rig, 20)), 1, 2000, 400 * US, accel)
    run = ramped(rig, 3, motion, 400 * US)
    rig.start(run)
    rig.advance(100 * MS)  # 250 ms of the speed-up are on the MCU, as segments with add
    at = rig.clock.now + 20 * MS
    count = run.steps_until(at)
    kept_tick = rig.mcu.exact_tick(run.step_ns(count))
    segments = rig.mcu.sent("queue_step")
    assert any(p["add"] for p in segments)
    _, state = motion.cut(at)
    stop = ramped(rig, 3, slow_to_rest(state, accel), 400 * US)
    rig.execute([RunCut(run.run_id, run.motor, count, at)])
    rig.start(stop)
    rig.advance(600 * MS)
    made = rig.steps(3)
    # The MCU stopped the run after exactly its kept steps (by the trsync's
    # timeout between two steps of a segment), then made the slow-down.
    assert rig.done_for([run, stop]) == {run.run_id: count, stop.run_id: stop.count}
    assert len(made) == count + (stop.count or 0)
    assert made[count - 1].tick <= kept_tick
    assert [p for p in rig.mcu.sent("trsync_trigger") if p["reason"] != 3] == []
    rig.assert_healthy()


def test_a_long_cruise_is_split_at_65535_steps(tmp_path: Path) -> None:
    rig = Rig.make(tmp_path, queue_ns=2000 * MS, deadman_ns=3000 * MS)
    try:
        (motion,) = move(at_rest(start_at(rig, 20)), 1, 70_000, 20 * US, accel_per_ns2(2_000_000))
        run = ramped(rig, 1, motion, 20 * US)
        expect(rig, 1, [run])
        rig.start(run)
        rig.advance(1700 * MS, step_ns=5 * MS)
        counts = [p["count"] for p in rig.mcu.sent("queue_step")]
        assert max(counts) == 65_535
        assert sum(counts) == 70_000
        assert rig.done_for([run]) == {run.run_id: 70_000}
        assert rig.mcu.unchecked(step_pin(1)) == 0
        rig.assert_healthy()
    finally:
        rig.robot.close()
        rig.mcu.close()


def test_a_halt_during_a_ramp_counts_the_steps_made(rig: Rig) -> None:
    (motion,) = keep_rate(at_rest(start_at(rig, 10)), -1, 300 * US, accel_per_ns2(6000))
    run = ramped(rig, 4, motion, 300 * US)
    rig.start(run)
    rig.advance(150 * MS)
    rig.execute([Halt()])
    rig.advance(50 * MS)
    made = len(rig.steps(4))
    assert made > 0
    assert rig.done_for([run]) == {run.run_id: made}
    rig.assert_healthy()


def _host(mcu: FakeMcu, *commands: tuple[str, dict[str, int]], seq0: int = 0) -> None:
    """Send commands to the fake as a host would, one block each, and let it run them."""
    formats = {message.name: message for message in mcu.formats.values()}
    fd = os.open(mcu.path, os.O_RDWR | os.O_NOCTTY)
    try:
        for seq, (name, values) in enumerate(commands, seq0):
            payload = bytearray()
            formats[name].encode(payload, values)
            os.write(fd, encode_block(seq, payload))
            mcu.settle()
    finally:
        os.close(fd)


def test_the_fake_mcu_rejects_what_the_firmware_cannot_make(tmp_path: Path) -> None:
    """An interval that ``add`` drives out of range, an add beyond an int16, a late step."""
    clock = VirtualClock()
    mcu = FakeMcu(tmp_path, clock)
    try:
        now = mcu.tick()
        _host(
            mcu,
            ("allocate_oids", {"count": 1}),
            (
                "config_stepper",
                {"oid": 0, "step_pin": 0, "dir_pin": 1, "invert_step": 0, "step_pulse_ticks": 32},
            ),
            ("finalize_config", {"crc": 1}),
            ("reset_step_clock", {"oid": 0, "clock": now + 160_000}),
            ("queue_step", {"oid": 0, "interval": 1000, "count": 20, "add": -100}),
            ("queue_step", {"oid": 0, "interval": 1000, "count": 2, "add": 40_000}),
        )
        assert any("an interval of -900 ticks" in v for v in mcu.violations)
        assert any("add=40000 is not an int16" in v for v in mcu.violations)
        # A first step already in the past: the firmware shuts down.
        _host(
            mcu,
            ("queue_step", {"oid": 0, "interval": 1, "count": 1, "add": 0}),
            seq0=6,
        )
        clock.now += 200 * MS
        mcu.settle()
        stepper = mcu.stepper_on("PA0")
        assert not stepper.remaining  # every step made (the last interval wrapped)
        _host(
            mcu,
            ("reset_step_clock", {"oid": 0, "clock": now}),
            ("queue_step", {"oid": 0, "interval": 100, "count": 1, "add": 0}),
            seq0=7,
        )
        assert mcu.shutdown_reason == "Timer too close"
    finally:
        mcu.close()


def test_the_fake_mcu_flags_a_step_late_or_too_early(tmp_path: Path) -> None:
    clock = VirtualClock()
    mcu = FakeMcu(tmp_path, clock)
    try:
        now = mcu.tick()
        _host(
            mcu,
            ("allocate_oids", {"count": 1}),
            (
                "config_stepper",
                {"oid": 0, "step_pin": 0, "dir_pin": 1, "invert_step": 0, "step_pulse_ticks": 32},
            ),
            ("finalize_config", {"crc": 1}),
        )
        exact = [Fraction(now + 16_000 * k + 5) for k in (1, 2, 3)]
        mcu.expect("PA0", exact, early=Fraction(10), before=Fraction(now))
        # Steps at +16000 (5 ticks early: fine), +32010 (late), +47980 (25 early).
        _host(
            mcu,
            ("reset_step_clock", {"oid": 0, "clock": now}),
            ("queue_step", {"oid": 0, "interval": 16_000, "count": 1, "add": 0}),
            ("queue_step", {"oid": 0, "interval": 16_010, "count": 1, "add": 0}),
            ("queue_step", {"oid": 0, "interval": 15_970, "count": 2, "add": 0}),
            seq0=3,
        )
        clock.now += 10 * MS
        mcu.settle()
        assert [v.split(": ", 1)[1] for v in mcu.violations] == [
            "step 2 late by 5 ticks",
            "step 3 early by 25 ticks",
            "step 4 at 63950 was not expected".replace("63950", str(now + 63_950)),
        ]
    finally:
        mcu.close()


def test_with_a_lead_above_the_queue_a_cut_in_a_ramp_is_smooth_and_exact(tmp_path: Path) -> None:
    """``lead_ms`` above ``queue_ms``: a cut always finds the steps past it unsent.

    No trsync stop, no pause: the slow-down follows the kept steps at its
    exact instants, checked step by step.
    """
    rig = Rig.make(tmp_path, queue_ns=40 * MS, deadman_ns=500 * MS, lead_ns=50 * MS)
    try:
        accel = accel_per_ns2(5000)
        (cruise,) = keep_rate(at_rest(start_at(rig, 20)), 1, 400 * US, accel)
        run = ramped(rig, 0, cruise, 400 * US)
        at = start_at(rig, 20) + 300 * MS  # in the speed-up
        kept, state = cruise.cut(at)
        stop = ramped(rig, 0, slow_to_rest(state, accel), 400 * US)
        expect(rig, 0, [run, stop], [kept, stop.count or 0])
        rig.start(run)
        rig.advance(at - rig.clock.now - rig.robot.lead_ns)  # the cut arrives a lead ahead
        rig.execute([RunCut(run.run_id, run.motor, kept, at)])
        rig.start(stop)
        rig.advance(800 * MS)
        assert rig.done_for([run, stop]) == {run.run_id: kept, stop.run_id: stop.count}
        assert rig.mcu.unchecked(step_pin(0)) == 0
        assert sum(t.triggers for t in rig.mcu.trsyncs.values()) == 0
        rig.assert_healthy()
    finally:
        rig.robot.close()
        rig.mcu.close()
