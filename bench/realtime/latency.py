"""``I!!`` round trip and step lateness, six motors stepping, under three loads.

- *one client*: the probe alone;
- *50 x 100 lines/s*: 50 clients (``bench._load flood``), each sending an
  ``I!!`` every 10 ms and waiting for its reply (5,000 lines a second in all);
- *after 4 MiB*: a client writes 4 MiB of ``I!!`` lines without reading a
  reply and closes; the probe starts when it closed and runs for 10 s.

The probe: one ``I!!`` at a time, 1 ms between a reply and the next line,
send to reply received (``harness.probe``). Step lateness: arrival minus due
time of every step the robot recorded in the step process during the probe's
window (the GPIO driver on a fake chip, ``recording``).

    .venv/bin/python -m bench.realtime.latency [--quick]
"""

from __future__ import annotations

import time
from typing import Any

from bench.realtime.harness import (
    HOST,
    Figure,
    Load,
    Server,
    Session,
    Stats,
    finished,
    ms,
    pooled,
    probe,
)

TITLE = "I!! round trip and step lateness, 6 motors stepping"
SETTLE_S = 0.5
BULK_BYTES = 4 * 1024 * 1024
TARGET_RTT_ALONE_NS = 300_000
TARGET_RTT_LOADED_NS = 1_000_000

LOADS = ("alone", "paced", "bulk")
LOAD_NAMES = {
    "alone": "one client",
    "paced": "while 50 clients send 100 lines/s each",
    "bulk": "the 10 s after a client wrote 4 MiB and closed",
}


def body(quick: bool) -> Any:
    seconds = 2.0 if quick else 10.0
    bulk_seconds = 4.0 if quick else 10.0

    def run(server: Server) -> dict[str, Any]:
        design = server.design
        out: dict[str, Any] = {"alone": probe(server.port, seconds)}
        flood = Load(design, "flood", HOST, str(server.port), "--clients", "50", "--rate", "5000")
        flood.wait_ready()
        time.sleep(SETTLE_S)
        out["paced"] = probe(server.port, seconds)
        out["paced_load"] = flood.stop()
        bulk = Load(design, "bulk", HOST, str(server.port), "--bytes", str(BULK_BYTES))
        out["bulk_load"] = bulk.stop(timeout_s=120)
        out["bulk"] = probe(server.port, bulk_seconds)
        out["bulk_settled_s"] = settle(server.port)
        return out

    return run


def settle(port: int, limit_s: float = 30.0) -> float:
    """Seconds until 50 ``I!!`` in a row took under 2 ms (the server caught up)."""
    start = time.monotonic()
    while time.monotonic() - start < limit_s:
        found = probe(port, 0.1, gap_s=0.0)
        if len(found.rtts) >= 50 and max(found.rtts[-50:]) < 2_000_000:
            break
    return time.monotonic() - start


def _row(label: str, stats: Stats, extra: str = "") -> str:
    return (
        f"    {label:<34}{stats.n:>7}{ms(stats.p50):>9}{ms(stats.p99):>9}"
        f"{ms(stats.p999):>9}{ms(stats.max):>9}  {extra}"
    )


HEAD = f"    {'':<34}{'n':>7}{'p50':>9}{'p99':>9}{'p99.9':>9}{'max':>9}"


def report(sessions: dict[str, list[Session]], quick: bool) -> list[Figure]:
    rtt: dict[tuple[str, str], Stats] = {}
    late: dict[tuple[str, str], Stats] = {}
    print("  round trip, ms (client send to reply received), every round pooled")
    print(HEAD)
    for load in LOADS:
        print(f"  {LOAD_NAMES[load]}")
        for key, label, done in finished(sessions, 34):
            probes, stats, lateness = pooled(done, load)
            rtt[key, load] = stats
            errors = sum(p.errors for p in probes)
            extra = f"errors {errors}; " if errors else ""
            if load == "paced":
                rate = [
                    s.raw["paced_load"]["replies"] / s.raw["paced_load"]["seconds"] for s in done
                ]
                extra += "load answered " + ", ".join(f"{r:,.0f}" for r in rate) + " lines/s"
            if load == "bulk":
                extra += (
                    "caught up "
                    + ", ".join(f"{s.raw['bulk_settled_s']:.1f}" for s in done)
                    + " s after"
                )
                extra += "".join(
                    f"; writer: {s.raw['bulk_load']['error']}"
                    for s in done
                    if s.raw["bulk_load"]["error"]
                )
            print(_row(label, stats, extra))
            if lateness is not None:
                late[key, load] = lateness
    print("  step lateness over the same windows, ms (arrival at the driver minus due)")
    print(HEAD)
    for load in LOADS:
        print(f"  {LOAD_NAMES[load]}")
        for key, found in sessions.items():
            if (key, load) in late:
                print(_row(found[0].design.label, late[key, load]))
    figures = []
    for load, target in (
        ("alone", TARGET_RTT_ALONE_NS),
        ("paced", TARGET_RTT_LOADED_NS),
        ("bulk", TARGET_RTT_LOADED_NS),
    ):
        base, new = rtt.get(("base", load)), rtt.get(("new", load))
        figures.append(
            Figure(
                f"I!! RTT p50/p99, {LOAD_NAMES[load]}",
                _p50_p99(base),
                _p50_p99(new),
                f"p99 <= {ms(target)} ms",
                None if new is None else new.p99 <= target,
            )
        )
    for load, name in (("alone", "idle"), ("paced", "50 x 100 lines/s"), ("bulk", "after 4 MiB")):
        base, new = late.get(("base", load)), late.get(("new", load))
        figures.append(
            Figure(
                f"step lateness p99, {name}",
                "-" if base is None else ms(base.p99),
                "-" if new is None else ms(new.p99),
                "no worse than the baseline",
                None if base is None or new is None else new.p99 <= base.p99,
            )
        )
    return figures


def _p50_p99(stats: Stats | None) -> str:
    return "-" if stats is None else f"{ms(stats.p50)} / {ms(stats.p99)}"


if __name__ == "__main__":
    from bench.realtime import main

    main(modules=("latency",))
