"""A cancel: the last step the driver made after the cancel line's arrival.

Each cycle sends the six-motor motion (``harness.MOTION``), waits a random
5-15 ms, then sends ``C!W!A,N,U,0,1`` and waits for both replies. The
cancel's arrival is taken as the moment the probe began to send it (at most
a few tens of microseconds before the server read it, so the figure is a
little pessimistic); the last step is the latest arrival at the driver, in
the step process, from the cancel to one lead after the next cycle's motion
was sent (each cycle waits 20 ms after the cancel's reply, so the cancelled
steps are all in the window and none of the next motion's are). A cycle
whose steps all arrived before the cancel counts 0.

Target (issue 8): at most lead + 1 ms, the lead being the new design's (3 ms
for sim); the baseline has no lead, its commands take effect when they are
applied in the step process.

    .venv/bin/python -m bench.realtime.cancel [--quick]
"""

from __future__ import annotations

import bisect
import random
import time
from typing import Any

from bench.realtime.harness import CANCEL, MOTION, Figure, Line, Server, Session, Stats, ms
from bench.realtime.latency import HEAD, _row

TITLE = "Cancel to last step, 6 motors stepping"
SLACK_NS = 1_000_000  # the target: lead + 1 ms
QUIET_S = 0.02  # after a cancel's reply, before the next motion: past lead + slack


def body(quick: bool) -> Any:
    cycles = 40 if quick else 300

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
            time.sleep(QUIET_S)  # every step of this cycle is made before the next begins
        motions.append(time.monotonic_ns())
        client.close()
        bad = [reply for reply in replies if reply != "OK"]
        return {"motions": motions, "cancels": cancels, "refused": bad}

    return run


def report(sessions: dict[str, list[Session]], quick: bool) -> list[Figure]:
    found: dict[tuple[str, str], Stats] = {}
    lead: dict[str, int] = {}
    print("  the cancel line to the last step after it, ms, every round pooled")
    print("  (from: the client sending it; the server handing it to its step clock;")
    print("  cut's trip: from that hand-over to the cut's arrival in the step process)")
    print(HEAD)
    for key, listed in sessions.items():
        label = listed[0].design.label
        sent_to_last: list[int] = []
        read_to_last: list[int] = []
        delivered: list[int] = []  # hand-over to the cut's arrival in the step process
        refused = 0
        for session in listed:
            raw, record = session.raw, session.record
            if raw is None or record is None:
                continue
            lead[key] = session.lead_ns
            refused += len(raw["refused"])
            marks = sorted(record.marks)
            for k, sent in enumerate(raw["cancels"]):
                # The next motion's steps are due one lead after it arrives at the earliest.
                last = record.last_arrival(sent, raw["motions"][k + 1] + session.lead_ns)
                sent_to_last.append(0 if last is None else max(0, last - sent))
                i = bisect.bisect_left(marks, sent)
                if i < len(marks) and marks[i] < raw["motions"][k + 1]:
                    read_to_last.append(0 if last is None else max(0, last - marks[i]))
                    j = bisect.bisect_left(record.cuts, marks[i])
                    if j < len(record.cuts) and record.cuts[j] < raw["motions"][k + 1]:
                        delivered.append(record.cuts[j] - marks[i])
        if not sent_to_last:
            print(f"    {label:<28} failed: {listed[0].error or 'no record'}")
            continue
        found[key, "sent"] = Stats.of(sent_to_last)
        extra = f"lead {ms(lead[key])} ms" + (f"; {refused} lines refused" if refused else "")
        print(_row(f"{label}, sent", found[key, "sent"], extra))
        if read_to_last:
            found[key, "read"] = Stats.of(read_to_last)
            print(_row(f"{label}, handed", found[key, "read"]))
        if delivered:
            found[key, "delivered"] = Stats.of(delivered)
            print(
                _row(f"{label}, cut's trip", found[key, "delivered"], "(within the lead: on time)")
            )
    new = found.get(("new", "read"))
    base = found.get(("base", "read"))
    target = lead.get("new", 0) + SLACK_NS
    return [
        Figure(
            "cancel: last step after the line was read, p99 (max)",
            "-" if base is None else f"{ms(base.p99)} ({ms(base.max)})",
            "-" if new is None else f"{ms(new.p99)} ({ms(new.max)})",
            f"p99 <= lead + 1 ms = {ms(target)} ms",
            None if new is None else new.p99 <= target,
        )
    ]


if __name__ == "__main__":
    from bench.realtime import main

    main(modules=("cancel",))
