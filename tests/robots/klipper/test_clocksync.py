"""Host time and MCU ticks (src/halfstep/robots/klipper/clocksync.py)."""

from __future__ import annotations

import random

from halfstep.robots.klipper.clocksync import ClockSync

MS = 1_000_000


def test_extend_reads_32_bits_near_the_estimate() -> None:
    sync = ClockSync(16_000_000)
    sync.start(0, 0, (5 << 32) + 100)
    assert sync.extend(100, 0) == (5 << 32) + 100
    # Just after a wrap, the low bits are small and the tick is in the next epoch.
    wrap_ns = ((1 << 32) - 100) * 1000 // 16
    assert sync.extend(50, wrap_ns + 10_000) == (6 << 32) + 50
    # Just before it, large low bits stay in this epoch.
    assert sync.extend(0xFFFFFF00, wrap_ns - 10_000) == (5 << 32) + 0xFFFFFF00


def test_rate_is_fitted_and_slow_answers_do_not_pull_the_offset() -> None:
    freq = 16_000_000
    true_rate = freq * (1 + 40e-6) / 1e9  # a crystal 40 ppm fast
    sync = ClockSync(freq)
    rng = random.Random(1)
    base = 7 << 32
    sync.start(0, 200_000, base + int(100_000 * true_rate))
    for k in range(1, 40):
        sent = k * 100 * MS
        # Most answers take 0.2 ms; some are held up 2 ms on the way back.
        back = 2 * MS if rng.random() < 0.3 else 100_000
        read_at = sent + 100_000
        sync.add(sent, read_at + back, (base + int(read_at * true_rate)) % (1 << 32))
    assert abs(sync.rate / true_rate - 1) < 2e-6
    now = 40 * 100 * MS
    assert abs(sync.tick_at(now) - (base + now * true_rate)) < 0.02 * freq / 1000  # 20 us
    assert abs(sync.ns_at(sync.tick_at(now)) - now) <= 1
