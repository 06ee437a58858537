"""Deterministic command lines and scripts for the benchmarks (not a benchmark).

``command_mix`` is what a frontend sends: many jogs and stops, moves, appended
sets, timed instructions, ``I!!``, numbers written in varied ways, and about
10% invalid lines. With ``distinct=True`` every period is made unique
(``1.0000001``, ``1.0000002``, ...), so no two lines and no two instructions
are alike and no cache can help.
"""

from __future__ import annotations

import itertools
import random
from collections.abc import Callable, Iterator

SEED = 20240601

_ROUND_VALUES = [str(v) for v in (10, 20, 25, 40, 50, 90, 100, 150, 200, 360, 500, 1000)]
_PERIODS = ["1", "1", "1", "2", "3", "1.5", "2.25", "4", "10", "1."]


def _value(rng: random.Random) -> str:
    """A move's value: mostly round numbers, sometimes written otherwise."""
    style = rng.random()
    if style < 0.55:
        return rng.choice(_ROUND_VALUES)
    if style < 0.75:
        return str(rng.randint(1, 2000))
    if style < 0.88:
        return f"{rng.randint(0, 400)}.{rng.randint(0, 99):02d}"
    if style < 0.94:
        return f"{rng.randint(1, 90)}."
    return f".{rng.randint(1, 999)}"


def _seconds(rng: random.Random) -> str:
    style = rng.random()
    if style < 0.5:
        return rng.choice(["0.5", "1", "2", "5.2", "10", ".25"])
    return f"{rng.randint(0, 20)}.{rng.randint(0, 999):03d}"


def _invalid(rng: random.Random, period: Callable[[], str]) -> str:
    """A line a careless frontend might send, wrong in one of many ways."""
    motor = rng.randint(0, 4)
    p = period()
    return rng.choice(
        [
            f"C!W!{motor},L,T,10,{p}",  # T is not a unit
            f"c!w!{motor},l,h,10,{p}",  # lower case
            f"C!{motor},L,H,1,{p}",  # action without wait mode
            f"C!W!{motor},L,H,1e3,{p}",  # exponent
            f"C!W!{motor},R,H,-5,{p}",  # sign
            f"C!W!{motor},R,H,10,0",  # period below 1
            f"C!W!5,L,D,10,{p}",  # the plier has no degree scale
            f"A!W!{motor},R,H,5,{p}|{motor},L,H,5,{p}",  # one motor twice
            f"M!D!{motor},R,U,5,{p}",  # U with a value
            f"C!W!{motor},R,H,10",  # four fields
            f"C!W!{motor},R,H,10,{p}|",  # empty instruction
            f"C!W! {motor},R,H,10,{p}",  # a space
            f"X!W!{motor},R,H,10,{p}",  # unknown action
            "X!!",  # unknown special action
        ]
    )


def _line(rng: random.Random, period: Callable[[], str]) -> str:
    kind = rng.random()
    motor = rng.randint(0, 5)
    if kind < 0.28:  # jog: move until told otherwise
        return f"M!D!{motor},{rng.choice('LR')},U,0,{period()}"
    if kind < 0.46:  # stop a jog
        return f"M!D!{motor},N,U,0,{period()}"
    if kind < 0.60:  # go somewhere, dropping what was planned
        unit = "H" if motor == 5 or rng.random() < 0.5 else "D"
        return f"C!W!{motor},{rng.choice('LR')},{unit},{_value(rng)},{period()}"
    if kind < 0.70:  # queue a coordinated move
        motors = rng.sample(range(5), rng.randint(2, 3))
        pieces = [f"{m},{rng.choice('LR')},H,{_value(rng)},{period()}" for m in motors]
        return f"A!W!{'|'.join(pieces)}"
    if kind < 0.78:  # timed
        return f"A!N!{motor},{rng.choice('LRN')},S,{_seconds(rng)},{period()}"
    if kind < 0.83:  # bare set: means C!W!
        return f"{motor},{rng.choice('LR')},H,{_value(rng)},{period()}"
    if kind < 0.90:
        return rng.choice(["I!!", "I!!", "I!!", "C!!"])
    return _invalid(rng, period)


def command_mix(count: int, seed: int = SEED, *, distinct: bool = False) -> list[str]:
    """``count`` command lines, the same for the same arguments."""
    rng = random.Random(seed)
    if distinct:
        counter = itertools.count(1)

        def period() -> str:
            return f"1.{next(counter):07d}"

        lines: list[str] = []
        while len(lines) < count:
            line = _line(rng, period)
            if "!!" not in line:  # specials are few and fixed: they cannot be distinct
                lines.append(line)
        return lines

    def usual_period() -> str:
        return rng.choice(_PERIODS)

    return [_line(rng, usual_period) for _ in range(count)]


def script(count: int, seed: int = SEED) -> Iterator[str]:
    """A ``halfstep simulate`` script of ``count`` timed lines, times increasing.

    Now and then a comment or a blank line, as in a hand-written script.
    """
    rng = random.Random(seed + 1)
    t_ms = 0
    commands = command_mix(count, seed)
    for number, command in enumerate(commands):
        t_ms += rng.choice((0, 1, 5, 20, 50, 100, 250))
        if number % 500 == 0:
            yield "# a comment line"
        yield f"{t_ms // 1000}.{t_ms % 1000:03d} {command}"
