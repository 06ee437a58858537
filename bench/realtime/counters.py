"""Counters against steps: after a random script in real time, ``I!!`` equals what was made.

A script of random lines (``script``: moves of 1-300 half-steps, in wait
modes ``W`` and ``N``, appended sets, jogs and their stops, returns to zero
with ``I``, now and then a cancel of everything; motors and periods at
random), sent one at a time with a random pause of 0-30 ms, on top of the six
motors already stepping. Then every motor is stopped and ``I!!`` is compared
with the net half-steps the driver made of each motor, in the step process.
Every session of every benchmark ends with the same check
(``harness.run_session``); this one adds the script.

    .venv/bin/python -m bench.realtime.counters [--quick]
"""

from __future__ import annotations

import random
import time
from typing import Any

from bench.realtime.harness import Figure, Line, Server, Session

TITLE = "Counters against the steps made, after a random script in real time"
SEED = 20261216


def script(count: int, seed: int = SEED) -> list[str]:
    rng = random.Random(seed)
    lines = []
    for _ in range(count):
        motors = rng.sample(range(6), rng.randint(1, 3))
        period = rng.choice(("1", "1", "1.5", "2", "3"))
        kind = rng.random()
        if kind < 0.45:
            mode = rng.choice("WN")
            action = rng.choice("CA")
            body = "|".join(
                f"{m},{rng.choice('LR')},H,{rng.randint(1, 300)},{period}" for m in motors
            )
            lines.append(f"{action}!{mode}!{body}")
        elif kind < 0.65:
            lines.append(f"M!D!{motors[0]},{rng.choice('LR')},U,0,{period}")
        elif kind < 0.8:
            lines.append(f"M!D!{motors[0]},N,U,0,1")
        elif kind < 0.92:
            lines.append(f"C!W!{motors[0]},I,U,0,{period}")
        else:
            lines.append("C!W!A,N,U,0,1")
    return lines


def body(quick: bool) -> Any:
    count = 60 if quick else 400

    def run(server: Server) -> dict[str, Any]:
        client = Line(server.port)
        rng = random.Random(SEED + 1)
        replies = []
        for line in script(count):
            replies.append(client.ask(line))
            time.sleep(rng.uniform(0, 0.03))
        client.close()
        return {"lines": count, "ok": sum(r == "OK" for r in replies), "replies": replies}

    return run


def report(sessions: dict[str, list[Session]], quick: bool) -> list[Figure]:
    verdicts: dict[str, bool] = {}
    for key, listed in sessions.items():
        for session in listed:
            raw = session.raw
            label = session.design.label
            if raw is None or session.record is None or session.counters is None:
                print(f"    {label:<28} failed: {session.error or 'no record'}")
                continue
            positions = session.record.positions
            equal = session.counters == positions
            verdicts[key] = verdicts.get(key, True) and equal
            print(
                f"    {label:<28} {raw['lines']} lines ({raw['ok']} OK), "
                f"{len(session.record.due):,} steps made in the session"
            )
            print(f"      I!! {session.counters}")
            print(f"      made {positions}: {'equal' if equal else 'DIFFERENT'}")
            for reply in sorted({r for r in raw["replies"] if r != "OK"})[:3]:
                print(f"      refused: {reply}")
    return [
        Figure(
            "counters vs steps made, random script",
            _eq(verdicts.get("base")),
            _eq(verdicts.get("new")),
            "equal",
            verdicts.get("new"),
        )
    ]


def _eq(value: bool | None) -> str:
    return "-" if value is None else ("equal" if value else "DIFFERENT")


if __name__ == "__main__":
    from bench.realtime import main

    main(modules=("counters",))
