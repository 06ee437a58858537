"""Cost per step through the GPIO driver, on a fake chip, beside the step budget.

The fake chip's ``set_values`` does nothing, so the figures are the driver's
own Python cost per step (choosing the phase, the call); a real libgpiod write
adds about 3 us on a Raspberry Pi 5 (../shared/design/realtime-notes.md).
Measured three ways:
- ``GpioRobot.step`` alone, for a ULN2003 motor and a STEP/DIR one;
- the whole path of a step through the step clock (``StepTimer.poll`` handing
  a run's steps to the GPIO driver, the run planned by the ``Session``), in virtual time;
- the same path with the simulated robot, as the baseline.
The budget: six motors at full speed (1 ms per half-step) make 6,000 steps a
second, so one step may cost at most 1/6000 s = 167 us of one core.

Then step lateness in real time (issue 21, "with ramps no worse than
without"): the same six runs of ``LATE_STEPS`` half-steps each, at about 1
ms per half-step, stepped by a ``StepTimer`` on the GPIO driver (fake chip)
in the step process's loop (sleep until ``SPIN_NS`` before the next wake-up,
or after a wait longer than 1 ms until a tenth of it before, at most 1 ms;
after a sleep, ``warm``: a poll with nothing due yet and the next wake-up's
lines written again as they are, and again ``SPIN_NS`` before the wake-up
after a longer spin; spin to the wake-up, poll), once at a constant rate and
once ramped (``accel = ACCEL`` on every motor), and at a constant rate
again as the control; rounds come in groups, one of each, the order
rotated through all six from one group to the next, so all see the same
machine. The verdict ("no worse") is a rank test at 5 %: ramped's p99
ranked among its group's three, against every order being as likely; the
control's ratios, ranks and pooled figure show what the machine alone
makes of the comparison (a stall of a few ms moves a pooled p99 by itself). Lateness is
``time.monotonic_ns()`` at the fake chip's first write of the driver call
that makes a step (one write for all the motors due at one wake-up where the
driver batches them) minus the step's due time; the steps of each round's
first ``START_NS`` are also shown apart (a motion's first wake-ups are late
for either kind).

Then the loop with and without the longer spin after a long wait
(``--long-spin-only``; without it: ``SPIN_NS`` before every wake-up), in
pairs of rounds: each loop's ramped and constant p99, and its share of the
time spinning.

Then the same in normal scheduling (``--normal-only``; no SCHED_FIFO, as for
a user without root or CAP_SYS_NICE): the kernel's default timer slack for
a normal thread (50 us: a sleep may end that late) against the none the
step process asks for (``realtime/scheduling.py``), in pairs of rounds.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import inspect
import itertools
import logging
import math
import os
import statistics
import time
from collections.abc import Iterator, Sequence
from typing import Any

from bench import heading, measure, ratio_row, row
from bench.fakechip import gpio_robot
from halfstep.config import TimingSettings
from halfstep.engine import ramp
from halfstep.engine.plan import Run, RunStarted
from halfstep.engine.session import Session
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.model import MOTORS, Motor
from halfstep.realtime.child import BEAT_S
from halfstep.realtime.scheduling import TimingMode, setup_scheduling
from halfstep.robots.base import StepDriver
from halfstep.robots.sim import SimRobot
from halfstep.robots.steps import StepTimer

try:
    from halfstep.realtime.child import sleep_ns as child_sleep_ns
except ImportError:  # an older tree: its loop slept until the spin
    child_sleep_ns = None  # type: ignore[assignment]
try:
    from halfstep.realtime.child import spin_before_ns
except ImportError:  # an older tree: it spun ``spin_us`` before each wake-up
    spin_before_ns = None  # type: ignore[assignment]

STEPS = 60_000
BUDGET_NS = 1e9 / 6_000  # six motors at 1 ms per half-step


def _steps(robot: StepDriver, motor: Motor) -> None:
    step = robot.step
    for k in range(STEPS):
        step(motor, 1, k)


def _batches(robot: Any) -> None:
    """``STEPS`` steps as batches of the six motors (one write for the five
    ULN2003 ones and the STEP edge, then the STEP line low)."""
    batch = robot.step_batch
    six = [(motor, 1, 0) for motor in MOTORS]
    for _ in range(STEPS // 6):
        batch(six)


def _through_clock(driver: StepDriver) -> None:
    session = Session(DEFAULT_ARM, 0)
    session.line(f"C!W!A,R,H,{STEPS // 6},1", 0)
    timer = StepTimer(driver)
    timer.execute(session.take_changes(), 0)
    while (wake := timer.next_wake_ns()) is not None:
        timer.poll(wake)


# Step lateness, ramps vs constant rate: the realtime bench's six jog rates.
INTERVALS_NS = (1_000_000, 1_030_000, 1_070_000, 1_110_000, 1_130_000, 1_170_000)
LATE_STEPS = 1_000  # per motor and round: about 1 s constant, 1.25 s ramped
ACCEL = 4_000  # half-steps/s**2: full rate (about 1,000/s) after 0.25 s and 125 steps
SPIN_NS = 60_000  # the step process's default spin_us
# Steps due this far or more from any step due at another instant: no other
# motor's write or bookkeeping stands between their wake-up and their write.
APART_NS = 30_000
# A motion's start: its first wake-ups come to a cold path.
START_NS = 100_000_000
ROUNDS = 12  # groups of rounds: a multiple of six, so each order comes as often


class _Late:
    """The GPIO driver, noting how late each step reaches the chip: the time
    of the first write of the call that makes it, minus its due time. At the
    write it only notes the time (two list appends, no object made): the
    lateness is computed once the round is over (``lateness``), so the
    steps a poll makes after that write are not held up by the bench."""

    def __init__(self) -> None:
        self.robot = gpio_robot(opened=False, on_write=self._written)
        self.name = self.robot.name
        self._told: int | Sequence[tuple[Motor, int, int]] | None = None  # not yet written
        self._times: list[int] = []  # of each call's first write
        self._steps: list[int | Sequence[tuple[Motor, int, int]]] = []  # what it made
        if hasattr(self.robot, "step_batch"):  # not in the tree before batches
            self.step_batch = self._step_batch
            self.prepare_batch = self.robot.prepare_batch
        if hasattr(self.robot, "refresh"):  # nor before the warm poll's refresh
            self.refresh = self.robot.refresh

    def _written(self, values: dict[int, object]) -> None:
        told = self._told
        if told is None:
            return
        self._times.append(time.monotonic_ns())
        self._told = None
        self._steps.append(told)

    def lateness(self) -> list[tuple[int, int]]:
        """Each step's due instant and lateness (ns), in the order made."""
        late: list[tuple[int, int]] = []
        for at, told in zip(self._times, self._steps, strict=True):
            if isinstance(told, int):
                late.append((told, at - told))
            else:
                late.extend((due, at - due) for _, _, due in told)
        return late

    def open(self) -> None:
        self.robot.open()

    def step(self, motor: Motor, direction: int, due_ns: int) -> None:
        self._told = due_ns
        self.robot.step(motor, direction, due_ns)

    def _step_batch(self, steps: Sequence[tuple[Motor, int, int]]) -> None:
        self._told = steps
        self.robot.step_batch(steps)

    def idle(self, motor: Motor) -> None:
        self.robot.idle(motor)

    def idle_all(self) -> None:
        self.robot.idle_all()

    def reinit(self) -> None:
        self.robot.reinit()

    def close(self) -> None:
        self.robot.close()


