"""Parsing: lines per second of ``protocol.parse`` beside a bare split.

The baseline is the least any reader of this language must do: split each line
at ``|`` and each piece at ``,``. ``parse`` does that and also checks every
rule of docs/protocol.md section 2 and builds typed commands; the target is to
stay within 4x of the bare split.

Two mixes of 20,000 lines (bench/mixes.py): a realistic one, in which lines
repeat as they do from a frontend, and one in which every line and every
instruction is distinct. Each is parsed with the parser's caches as shipped and
with every cache turned off (sizes set to 0), so the cold cost shows too. The
caches are emptied before each repetition: what they save comes only from
repetition within the 20,000 lines. The three measurements are interleaved,
repetition by repetition, so a busy machine slows all of them alike; the ratio
of the best times is the one least disturbed by other load.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from bench import Timing, heading, human_ns, measure, ratio_row, row
from bench.mixes import command_mix
from halfstep.errors import ProtocolError
from halfstep.protocol import parser
from halfstep.protocol.parser import parse

LINES = 20_000
REPEAT = 9


def bare_split(lines: list[str]) -> None:
    for line in lines:
        for piece in line.split("|"):
            piece.split(",")


def parse_all(lines: list[str]) -> None:
    for line in lines:
        try:  # noqa: SIM105 - contextlib.suppress would cost more than some parses
            parse(line)
        except ProtocolError:
            pass


@contextlib.contextmanager
def caches_off() -> Iterator[None]:
    """Every ``_..._CACHE_SIZE`` of the parser set to 0, its caches emptied."""
    sizes = {name: value for name, value in vars(parser).items() if name.endswith("_CACHE_SIZE")}
    clear_caches()
    try:
        for name in sizes:
            setattr(parser, name, 0)
        yield
    finally:
        for name, value in sizes.items():
            setattr(parser, name, value)
        clear_caches()


def clear_caches() -> None:
    for name, value in vars(parser).items():
        if name.endswith("_CACHE") and isinstance(value, dict):
            value.clear()


def caches() -> list[str]:
    return sorted(name for name in vars(parser) if name.endswith("_CACHE_SIZE"))


def _per_line(timing: Timing) -> str:
    return f"{1e9 / timing.best:,.0f} lines/s at best"


def bench_mix(title: str, lines: list[str]) -> dict[str, float]:
    """Split, parse with caches, parse without: interleaved, so load hits all three."""
    print(f"  {title}: {len(lines):,} lines, {len(set(lines)) / len(lines):.0%} distinct")
    ops = len(lines)
    samples: dict[str, list[float]] = {"split": [], "cached": [], "uncached": []}
    for _ in range(REPEAT):
        samples["split"] += measure(lambda: bare_split(lines), ops, 1).samples
        clear_caches()  # what the caches save comes from repetition within the mix
        samples["cached"] += measure(lambda: parse_all(lines), ops, 1).samples
        with caches_off():
            samples["uncached"] += measure(lambda: parse_all(lines), ops, 1).samples
    split, warm, cold = (Timing(tuple(samples[k])) for k in ("split", "cached", "uncached"))
    print(row("bare split('|') + split(',')", split, "line"))
    print(row("parse, caches as shipped", warm, "line") + f"   {_per_line(warm)}")
    print(row("parse, every cache off", cold, "line") + f"   {_per_line(cold)}")
    ratios = {}
    for name, timing in (("caches as shipped", warm), ("every cache off", cold)):
        best, median = timing.best / split.best, timing.median / split.median
        ratios[name] = best
        print(ratio_row(f"parse / split, {name}", best, f"of bests; {median:.2f}x of medians"))
    return ratios


def main() -> None:
    heading("parse: protocol.parse vs a bare split (target: within 4x)")
    names = ", ".join(caches()) or "none"
    print(f"  parser caches: {names}")
    bench_mix("realistic mix", command_mix(LINES))
    bench_mix("all-distinct mix", command_mix(LINES, distinct=True))
    one = ["A!W!2,R,H,150,1|3,L,H,150,1"] * 1000
    timing = measure(lambda: parse_all(one), len(one), REPEAT)
    print(f"  one line over and over ({one[0]}): median {human_ns(timing.median)}/line")


if __name__ == "__main__":
    main()
