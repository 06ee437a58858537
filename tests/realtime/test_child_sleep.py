"""How long the step process's loop sleeps before the robot's next wake-up,
and how long it spins (``realtime/child.py``: ``spin_before_ns``,
``sleep_ns``), in virtual time."""

from __future__ import annotations

from halfstep.realtime.child import (
    LONG_SPIN_NS,
    LONG_SPIN_SHARE,
    LONG_WAIT_NS,
    sleep_ns,
    spin_before_ns,
)

US = 1_000
MS = 1_000_000
BEAT = 100 * MS
SPIN = 60 * US


def test_a_short_wait_sleeps_until_the_spin() -> None:
    assert spin_before_ns(0, 800 * US, SPIN) == SPIN
    assert sleep_ns(0, 800 * US, SPIN, BEAT) == 740 * US
    assert sleep_ns(0, 30 * US, SPIN, BEAT) == 0  # inside the spin: no sleep
    assert sleep_ns(10 * MS, 9 * MS, SPIN, BEAT) == 0  # already due


def test_a_wait_of_up_to_long_wait_spins_as_usual() -> None:
    wake = 5 * MS + LONG_WAIT_NS + SPIN  # the longest such wait
    assert spin_before_ns(5 * MS, wake, SPIN) == SPIN
    assert sleep_ns(5 * MS, wake, SPIN, BEAT) == LONG_WAIT_NS
    assert spin_before_ns(5 * MS, wake + 1, SPIN) > SPIN  # one more nanosecond


def test_no_wake_up_or_a_far_one_sleeps_until_the_heartbeat() -> None:
    assert spin_before_ns(0, None, SPIN) == SPIN
    assert sleep_ns(0, None, SPIN, BEAT) == BEAT
    assert sleep_ns(0, BEAT + SPIN + 1, SPIN, BEAT) == BEAT


def test_a_spin_that_would_begin_within_a_heartbeat_is_slept_to_not_past() -> None:
    """A wake-up just past a heartbeat away: a heartbeat's sleep would end
    inside its spin (a 1 ms one, at 100 ms), so the loop sleeps to the spin."""
    wake = BEAT + 500 * US
    spin = spin_before_ns(0, wake, SPIN)
    assert spin == LONG_SPIN_NS
    assert sleep_ns(0, wake, spin, BEAT) == wake - LONG_SPIN_NS < BEAT
    assert sleep_ns(0, BEAT + SPIN, SPIN, BEAT) == BEAT  # the spin begins with the beat's round


def test_a_long_wait_spins_a_tenth_of_it_at_most_long_spin() -> None:
    assert LONG_SPIN_SHARE == 10
    assert spin_before_ns(0, 3 * MS, SPIN) == 300 * US
    assert sleep_ns(0, 3 * MS, 300 * US, BEAT) == 2_700 * US
    assert spin_before_ns(7 * MS, 7 * MS + 10 * LONG_SPIN_NS, SPIN) == LONG_SPIN_NS
    assert spin_before_ns(0, 22 * MS, SPIN) == LONG_SPIN_NS  # a ramp's first step
    # Just past LONG_WAIT_NS a tenth (106 us) is less than a 200 us spin: never less.
    assert spin_before_ns(0, LONG_WAIT_NS + 200 * US + 1, 200 * US) == 200 * US
    assert spin_before_ns(0, LONG_WAIT_NS + SPIN + 1, SPIN) == (LONG_WAIT_NS + SPIN + 1) // 10
    assert spin_before_ns(0, 20 * MS, 2 * LONG_SPIN_NS) == 2 * LONG_SPIN_NS


def test_without_a_spin_the_loop_never_spins() -> None:
    """``spin_us = 0`` (a user who wants the CPU idle): no long spin either."""
    assert spin_before_ns(0, 20 * MS, 0) == 0
    assert sleep_ns(0, 20 * MS, 0, BEAT) == 20 * MS