def _runs(t0: int, ramped: bool, steps: int) -> list[Run]:
    runs = []
    a = ramp.accel_per_ns2(ACCEL)
    for i, (motor, interval) in enumerate(zip(MOTORS, INTERVALS_NS, strict=True)):
        if ramped:
            (motion,) = ramp.move(ramp.at_rest(t0), 1, steps, interval, a)
            runs.append(Run(i + 1, motor, 1, motion.time_of_step(1), interval, steps, motion))
        else:
            runs.append(Run(i + 1, motor, 1, t0 + interval, interval, steps))
    return runs


def _step_timer(driver: Any) -> StepTimer:
    """A ``StepTimer`` as the registry builds it on the step process's
    clock: told that clock, so a poll also makes the steps that come due
    while it writes, and able to wait on it for a step due just after a
    wake-up's; an older tree's has no such parameters."""
    parameters = inspect.signature(StepTimer).parameters
    if "spin_until" in parameters:
        from halfstep.robots.wakeups import spin_on

        clock = time.monotonic_ns
        return StepTimer(driver, clock_ns=clock, spin_until=spin_on(clock))
    if "clock_ns" in parameters:
        return StepTimer(driver, clock_ns=time.monotonic_ns)
    return StepTimer(driver)


def _spin_before_ns(now_ns: int, wake_ns: int, spin_ns: int) -> int:
    """How long before ``wake_ns`` the step process stops sleeping (an
    older tree's loop: ``spin_ns`` before it)."""
    if spin_before_ns is None:
        return spin_ns
    return spin_before_ns(now_ns, wake_ns, spin_ns)


