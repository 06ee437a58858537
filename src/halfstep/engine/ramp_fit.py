"""A ramped run as Klipper ``queue_step`` commands (decisions.md section 8), pure.

Klipper's MCU makes a step queue of ``queue_step(interval, count, add)``
segments: each step is ``interval`` ticks after the one before, and the
interval grows by ``add`` after each step. A ramp's exact step times
(``halfstep.engine.ramp``) cannot all be met in that encoding, so each step
is put on a tick no later than its exact one, at most ``max_error`` earlier,
and never more than half its exact interval earlier (so the order and the
spacing of the steps survive). Counts are split at 65,535 (a uint16), ``add``
stays an int16, ``interval`` a uint32.

How the fit works. For each segment, the ticks a step may take form a
window ``lo[i] <= tick <= hi[i]``; a segment with a given ``add`` fits its
first n steps if one interval puts every one of them inside its window (an
intersection of n integer ranges, extended step by step). ``add`` is first
the previous segment's, then (when that fits fewer than three steps, as near
rest) the second difference of the step before and the next two, then
guessed from the second difference of the exact ticks over a doubling span;
the guess that fits the most steps wins. The
exact ticks of a phase are computed once each, shared by its segments. A
cruise (a whole number of ns per step) is fitted in O(1) whatever its count:
its exact ticks are linear, so the error of a constant interval grows
linearly and its limit is one division.

The Klipper driver fits its ramped runs with it (``robots/klipper/fitting.py``,
``RampTicks``), and the avr driver (``robots/avr/driver.py``) sends these
segments too, its firmware's runs having the same ``add``; this module
imports nothing from ``halfstep.robots``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from fractions import Fraction

from halfstep.engine.ramp import NS_PER_S, Phase, RampRun

# Klipper's queue_step: count is a uint16, add an int16, interval a uint32.
MAX_SEGMENT_COUNT = 0xFFFF
MIN_ADD, MAX_ADD = -(1 << 15), (1 << 15) - 1
MAX_INTERVAL = (1 << 32) - 1
DEFAULT_MAX_ERROR_NS = 25_000  # section 8: early by at most max_error_us (25)


@dataclass(frozen=True, slots=True)
class TickClock:
    """ns to MCU ticks, exactly: ``tick(t) = origin_tick + (t - origin_ns) * freq / 1e9``.

    ``freq`` is ticks per second (``CLOCK_FREQ``, or a measured rate as a
    ``Fraction``). Ticks are compared scaled by ``scale`` so that every step's
    exact tick is an integer.
    """

    origin_ns: int
    origin_tick: int
    freq: int | Fraction
    scale: int = field(init=False, repr=False, compare=False)
    _per_ns: int = field(init=False, repr=False, compare=False)  # scaled ticks per ns
    _origin: int = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        freq = Fraction(self.freq)
        if freq <= 0:
            raise ValueError(f"freq must be positive, got {self.freq}")
        object.__setattr__(self, "scale", freq.denominator * NS_PER_S)
        object.__setattr__(self, "_per_ns", freq.numerator)
        object.__setattr__(self, "_origin", self.origin_tick * self.scale)

    def scaled(self, t_ns: int) -> int:
        """``tick(t_ns) * scale``, an integer."""
        return self._origin + (t_ns - self.origin_ns) * self._per_ns

    def scaled_ns(self, duration_ns: int) -> int:
        """A duration in the same scaled ticks."""
        return duration_ns * self._per_ns


@dataclass(frozen=True, slots=True)
class Segment:
    """One ``queue_step``: its step i (0-based) is ``interval + i * add`` ticks after the last."""

    interval: int
    count: int
    add: int

    def tick(self, previous_tick: int, i: int) -> int:
        """The tick of step ``i`` (0-based) after ``previous_tick``: O(1)."""
        return previous_tick + (i + 1) * self.interval + self.add * (i * (i + 1) // 2)

    def last_tick(self, previous_tick: int) -> int:
        return self.tick(previous_tick, self.count - 1)


class _Window:
    """The ticks each step of one phase may take: ``lo[i] <= tick <= hi[i]``, filled as needed.

    Never late: ``hi = floor(exact)``. Early by at most ``max_error`` and by at
    most half the step's exact interval, less one tick of margin: ``lo =
    ceil(max(exact - max_error, (exact + previous exact) / 2 + 1))``, or ``hi``
    when that is later (on time is then the only choice). The bounds depend on the steps
    alone, so the segments of a phase share one window, moved on past each
    segment's steps (``advance``): each step's exact tick is computed once.
    """

    def __init__(
        self, phase: Phase, clock: TickClock, *, k: int, stop: int, before: int, error: int
    ) -> None:
        self.phase, self.clock, self.k, self.stop = phase, clock, k, stop
        self.scale = clock.scale
        self.error = error
        self.exact: list[int] = []
        self.lo: list[int] = []
        self.hi: list[int] = []
        self._before = before

    @property
    def before(self) -> int:
        """The exact (scaled) tick of the step before the window's first."""
        return self._before

    def advance(self, count: int) -> None:
        """Drop the first ``count`` steps (fitted): the window starts after them."""
        known = min(count, len(self.exact))
        if known:
            self._before = self.exact[known - 1]
            del self.exact[:known], self.lo[:known], self.hi[:known]
        if count > known:  # not filled (a cruise): the step before is computed
            self._before = self.clock.scaled(self.phase.step_ns(self.k + count - 1))
        self.k += count

    def fill(self, n: int) -> int:
        """Make the first ``n`` steps' bounds known; returns how many exist."""
        n = min(n, self.stop - self.k + 1)
        exact_list, lo_list, hi_list = self.exact, self.lo, self.hi
        if len(exact_list) >= n:
            return n
        scale, error = self.scale, self.error
        origin, per_ns = self.clock.scaled(0), self.clock.scaled_ns(1)  # scaled: linear in t
        before = exact_list[-1] if exact_list else self._before
        add_exact, add_lo, add_hi = exact_list.append, lo_list.append, hi_list.append
        for step in self.phase.steps_ns(self.k + len(exact_list), self.k + n):
            exact = origin + step * per_ns
            if exact - before < scale:
                raise ValueError("steps closer together than one MCU tick cannot be queued")
            hi = exact // scale
            lo = exact - error
            # One tick of margin on the half-interval bound: the MCU checks it
            # against ticks converted on its own side, which may differ from
            # these by a fraction of a tick.
            middle = (exact + before + 1) // 2 + scale
            lo = -(-(lo if lo > middle else middle) // scale)
            add_exact(exact)
            add_hi(hi)
            add_lo(lo if lo < hi else hi)
            before = exact
        return n


def _extend(window: _Window, previous: int, add: int, limit: int) -> tuple[int, int]:
    """The most steps one segment with ``add`` can make, and its interval.

    Step i (0-based) is at ``previous + (i + 1) * interval + add * i (i + 1) / 2``;
    the intervals that keep steps 0..i inside their windows are an integer
    range, narrowed step by step until it is empty.
    """
    low, high = 1, MAX_INTERVAL
    lo_list, hi_list = window.lo, window.hi
    known = window.fill(min(limit, 16))
    i = 0
    offset = previous  # previous + add * i (i + 1) / 2
    while True:
        # The steps whose bounds are known, then more of them (doubling).
        for n in range(i + 1, known + 1):  # n = i + 1
            bound = -((offset - lo_list[i]) // n)
            new_low = bound if bound > low else low
            bound = (hi_list[i] - offset) // n
            new_high = bound if bound < high else high
            if new_low > new_high:
                return i, high
            low, high, i = new_low, new_high, n
            offset += add * n
        if i >= limit:
            return i, high
        more = window.fill(min(limit, 2 * known))
        if more <= known:
            return i, high
        known = more


def _fit_ramp(window: _Window, previous: int, limit: int, guess: int) -> Segment:
    """A segment over changing intervals: the add that makes the most steps.

    ``guess`` (the add of the segment before, 0 for the first) is tried
    first; then adds estimated from the second difference of the exact ticks
    over spans doubling from about a quarter of the best count so far.
    """
    best_count, best_interval = _extend(window, previous, guess, limit)
    best_add = guess
    tried = {guess}

    def try_estimate(numerator: int, denominator: int) -> None:
        """Try the two whole adds nearest ``numerator / denominator`` (> 0);
        keep the one that fits most."""
        nonlocal best_count, best_interval, best_add
        for add in (numerator // denominator, -(-numerator // denominator)):
            if MIN_ADD <= add <= MAX_ADD and add not in tried:
                tried.add(add)
                count, interval = _extend(window, previous, add, limit)
                if count > best_count:
                    best_count, best_interval, best_add = count, interval, add

    if best_count < 3 and limit >= 2 and window.fill(2) == 2:
        # The spans below need three steps to start from: near rest, where
        # the intervals shrink fastest, the guess fits one or two. The second
        # difference of the step before and the next two is the add that
        # puts both on time (two steps always fit one segment).
        ex = window.exact
        try_estimate(ex[1] - 2 * ex[0] + window.before, window.scale)
    span = max(1, best_count // 4)
    while best_count < limit and best_count >= 2 * span + 1 and 2 * span + 1 <= limit:
        if window.fill(2 * span + 1) < 2 * span + 1:
            break
        ex = window.exact
        try_estimate(ex[2 * span] - 2 * ex[span] + ex[0], span * span * window.scale)
        span *= 2
    if best_count == 0:  # no interval fits (bounds clipped): take the step on time
        return Segment(window.hi[0] - previous, 1, 0)
    return Segment(best_interval, best_count, best_add)


def _fit_cruise(window: _Window, previous: int, step_scaled: int, limit: int) -> Segment:
    """A segment at a constant interval, in O(1): the exact ticks are linear."""
    window.fill(1)
    scale, first = window.scale, window.exact[0]
    error_later = min(window.error, step_scaled // 2)
    best: Segment | None = None
    for interval in {step_scaled // scale, -(-step_scaled // scale)}:
        tick0 = previous + interval
        if not (window.lo[0] <= tick0 <= window.hi[0]) or interval < 1:
            continue
        early0 = first - tick0 * scale
        drift = step_scaled - interval * scale  # early_i = early0 + i * drift
        if drift == 0:
            more = limit if early0 <= error_later else 0
        elif drift > 0:
            more = (error_later - early0) // drift
        else:
            more = early0 // -drift if early0 + drift <= error_later else 0
        count = min(limit, 1 + max(0, more))
        if best is None or count > best.count:
            best = Segment(interval, count, 0)
    if best is None:
        return Segment(window.hi[0] - previous, 1, 0)
    return best


def queue_steps(
    run: RampRun,
    clock: TickClock,
    *,
    previous_tick: int,
    previous_ns: int,
    first: int = 1,
    last: int | None = None,
    max_error_ns: int = DEFAULT_MAX_ERROR_NS,
) -> Iterator[Segment]:
    """``queue_step`` segments for steps ``first .. last`` of ``run`` (default: all).

    ``previous_tick`` is the tick the MCU's step clock stands at (the last
    step queued, or the ``reset_step_clock`` value), ``previous_ns`` the exact
    time of the step before ``first`` (or the run's start). Every step is at
    most ``max_error_ns`` early, never more than half its exact interval
    early, never late (section 8). A cruise segment costs O(1) whatever its
    count; a ramp costs O(its steps). Lazy: take what the MCU's queue holds.
    """
    if last is None:
        last = run.count if run.count is not None else 1 << 62
    error = clock.scaled_ns(max_error_ns)
    k, previous, before = first, previous_tick, clock.scaled(previous_ns)
    window: _Window | None = None
    add = 0
    while k <= last:
        if window is None or k > window.stop:
            add = 0
            phase = run.phase_of_step(k)
            end = phase.u_end
            stop = last if end is None else min(last, math.floor(end))
            window = _Window(phase, clock, k=k, stop=stop, before=before, error=error)
        phase, stop = window.phase, window.stop
        limit = min(MAX_SEGMENT_COUNT, stop - k + 1)
        cruise_ns = phase.cruise_interval_ns
        if cruise_ns is not None:
            step_scaled = clock.scaled_ns(cruise_ns)
            segment = _fit_cruise(window, previous, step_scaled, limit)
        else:
            segment = _fit_ramp(window, previous, limit, add)
        if not 1 <= segment.interval <= MAX_INTERVAL:
            raise ValueError(
                f"a step {segment.interval} ticks after the one before cannot be queued"
            )
        yield segment
        add = segment.add
        previous = segment.last_tick(previous)
        k += segment.count
        window.advance(segment.count)
        before = window._before
