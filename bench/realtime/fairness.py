"""Throughput and fairness: a lone client's ``I!!`` beside clients that never pause.

- *50 TCP clients pipelining*: each keeps ``PIPELINE_DEPTH`` ``I!!`` lines in
  flight, sending one more for each reply (``bench._load flood --depth``):
  the lines answered a second in all, and meanwhile the lone probe's round
  trip and the step lateness;
- *200 busy WebSockets*: each sends 100 ``I!!`` messages at once, waits for
  the 100 replies, and again (``bench._load websockets``); the lone TCP
  probe's round trip.

Under each load, the CPU time serve's own process (its event loop: the
step process apart) took a line answered: the share of a CPU it used over
the probe's window, over the load's lines a second. On a shared machine
the lines a second follow the CPU serve gets; this follows the code.

Six motors step all along. The probe is ``harness.probe`` (one ``I!!`` at a
time, 1 ms apart).

    .venv/bin/python -m bench.realtime.fairness [--quick]
"""

from __future__ import annotations

import time
from typing import Any

from bench.realtime.harness import (
    HOST,
    CpuWatch,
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
from bench.realtime.latency import HEAD, SETTLE_S, _row

TITLE = "Throughput and fairness, 6 motors stepping"
PIPELINE_CLIENTS = 50
PIPELINE_DEPTH = 64
WEBSOCKETS = 200
WEBSOCKET_BURST = 100
TARGET_FAIR_NS = 20_000_000
TARGET_THROUGHPUT_RATIO = 5.0


def body(quick: bool) -> Any:
    seconds = 2.0 if quick else 10.0

    def run(server: Server) -> dict[str, Any]:
        design = server.design
        out: dict[str, Any] = {}
        flood = Load(
            design,
            "flood",
            HOST,
            str(server.port),
            "--clients",
            str(PIPELINE_CLIENTS),
            "--depth",
            str(PIPELINE_DEPTH),
        )
        flood.wait_ready()
        time.sleep(SETTLE_S)
        cpu = CpuWatch(server.process.pid)
        out["pipelined"] = probe(server.port, seconds)
        out["pipelined_cpu"] = cpu.share()
        out["pipelined_load"] = flood.stop()
        sockets = Load(
            design,
            "websockets",
            HOST,
            str(server.http_port),
            "--clients",
            str(WEBSOCKETS),
            "--depth",
            str(WEBSOCKET_BURST),
        )
        out["flood_stopped"] = time.monotonic()
        sockets.wait_ready(timeout_s=120)
        out["websockets_ready"] = time.monotonic()
        time.sleep(SETTLE_S)
        cpu = CpuWatch(server.process.pid)
        out["websockets"] = probe(server.port, seconds)
        out["websockets_cpu"] = cpu.share()
        out["websockets_load"] = sockets.stop()
        return out

    return run


def report(sessions: dict[str, list[Session]], quick: bool) -> list[Figure]:
    rtt: dict[tuple[str, str], Stats] = {}
    late: dict[str, Stats] = {}
    rate: dict[tuple[str, str], float] = {}
    cpu: dict[tuple[str, str], float] = {}  # us of CPU a line answered, rounds averaged
    print("  lone client's round trip, ms, every round pooled; load: lines/s answered, each round")
    print(HEAD)
    names = {
        "pipelined": f"under {PIPELINE_CLIENTS} TCP clients pipelining {PIPELINE_DEPTH} lines",
        "websockets": f"under {WEBSOCKETS} WebSockets sending {WEBSOCKET_BURST} at a time",
    }
    for kind, title in names.items():
        print(f"  {title}")
        for key, label, done in finished(sessions, 28):
            probes, stats, lateness = pooled(done, kind)
            rtt[key, kind] = stats
            loads = [s.raw[f"{kind}_load"] for s in done]
            rates = [load["replies"] / load["seconds"] for load in loads]
            rate[key, kind] = sum(rates) / len(rates)
            errors = sum(p.errors for p in probes)
            shown = ", ".join(f"{r:,.0f}" for r in rates)
            shares = [s.raw.get(f"{kind}_cpu") for s in done]
            costs = [(x, x / r * 1e6) for x, r in zip(shares, rates, strict=True) if x and r]
            if costs:
                cpu[key, kind] = sum(cost for _, cost in costs) / len(costs)
                shown += "; CPU " + ", ".join(f"{x:.0%} {cost:.1f} us/line" for x, cost in costs)
            print(
                _row(label, stats, f"load {shown}" + (f"; probe errors {errors}" if errors else ""))
            )
            if kind == "pipelined" and lateness is not None:
                late[key] = lateness
    print(f"  step lateness under the {PIPELINE_CLIENTS} pipelining clients, ms")
    print(HEAD)
    for key, found in sessions.items():
        if key in late:
            print(_row(found[0].design.label, late[key]))
    figures = []
    base_rate, new_rate = rate.get(("base", "pipelined")), rate.get(("new", "pipelined"))
    ratio = None if base_rate is None or new_rate is None else new_rate / base_rate
    figures.append(
        Figure(
            f"lines/s, {PIPELINE_CLIENTS} clients pipelining",
            *_cells(base_rate, new_rate, ",.0f", ratio),
            f">= {TARGET_THROUGHPUT_RATIO:g}x the baseline",
            None if ratio is None else ratio >= TARGET_THROUGHPUT_RATIO,
        )
    )
    base_cpu, new_cpu = cpu.get(("base", "pipelined")), cpu.get(("new", "pipelined"))
    figures.append(
        Figure(
            f"serve CPU us/line, {PIPELINE_CLIENTS} pipelining",
            *_cells(
                base_cpu,
                new_cpu,
                ".1f",
                None if base_cpu is None or not new_cpu else base_cpu / new_cpu,
            ),
            "(no target: lines a second follow it)",
            None,
        )
    )
    for kind, name in (
        ("pipelined", f"under {PIPELINE_CLIENTS} pipelining TCP clients"),
        ("websockets", f"under {WEBSOCKETS} busy WebSockets"),
    ):
        base, new = rtt.get(("base", kind)), rtt.get(("new", kind))
        figures.append(
            Figure(
                f"lone I!! p50/p99, {name}",
                "-" if base is None else f"{ms(base.p50)} / {ms(base.p99)}",
                "-" if new is None else f"{ms(new.p50)} / {ms(new.p99)}",
                f"p99 <= {ms(TARGET_FAIR_NS)} ms",
                None if new is None else new.p99 <= TARGET_FAIR_NS,
            )
        )
    base_ws, new_ws = rate.get(("base", "websockets")), rate.get(("new", "websockets"))
    figures.append(
        Figure(
            f"lines/s, {WEBSOCKETS} busy WebSockets",
            *_cells(base_ws, new_ws, ",.0f"),
            "not lower than the baseline",
            None if base_ws is None or new_ws is None else new_ws >= base_ws,
        )
    )
    base_late, new_late = late.get("base"), late.get("new")
    figures.append(
        Figure(
            "step lateness p99, pipelining flood",
            "-" if base_late is None else ms(base_late.p99),
            "-" if new_late is None else ms(new_late.p99),
            "no worse than the baseline",
            None if base_late is None or new_late is None else new_late.p99 <= base_late.p99,
        )
    )
    return figures


def _cells(
    base: float | None, new: float | None, fmt: str, gain: float | None = None
) -> tuple[str, str]:
    """A figure's baseline and new cells (``-``: not measured), ``gain`` after the new one."""
    new_cell = "-" if new is None else format(new, fmt)
    if new is not None and gain is not None:
        new_cell += f" ({gain:.1f}x)"
    return ("-" if base is None else format(base, fmt)), new_cell


if __name__ == "__main__":
    from bench.realtime import main

    main(modules=("fairness",))