def _sleep_ns(now_ns: int, wake_ns: int, spin_ns: int) -> int:
    """How long the step process sleeps before ``wake_ns`` (an older tree's
    loop: until ``spin_ns`` before it)."""
    if child_sleep_ns is None:
        return max(0, wake_ns - now_ns - spin_ns)
    return child_sleep_ns(now_ns, wake_ns, spin_ns, int(BEAT_S * 1e9))


def apart_lateness(late: list[tuple[int, int]]) -> list[int]:
    """The lateness of the steps due ``APART_NS`` or more from any step
    due at another instant (steps due at one instant are one write)."""
    instants = sorted({due for due, _ in late})
    index = {due: i for i, due in enumerate(instants)}
    apart = []
    for due, lateness in late:
        i = index[due]
        before = instants[i - 1] if i else None
        after = instants[i + 1] if i + 1 < len(instants) else None
        if (before is None or due - before >= APART_NS) and (
            after is None or after - due >= APART_NS
        ):
            apart.append(lateness)
    return apart


Round = list[tuple[int, int]]  # each step's due instant and lateness (ns)


def _lateness_round(
    ramped: bool, steps: int, long_spin: bool = True, spun: list[tuple[int, int]] | None = None
) -> Round:
    """One round, in the step process's loop (``realtime/child.py``): poll,
    sleep as long as it would (after a long wait, until a tenth of it
    before the wake-up; ``long_spin=False``: ``SPIN_NS`` before every
    wake-up), warm, spin the rest to the wake-up. ``spun`` is given the
    round's time spinning and its whole time (ns)."""
    driver = _Late()
    timer = _step_timer(driver)
    timer.open()
    clock = time.monotonic_ns
    began = clock()
    t0 = began + 20_000_000
    timer.execute([RunStarted(r) for r in _runs(t0, ramped, steps)], clock())
    warm = getattr(timer, "warm", timer.poll)  # an older tree's: a poll
    spinning = 0
    while True:
        timer.poll(clock())
        wake = timer.next_wake_ns()
        if wake is None:
            break
        now = clock()
        spin = _spin_before_ns(now, wake, SPIN_NS) if long_spin else SPIN_NS
        pause = _sleep_ns(now, wake, spin)
        if pause > 0:
            time.sleep(pause / 1e9)
        spin_from = clock()
        if wake - spin_from <= spin:
            if pause > 0:
                # Nothing due yet: warms the path, as the step process does
                # (which goes round first if the warm-up ended a run).
                if warm(clock()):
                    spinning += clock() - spin_from
                    continue
                if spin > SPIN_NS:  # a long spin: warmed again as its last SPIN_NS begin
                    while clock() < wake - SPIN_NS:
                        pass
                    warm(clock())
            while clock() < wake:
                pass
            spinning += clock() - spin_from
    timer.close()
    if spun is not None:
        spun.append((spinning, clock() - began))
    return driver.lateness()


