"""Parsing: lines per second of ``protocol.parse`` beside a bare split, and the parser before.

The baseline is the least any reader of this language must do: split each line
at ``|`` and each piece at ``,``. ``parse`` does that and also checks every
rule of docs/protocol.md section 2 and builds typed commands; the target is to
stay within 4x of the bare split.

"Before" is the parser as it was until issue 11 (three caches, one of them
keyed by ``id(arm)``, and a fast path with checks of its own), read from git at
``BEFORE_COMMIT`` into a module of its own, used here only. "After" is
``protocol.Parser``. Both run in the same minutes on the same lines, so the
ratio between them holds however busy the machine is. The promise of issue 11:
a line never seen before is not more than 1.2x slower after than before.
``--before COMMIT`` reads another commit's parser instead (one whose
``protocol/parser.py`` has a module-level ``parse(line)``, as 59c482f's, issue
20's baseline, has).

Two mixes of 20,000 lines (bench/mixes.py): a realistic one, in which lines
repeat as they do from a frontend, and one in which every line and every
instruction is distinct. Each is parsed with the caches as shipped and with
every cache turned off, so the cold cost shows too. The caches are emptied
before each repetition: what they save comes only from repetition within the
20,000 lines. All measurements are interleaved, repetition by repetition, so a
busy machine slows all of them alike; the ratio of the best times is the one
least disturbed by other load.
"""

from __future__ import annotations

import argparse
import contextlib
import subprocess
import types
from collections.abc import Callable, Iterator
from pathlib import Path

from bench import Timing, heading, human_ns, measure, ratio_row, row
from bench.mixes import command_mix
from halfstep.errors import ProtocolError
from halfstep.protocol import Parser
from halfstep.protocol.model import Command

LINES = 20_000
REPEAT = 15

# The last commit with the parser before issue 11.
BEFORE_COMMIT = "850120c501198420e359e98dff6354ce41b7a681"
BEFORE_PATH = "src/halfstep/protocol/parser.py"


def load_before(commit: str = BEFORE_COMMIT) -> types.ModuleType:
    """The parser of ``commit``, as a module of its own (from git: needs a clone)."""
    root = Path(__file__).resolve().parent.parent
    try:
        source = subprocess.run(
            ["git", "show", f"{commit}:{BEFORE_PATH}"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError) as error:
        raise SystemExit(
            f"bench.parse reads the parser before from git ({commit[:7]}), "
            f"and could not: {error}; run it in a clone of the repository"
        ) from None
    module = types.ModuleType("bench_parser_before")
    exec(compile(source, f"{commit[:7]}:{BEFORE_PATH}", "exec"), module.__dict__)
    return module


def bare_split(lines: list[str]) -> None:
    for line in lines:
        for piece in line.split("|"):
            piece.split(",")


def parse_all(parse: Callable[[str], Command], lines: list[str]) -> None:
    for line in lines:
        try:  # noqa: SIM105 - contextlib.suppress would cost more than some parses
            parse(line)
        except ProtocolError:
            pass


class Before:
    """The parser before: its caches are module globals, sized and emptied by name."""

    def __init__(self, module: types.ModuleType) -> None:
        self.module = module

    def parse(self, line: str) -> Command:
        result: Command = self.module.parse(line)
        return result

    def clear(self) -> None:
        for name, value in vars(self.module).items():
            if name.endswith("_CACHE") and isinstance(value, dict):
                value.clear()

    @contextlib.contextmanager
    def caches_off(self) -> Iterator[None]:
        """Every ``_..._CACHE_SIZE`` set to 0, its caches emptied."""
        names = [name for name in vars(self.module) if name.endswith("_CACHE_SIZE")]
        sizes = {name: getattr(self.module, name) for name in names}
        self.clear()
        try:
            for name in names:
                setattr(self.module, name, 0)
            yield
        finally:
            for name, size in sizes.items():
                setattr(self.module, name, size)
            self.clear()


def _per_line(timing: Timing) -> str:
    return f"{1e9 / timing.best:,.0f} lines/s at best"


def bench_mix(title: str, lines: list[str], before: Before) -> dict[str, Timing]:
    """Split, and each parser with and without its caches: interleaved, so load hits all."""
    print(f"  {title}: {len(lines):,} lines, {len(set(lines)) / len(lines):.0%} distinct")
    ops = len(lines)
    samples: dict[str, list[float]] = {
        name: [] for name in ("split", "before", "before cold", "after", "after cold")
    }
    for _ in range(REPEAT):
        samples["split"] += measure(lambda: bare_split(lines), ops, 1).samples
        before.clear()  # what the caches save comes from repetition within the mix
        samples["before"] += measure(lambda: parse_all(before.parse, lines), ops, 1).samples
        with before.caches_off():
            samples["before cold"] += measure(
                lambda: parse_all(before.parse, lines), ops, 1
            ).samples
        warm = Parser().parse  # a fresh parser: an empty cache
        samples["after"] += measure(lambda warm=warm: parse_all(warm, lines), ops, 1).samples
        cold = Parser(cache_size=0).parse
        samples["after cold"] += measure(lambda cold=cold: parse_all(cold, lines), ops, 1).samples
    timings = {name: Timing(tuple(values)) for name, values in samples.items()}
    split = timings["split"]
    print(row("bare split('|') + split(',')", split, "line"))
    for name, label in (
        ("before", "before, caches as shipped"),
        ("before cold", "before, every cache off"),
        ("after", "after, cache as shipped"),
        ("after cold", "after, cache off"),
    ):
        timing = timings[name]
        print(row(label, timing, "line") + f"   {_per_line(timing)}")
    for name in ("before", "before cold", "after", "after cold"):
        timing = timings[name]
        best, median = timing.best / split.best, timing.median / split.median
        print(ratio_row(f"{name} / split", best, f"of bests; {median:.2f}x of medians"))
    for warmth in ("", " cold"):
        after, prior = timings["after" + warmth], timings["before" + warmth]
        best, median = after.best / prior.best, after.median / prior.median
        label = f"after / before{warmth or ', caches as shipped'}"
        print(ratio_row(label, best, f"of bests; {median:.2f}x of medians"))
    return timings


def main(argv: list[str] | None = None) -> None:
    options = argparse.ArgumentParser(prog="python -m bench.parse", description=__doc__)
    options.add_argument(
        "--before",
        metavar="COMMIT",
        default=BEFORE_COMMIT,
        help=f"the commit whose parser is 'before' (default {BEFORE_COMMIT[:7]}, issue 11's)",
    )
    commit = options.parse_args(argv).before
    heading("parse: protocol.parse vs a bare split (target: within 4x), and before vs after")
    before = Before(load_before(commit))
    print(f"  before: {commit[:7]}:{BEFORE_PATH}; after: protocol.Parser")
    bench_mix("realistic mix", command_mix(LINES), before)
    distinct = bench_mix("all-distinct mix", command_mix(LINES, distinct=True), before)
    slowdown = distinct["after"].best / distinct["before"].best
    verdict = "kept" if slowdown <= 1.2 else "NOT kept"
    print(f"  a line never seen before: {slowdown:.2f}x before's time (at most 1.2x: {verdict})")
    one = ["A!W!2,R,H,150,1|3,L,H,150,1"] * 1000
    for name, parse in (("before", before.parse), ("after", Parser().parse)):
        timing = measure(lambda parse=parse: parse_all(parse, one), len(one), REPEAT)
        print(f"  one line over and over ({one[0]}), {name}: median {human_ns(timing.median)}/line")


if __name__ == "__main__":
    main()
