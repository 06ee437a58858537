"""A cancel: the last step the driver made after the cancel line's arrival.

Each cycle sends the six-motor motion (``harness.MOTION``), waits a random
5-15 ms, then sends ``C!W!A,N,U,0,1`` and waits for both replies. The
cancel's arrival is taken as the moment the probe began to send it (at most
a few tens of microseconds before the server read it, so the figure is a
little pessimistic); the last step is the latest arrival at the driver, in
the step process, before the next cycle's motion was sent. A cycle whose
steps all arrived before the cancel counts 0.

Target (issue 8): at most lead + 1 ms, the lead being the new design's (3 ms
for sim); the baseline has no lead, its commands take effect when they are
applied in the step process.

    .venv/bin/python -m bench.realtime.cancel [--quick]
"""

from __future__ import annotations

import random
import time
from typing import Any

from bench.realtime.harness import CANCEL, MOTION, Figure, Line, Server, Session, Stats, ms
from bench.realtime.latency import HEAD, _row

TITLE = "Cancel to last step, 6 motors stepping"
SLACK_NS = 1_000_000  # the target: lead + 1 ms


def body(quick: bool) -> Any:
    cycles = 60 if quick else 300

    def run(server: Server) -> dict[str, Any]:
        client = Line(server.port)
        rng = random.Random(7)
        motions: list[int] = []
        cancels: list[int] = []
        replies: list[str] = []
        for _ in range(cycles):
            motions.append(time.monotonic_ns())
            replies.append(client.ask(MOTION))
            time.sleep(rng.uniform(0.005, 0.015))
            cancels.append(time.monotonic_ns())
            replies.append(client.ask(CANCEL))
        time.sleep(0.1)
        motions.append(time.monotonic_ns())
        client.close()
        bad = [reply for reply in replies if reply != "OK"]
        return {"motions": motions, "cancels": cancels, "refused": bad}

    return run


def report(sessions: dict[str, list[Session]], quick: bool) -> list[Figure]:
    found: dict[str, Stats] = {}
    lead: dict[str, int] = {}
    print("  cancel line sent to the last step after it, ms, every round pooled")
    print(HEAD)
    for key, listed in sessions.items():
        label = listed[0].design.label
        latencies = []
        refused = 0
        for session in listed:
            raw, record = session.raw, session.record
            if raw is None or record is None:
                continue
            lead[key] = session.lead_ns
            refused += len(raw["refused"])
            for k, sent in enumerate(raw["cancels"]):
                last = record.last_arrival(sent, raw["motions"][k + 1])
                latencies.append(0 if last is None else last - sent)
        if not latencies:
            print(f"    {label:<28} failed: {listed[0].error or 'no record'}")
            continue
        found[key] = Stats.of(latencies)
        extra = f"lead {ms(lead[key])} ms" + (f"; {refused} lines refused" if refused else "")
        print(_row(label, found[key], extra))
    new = found.get("new")
    lead_ns = lead.get("new", 0)
    target = lead_ns + SLACK_NS
    base = found.get("base")
    return [
        Figure(
            "cancel: last step after arrival, p99 (max)",
            "-" if base is None else f"{ms(base.p99)} ({ms(base.max)})",
            "-" if new is None else f"{ms(new.p99)} ({ms(new.max)})",
            f"max <= lead + 1 ms = {ms(target)} ms",
            None if new is None else new.max <= target,
        )
    ]


if __name__ == "__main__":
    from bench.realtime import main

    main(modules=("cancel",))