def _percentile(values: Sequence[float], p: float) -> float:
    ordered = sorted(values)
    return float(ordered[min(len(ordered) - 1, int(p * len(ordered)))])


@contextlib.contextmanager
def _as_the_step_process(fifo: bool = True) -> Iterator[TimingMode]:
    """SCHED_FIFO where permitted (``fifo``) and what start-up made frozen
    out of the garbage collector, as the step process has them
    (realtime/child.py), until the block is over; the mode had."""
    mode = setup_scheduling(TimingSettings()) if fifo else TimingMode.NORMAL
    gc.collect()
    gc.freeze()
    try:
        yield mode
    finally:
        gc.unfreeze()
        if mode is TimingMode.FIFO:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


# Each group's three rounds (constant, ramped, constant again), in each of
# the six orders in turn: no kind always comes first, last or after another.
ORDERS = tuple(itertools.permutations(("constant", "ramped", "again")))


def lateness(
    rounds: int = ROUNDS, steps: int = LATE_STEPS
) -> tuple[str, list[Round], list[Round], list[Round]]:
    """Step due instants and lateness (ns) per round, constant, ramped and
    constant again (the control: the same code against itself, which shows
    what the machine alone makes of a comparison), in ``rounds`` groups of
    one round of each, the group's order taken from ``ORDERS`` in turn, as
    the step process runs (``_as_the_step_process``); the mode had."""
    made: dict[str, list[Round]] = {"constant": [], "ramped": [], "again": []}
    with _as_the_step_process() as mode:
        for group in range(rounds):
            for kind in ORDERS[group % len(ORDERS)]:
                made[kind].append(_lateness_round(kind == "ramped", steps))
    return mode.value, made["constant"], made["ramped"], made["again"]


def ranks(groups: Sequence[Sequence[float]], which: int) -> list[float]:
    """The rank of each group's ``which``-th figure among the group's
    (1: the lowest; tied figures share their mean rank)."""
    out = []
    for figures in groups:
        x = figures[which]
        below = sum(y < x for y in figures)
        equal = sum(y == x for y in figures)  # x itself among them
        out.append(below + (equal + 1) / 2)
    return out


def rank_test(ranks_: Sequence[float], kinds: int = 3) -> float:
    """The one-sided p-value that a kind is later than the others, from its
    rank in each group of ``kinds`` rounds: how likely a rank sum at least
    this high is if every order of a group is as likely (no kind later
    than another). Exact: the sum of uniform ranks, by convolution (a tie's
    half rank rounds down: the test never errs toward "later")."""
    counts = {0: 1}
    for _ in ranks_:
        step: dict[int, int] = {}
        for total, ways in counts.items():
            for r in range(1, kinds + 1):
                step[total + r] = step.get(total + r, 0) + ways
        counts = step
    observed = sum(math.floor(r) for r in ranks_)
    return sum(w for total, w in counts.items() if total >= observed) / kinds ** len(ranks_)


def verdict(ranks_: Sequence[float]) -> str:
    """Whether a kind is later than the other two rounds of its groups: the
    rank test at 5 %. The ranks within a group, not a pooled figure, because
    a stall of the machine (a few ms, every motor's steps late) lands in
    whichever round it hits and moves a pooled p99 by itself (the control,
    a second constant round, shows by how much)."""
    p = rank_test(ranks_)
    mean = sum(ranks_) / max(1, len(ranks_))
    found = "later" if p < 0.05 else "not later"
    return f"{found}: mean rank {mean:.2f} of 3 (2: as the others), rank test p = {p:.2f}"


DEFAULT_SLACK_NS = 50_000  # the kernel's timer slack for a normal thread
NORMAL_ROUNDS = 6


