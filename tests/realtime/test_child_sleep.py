"""How long the step process's loop sleeps before the robot's next wake-up
(``realtime/child.py``: ``sleep_ns``), in virtual time."""

from __future__ import annotations

from halfstep.realtime.child import WARM_AFTER_NS, WARM_NS, sleep_ns

US = 1_000
MS = 1_000_000
BEAT = 100 * MS
SPIN = 60 * US


def test_a_short_wait_sleeps_until_the_spin() -> None:
    assert sleep_ns(0, 800 * US, SPIN, BEAT) == 740 * US
    assert sleep_ns(5 * MS, 5 * MS + WARM_AFTER_NS + SPIN, SPIN, BEAT) == WARM_AFTER_NS
    assert sleep_ns(0, 30 * US, SPIN, BEAT) == 0  # inside the spin: no sleep
    assert sleep_ns(10 * MS, 9 * MS, SPIN, BEAT) == 0  # already due


def test_no_wake_up_or_a_far_one_sleeps_until_the_heartbeat() -> None:
    assert sleep_ns(0, None, SPIN, BEAT) == BEAT
    assert sleep_ns(0, BEAT + 1, SPIN, BEAT) == BEAT


def test_a_long_sleep_ends_early_and_the_next_round_sleeps_the_rest() -> None:
    """20 ms to the wake-up: the loop wakes WARM_NS before it, polls (nothing
    due yet), then sleeps until the spin; no sleep ends inside the spin."""
    wake = 20 * MS
    first = sleep_ns(0, wake, SPIN, BEAT)
    assert first == wake - WARM_NS
    now = first + 5 * US  # the round's poll, with nothing due
    second = sleep_ns(now, wake, SPIN, BEAT)
    assert second == wake - SPIN - now
    assert now + second + SPIN == wake


def test_a_spin_as_long_as_the_early_wake_up_sleeps_once() -> None:
    assert sleep_ns(0, 20 * MS, WARM_NS, BEAT) == 20 * MS - WARM_NS
    assert sleep_ns(0, 20 * MS, 2 * WARM_NS, BEAT) == 20 * MS - 2 * WARM_NS
