"""Real-time benchmarks of ``halfstep serve``: the plan design beside the baseline.

Issue 8's table and issue 14's fairness figures, each measured on the design
of this tree and on the baseline (main before "Plan, then execute", commit
``harness.BASELINE_COMMIT``, in a temporary git worktree) in the same run,
one after the other, each in a fresh server, on the simulated arm (the GPIO
driver on a fake chip, its steps recorded in the step process):

- ``latency``: ``I!!`` round trip and step lateness, alone, under 50 x 100
  lines/s, and for the 10 s after a client wrote 4 MiB and closed;
- ``fairness``: lines answered a second with 50 clients pipelining, and a
  lone client's ``I!!`` meanwhile and under 200 busy WebSockets;
- ``cancel``: the last step after a cancel line's arrival;
- ``counters``: ``I!!`` after a random script in real time against the steps
  the driver made (every session ends with that check too).

Each target is printed with "met" or "NOT MET"; nothing is asserted. Every
load is on 127.0.0.1 and bounded in clients and time.

    .venv/bin/python -m bench.realtime              # about 6.5 minutes
    .venv/bin/python -m bench.realtime --quick      # about 80 s
    .venv/bin/python -m bench.realtime --only fairness --design new
    .venv/bin/python -m bench.realtime --only fairness --beside 34ac3e1   # a change's before, too
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import re
import tempfile
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from bench import heading
from bench.realtime.harness import (
    Figure,
    Session,
    baseline_tree,
    describe_machine,
    figure_table,
    load_average,
    new_design,
    run_session,
    tree_at,
)

MODULES = ("latency", "fairness", "cancel", "counters")


def main(argv: Sequence[str] | None = None, modules: Sequence[str] = MODULES) -> list[Figure]:
    parser = argparse.ArgumentParser(
        prog="python -m bench.realtime",
        description="Real-time benchmarks of halfstep serve, beside the baseline design.",
    )
    parser.add_argument("--quick", action="store_true", help="shorter runs, one round (~1 min)")
    parser.add_argument("--only", choices=MODULES, action="append", help="run only these")
    parser.add_argument(
        "--design",
        choices=("both", "new", "base"),
        default="both",
        help="both designs (default), or only this tree's or only the baseline",
    )
    parser.add_argument(
        "--rounds", type=int, help="sessions per design, alternating (default 2; 1 with --quick)"
    )
    parser.add_argument(
        "--config",
        metavar="TOML",
        help="a configuration file for both designs' serve (e.g. [timing] spin_us)",
    )
    parser.add_argument(
        "--beside",
        metavar="COMMIT",
        help="also a commit of this tree (after the rework), in each round between the "
        "two: its rows in the tables, not in the summary (a change's before and after)",
    )
    args = parser.parse_args(argv)
    serve_args = ["--config", str(Path(args.config).resolve())] if args.config else []
    chosen = [importlib.import_module(f"bench.realtime.{name}") for name in args.only or modules]
    rounds = args.rounds or (1 if args.quick else 2)
    started = time.monotonic()
    heading("Real-time: the plan design beside the baseline" + (" (quick)" if args.quick else ""))
    print(f"  {describe_machine()}; load average {load_average()}")
    print(
        f"  {rounds} round(s); each: one fresh server per design running "
        + ", ".join(m.__name__.rsplit(".", 1)[1] for m in chosen)
    )
    sessions: dict[str, list[Session]] = {"base": [], "beside": [], "new": []}
    with contextlib.ExitStack() as stack:
        temp = stack.enter_context(tempfile.TemporaryDirectory(prefix="halfstep-bench-"))
        base = stack.enter_context(baseline_tree())
        beside = None
        if args.beside:
            beside = stack.enter_context(tree_at(args.beside, "beside", f"at {args.beside}"))
        designs = [d for d in (base, beside, new_design()) if d is not None]
        if args.design != "both":
            designs = [d for d in designs if d.key in (args.design, "beside")]
        for round_ in range(rounds):
            for design in designs:
                bodies = {m.__name__: m.body(args.quick) for m in chosen}
                began = time.monotonic()
                session = run_session(
                    design, Path(temp), lambda server, b=bodies: _run_all(server, b), serve_args
                )
                sessions[design.key].append(session)
                print(
                    f"  round {round_ + 1}, {design.label}: {session.timing}; "
                    f"load average before {session.load_before}; "
                    f"{time.monotonic() - began:.0f} s"
                    + (f" ({session.raw['took']})" if session.raw else "")
                )
                if session.error:
                    print(f"    FAILED: {session.error}")
                for kind, count in _log_kinds(session.warnings).most_common(5):
                    print(f"    logged {count} x {kind[:130]}")
    figures: list[Figure] = []
    for module in chosen:
        heading(module.TITLE)
        figures.extend(module.report(_part(sessions, module.__name__), args.quick))
    figures.append(_counter_figure(sessions))
    figures.append(_late_cut_figure(sessions))
    heading("Summary: figure, baseline, plan, target (judged on the plan design)")
    figure_table(figures)
    print(f"  load average at the end {load_average()}")
    print(f"\nreal-time benchmarks: {time.monotonic() - started:.1f} s")
    return figures


def _run_all(server: Any, bodies: dict[str, Any]) -> dict[str, Any]:
    found = {}
    took = []
    for name, body in bodies.items():
        began = time.monotonic()
        found[name] = body(server)
        took.append(f"{name.rsplit('.', 1)[1]} {time.monotonic() - began:.0f} s")
    found["took"] = ", ".join(took)
    return found


def _log_kinds(lines: list[str]) -> Counter[str]:
    """Log lines at WARNING or above, by message with its numbers left out."""
    kinds: Counter[str] = Counter()
    for line in lines:
        # "2026-12-16 05:13:14,767 WARNING asyncio: socket.send() raised exception."
        message = line.split(" ", 2)[-1]
        kinds[re.sub(r"\d+", "N", message)] += 1
    return kinds


def _part(sessions: dict[str, list[Session]], name: str) -> dict[str, list[Session]]:
    """Each session with its ``raw`` narrowed to one benchmark's."""
    return {
        key: [replace(s, raw=None if s.raw is None else s.raw.get(name)) for s in found]
        for key, found in sessions.items()
        if found
    }