def normal(rounds: int = NORMAL_ROUNDS) -> None:
    """Step lateness in normal scheduling (no SCHED_FIFO: a user without
    root or CAP_SYS_NICE), with the kernel's default timer slack against
    the none the step process asks for: ``rounds`` pairs, the order swapped
    each pair, each a constant and a ramped round."""
    try:
        from halfstep.realtime.scheduling import TIMER_SLACK_NS, set_timer_slack_ns
    except ImportError:  # an older tree: it kept the default slack
        print("  (this tree sets no timer slack)")
        return
    heading("StepTimer + GPIO driver (fake chip): step lateness in normal scheduling, timer slack")
    late: dict[tuple[int, bool], list[int]] = {}
    with _as_the_step_process(fifo=False):
        try:
            for pair in range(rounds):
                slacks = (DEFAULT_SLACK_NS, TIMER_SLACK_NS)
                for slack in slacks if pair % 2 == 0 else slacks[::-1]:
                    if not set_timer_slack_ns(slack):
                        print("  (the kernel takes no timer slack here)")
                        return
                    for ramped in (False, True):
                        rnd = _lateness_round(ramped, LATE_STEPS)
                        late.setdefault((slack, ramped), []).extend(x for _, x in rnd)
        finally:
            set_timer_slack_ns(TIMER_SLACK_NS)
    for ramped in (False, True):
        kind = f"ramped, accel {ACCEL:,}" if ramped else "constant rate"
        for slack in (DEFAULT_SLACK_NS, TIMER_SLACK_NS):
            v = late[(slack, ramped)]
            label = f"{kind}, slack {slack:,} ns"
            print(
                f"  {label:<36} p50 {_percentile(v, 0.5) / 1000:5.1f} us"
                f"   p90 {_percentile(v, 0.9) / 1000:5.1f} us"
                f"   p99 {_percentile(v, 0.99) / 1000:6.1f} us"
            )
        for p in (0.5, 0.99):
            ratio = _percentile(late[(TIMER_SLACK_NS, ramped)], p) / max(
                1.0, _percentile(late[(DEFAULT_SLACK_NS, ramped)], p)
            )
            print(ratio_row(f"{kind}: p{p * 100:.0f}, no slack / default", ratio))


LONG_SPIN_ROUNDS = 15


def long_spin(rounds: int = LONG_SPIN_ROUNDS) -> None:
    """What the long spin after a long wait (``child.spin_before_ns``)
    buys, and costs: ``rounds`` pairs, the loop with it and without it
    (``SPIN_NS`` before every wake-up) in swapped order, each a constant
    and a ramped round; the ramped/constant p99 ratio of each loop, and the
    share of the time it spins."""
    if spin_before_ns is None:
        print("  (this tree has no long spin)")
        return
    heading("StepTimer + GPIO driver (fake chip): step lateness with and without the long spin")
    late: dict[tuple[bool, bool], list[list[int]]] = {}
    spun: dict[tuple[bool, bool], list[tuple[int, int]]] = {}
    with _as_the_step_process() as mode:
        for pair in range(rounds):
            for with_long in (True, False) if pair % 2 == 0 else (False, True):
                for ramped in (False, True) if pair % 4 < 2 else (True, False):
                    kind = (with_long, ramped)
                    rnd = _lateness_round(ramped, LATE_STEPS, with_long, spun.setdefault(kind, []))
                    late.setdefault((with_long, ramped), []).append([x for _, x in rnd])
    print(f"  {rounds} pairs ({mode.value}); load average {_load()} at the end")
    for with_long in (False, True):
        name = "long spin" if with_long else "no long spin"
        constant, ramped = late[(with_long, False)], late[(with_long, True)]
        pooled = [_percentile([x for r in k for x in r], 0.99) for k in (constant, ramped)]
        share = [
            sum(s for s, _ in spun[(with_long, r)]) / sum(t for _, t in spun[(with_long, r)])
            for r in (False, True)
        ]
        print(
            f"  {name:<13} p99 constant {pooled[0] / 1000:5.1f} us,"
            f" ramped {pooled[1] / 1000:5.1f} us   spinning {share[0]:5.1%} and"
            f" {share[1]:5.1%} of the time"
        )
        ratios = pair_ratios(constant, ramped, 0.99)
        print(
            f"  {'':<13} p99 ramped / constant: pooled {pooled[1] / max(1.0, pooled[0]):.2f}x,"
            f" by pair {_spread(ratios)}"
        )
        no_later = sum(x <= 1 for x in ratios)
        print(
            f"  {'':<13} ramped no later in {no_later} of {len(ratios)}"
            f" (sign test, two-sided: p = {sign_test(no_later, len(ratios)):.2f})"
        )


def pair_ratios(constant: list[list[int]], ramped: list[list[int]], p: float) -> list[float]:
    """Each pair's ramped percentile ``p`` over its constant one, sorted."""
    return sorted(
        _percentile(r, p) / max(1.0, _percentile(c, p))
        for c, r in zip(constant, ramped, strict=True)
    )


def sign_test(wins: int, n: int) -> float:
    """The two-sided sign test's p-value for ``wins`` of ``n`` pairs: how
    likely a split at least this uneven is if neither kind is later (a
    large p: the pairs cannot tell the kinds apart)."""
    if n == 0:
        return 1.0
    tail = min(wins, n - wins)
    return min(1.0, 2 * sum(math.comb(n, k) for k in range(tail + 1)) / 2**n)


def _load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def _spread(ratios: list[float]) -> str:
    """Median, quartiles and range of sorted ``ratios``."""
    q1, q3 = _percentile(ratios, 0.25), _percentile(ratios, 0.75)
    return (
        f"median {statistics.median(ratios):.2f}x, quartiles {q1:.2f}x to {q3:.2f}x,"
        f" range {ratios[0]:.2f}x to {ratios[-1]:.2f}x"
    )


def _lateness_rows(
    mode: str, constant_rounds: list[Round], ramped_rounds: list[Round], again_rounds: list[Round]
) -> None:
    constant = [[late for _, late in r] for r in constant_rounds]
    ramped = [[late for _, late in r] for r in ramped_rounds]
    again = [[late for _, late in r] for r in again_rounds]
    heading(f"StepTimer + GPIO driver (fake chip): step lateness, ramps vs constant ({mode})")
    print(
        f"  {len(constant)} groups of three rounds (constant, ramped, constant again),"
        f" in turn in each order; load average {_load()} at the end"
    )
    kinds = (
        ("constant rate", constant),
        (f"ramped, accel {ACCEL:,}", ramped),
        ("constant again", again),
    )
    for label, rounds in kinds:
        pooled = [x for r in rounds for x in r]
        p50, p99 = _percentile(pooled, 0.5), _percentile(pooled, 0.99)
        each = ", ".join(f"{_percentile(r, 0.99) / 1000:.0f}" for r in rounds)
        print(
            f"  {label:<22} {len(pooled):>7,} steps   p50 {p50 / 1000:6.1f} us"
            f"   p99 {p99 / 1000:7.1f} us   max {max(pooled) / 1000:8.1f} us"
        )
        print(f"  {'':<22} p99 of each round (us): {each}")
    by_group: dict[float, list[list[float]]] = {}
    for p in (0.99, 0.9):
        groups = by_group[p] = [
            [_percentile(r, p) for r in group]
            for group in zip(constant, ramped, again, strict=True)
        ]
        for which, name, rounds in ((1, "ramped", ramped), (2, "again", again)):
            ratios = pair_ratios(constant, rounds, p)
            print(f"  {f'p{p * 100:.0f}, {name} / constant, by group':<44} {_spread(ratios)}")
            print(
                f"  {f'p{p * 100:.0f}, {name} among its group':<44} {verdict(ranks(groups, which))}"
            )
    pooled_c = _percentile([x for r in constant for x in r], 0.99)
    for name, rounds in (("ramped", ramped), ("again", again)):
        pooled = _percentile([x for r in rounds for x in r], 0.99)
        print(ratio_row(f"p99, {name} / constant, all rounds pooled", pooled / max(1.0, pooled_c)))
    print(
        f"  {'p99 with ramps no worse than without':<44}"
        f" {verdict(ranks(by_group[0.99], 1))}   (target: not later)"
    )
    # The same, for the steps no other instant is near: what a ramped step
    # costs, apart from how the motion's steps fall beside other motors'.
    apart = {}
    for label, rounds in (("constant", constant_rounds), ("ramped", ramped_rounds)):
        kept = [x for r in rounds for x in apart_lateness(r)]
        share = len(kept) / max(1, sum(len(r) for r in rounds))
        apart[label] = _percentile(kept, 0.99)
        print(
            f"  steps {APART_NS // 1000} us or more from any other instant, {label:<8}"
            f" {share:6.1%} of them   p99 {apart[label] / 1000:7.1f} us"
        )
    print(
        ratio_row(
            "p99 of those, ramped / constant, pooled",
            apart["ramped"] / max(1.0, apart["constant"]),
        )
    )
    # A motion's first wake-ups are late for either kind (the path is cold
    # after the round's start); a ramp has many more steps in them. Counted
    # from each round's first step.
    started = {}
    for label, rounds in (("constant", constant_rounds), ("ramped", ramped_rounds)):
        first, later = [], []
        for r in rounds:
            began = min(due for due, _ in r)
            for due, late in r:
                (first if due - began < START_NS else later).append(late)
        started[label] = _percentile(later, 0.99)
        print(
            f"  first {START_NS // 1_000_000} ms of each round, {label:<8}"
            f" {len(first) / max(1, len(first) + len(later)):6.1%} of the steps"
            f"   p50 {_percentile(first, 0.5) / 1000:5.1f} us"
            f"   p99 of the rest {started[label] / 1000:5.1f} us"
        )
    print(
        ratio_row(
            f"p99 past the first {START_NS // 1_000_000} ms, ramped / constant",
            started["ramped"] / max(1.0, started["constant"]),
        )
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.gpio", description=__doc__)
    parser.add_argument(
        "--rounds", type=int, default=ROUNDS, help="lateness rounds of each kind (groups of three)"
    )
    parser.add_argument("--lateness-only", action="store_true", help="skip the cost per step")
    parser.add_argument(
        "--long-spin-only",
        action="store_true",
        help="only the lateness with and without the long spin after a long wait",
    )
    parser.add_argument(
        "--normal-only",
        action="store_true",
        help="only the lateness in normal scheduling, the default timer slack against none",
    )
    args = parser.parse_args(argv or [])
    # A stall shifts a run and says so at WARNING: not news here (the figures are).
    logging.getLogger("halfstep.robots.steps").setLevel(logging.ERROR)
    if args.normal_only:
        normal()
        return
    if args.long_spin_only:
        long_spin()
        return
    if not args.lateness_only:
        _cost()
    _lateness_rows(*lateness(args.rounds))
    if not args.lateness_only:
        long_spin()
        normal()


def _cost() -> None:
    heading("GPIO driver: cost per step (fake chip)")
    robot = gpio_robot()
    uln = measure(lambda: _steps(robot, Motor.BASE), STEPS)
    stepdir = measure(lambda: _steps(robot, Motor.PLIER), STEPS)
    print(row("GpioRobot.step, ULN2003 (one write)", uln, "step"))
    print(row("GpioRobot.step, STEP/DIR (two writes)", stepdir, "step"))
    if hasattr(robot, "step_batch"):
        six = measure(lambda: _batches(robot), STEPS)
        print(row("GpioRobot.step_batch, 6 motors (two writes)", six, "step"))
    gpio_path = measure(lambda: _through_clock(gpio_robot()), STEPS, repeat=5)
    sim_path = measure(lambda: _through_clock(SimRobot()), STEPS, repeat=5)
    print(row("step clock + GPIO driver, 6 motors", gpio_path, "step"))
    print(row("step clock + simulated robot (baseline)", sim_path, "step"))
    print(ratio_row("GPIO path / simulated path", gpio_path.median / sim_path.median))
    print(f"  {'budget, 6 motors at 1 ms per half-step':<44} {BUDGET_NS / 1000:10.1f} us/step")
    share = 100 * gpio_path.median / BUDGET_NS
    print(f"  {'GPIO path, share of the budget':<44} {share:10.1f} %")


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