_CORRECTION = re.compile(r"made (\d+) half-steps of run \d+ where the plan counted (\d+)")


def _late_cut_figure(sessions: dict[str, list[Session]]) -> Figure:
    """The plan design's counter corrections: runs whose steps went past their cut."""

    def tally(key: str) -> str:
        found = sessions.get(key) or []
        if not found:
            return "-"
        extra = [
            int(m.group(1)) - int(m.group(2))
            for s in found
            for line in s.warnings
            if (m := _CORRECTION.search(line))
        ]
        if not extra:
            return "none"
        return f"{len(extra)} runs, <= {max(extra)} steps"

    return Figure(
        "counter corrections logged (steps made past a cut)",
        tally("base"),
        tally("new"),
        "(none expected with the lead; each is logged and corrected)",
        None,
    )


def _counter_figure(sessions: dict[str, list[Session]]) -> Figure:
    def tally(key: str) -> str:
        found = sessions.get(key) or []
        if not found:
            return "-"
        return f"{sum(s.counters_equal is True for s in found)}/{len(found)} equal"

    new = sessions.get("new") or []
    for found in sessions.values():
        for s in found:
            if s.counters_equal is False and s.record is not None:
                print(f"  {s.design.label}: I!! {s.counters} but made {s.record.positions}")
    return Figure(
        "counters vs steps, end of every session",
        tally("base"),
        tally("new"),
        "equal, always",
        bool(new) and all(s.counters_equal is True for s in new),
    )
