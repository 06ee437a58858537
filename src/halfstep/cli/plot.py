"""``--plot FILE`` of ``simulate`` and ``play``: each motor's position against time.

How this works. ``plot_data`` runs the script through an engine twice, in
virtual time. The first pass records the replies and every instant something
happens (a set starting or over, an instruction starting or stopping, a
counter reset), and finds where the plot ends. The second pass reads the
counters at those instants and on an even grid, applying each command at its
instant first (so a sample at a command's instant shows its effect, as an
``I!!`` sent there would). Between two samples a motor moves at one speed or
not at all, so straight lines between them draw the motion exactly, up to the
half-step.

A ramped run (a motor with ``accel``, decisions.md section 8) speeds up and
slows down: its position is a curve there, not a line. Its motion's phase
boundaries and ``RAMP_SAMPLES`` instants inside each phase of changing speed
are sampled too, so the lines follow the curve; and its speed (half-steps
per second, signed like the counter) is read from the motion's phases at
every sample (``RampSpan``), drawn in a panel under the motor's position.
A script without ramps makes the same samples and the same plot as before.

``PlotData`` is the whole picture as numbers: the tests read it back, and
``write_plot`` draws it with matplotlib (the optional extra ``halfstep[plot]``,
imported only here, only when a plot is drawn) or writes it as CSV.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING

from halfstep.engine.events import (
    CountersReset,
    Event,
    InstructionStarted,
    InstructionStopped,
    RampRunOver,
    RampRunStarted,
    SetOver,
    SetStarted,
)
from halfstep.engine.plan import Run
from halfstep.engine.session import Session
from halfstep.errors import HalfstepError
from halfstep.protocol.arm import NS_PER_S, ArmSpec
from halfstep.protocol.model import MOTORS, Motor
from halfstep.protocol.replies import Counters, Reply, format_reply

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from halfstep.cli.simulate import ScriptLine

# Samples on the even grid: enough for a smooth line on a page-wide figure.
GRID_SAMPLES = 2000
# Instants of events kept at most (a script of a million sets would otherwise
# make a plot no viewer opens); past it they are thinned evenly.
MAX_EVENT_SAMPLES = 50_000
# After the last command, the engine is run on until the chain is empty, but
# no further than this: an endless move (unit U) never ends by itself.
ENDLESS_TAIL_NS = NS_PER_S
# Deadlines followed after the last command at most, for the same reason.
_MAX_DEADLINES = 1_000_000

# Instants sampled inside each phase of changing speed of a ramped run.
RAMP_SAMPLES = 24

SUFFIXES = (".svg", ".png", ".csv")

INSTALL_HINT = (
    "drawing a plot needs matplotlib: pip install 'halfstep[plot]' "
    "(or pip install matplotlib); a .csv file needs nothing more"
)


@dataclass(frozen=True, slots=True)
class CommandMark:
    """A command on the plot: when, which line, and what it was answered."""

    line: int
    t_ns: int
    command: str
    reply: str

    @property
    def rejected(self) -> bool:
        return self.reply.startswith("ERR")


@dataclass(frozen=True, slots=True)
class Reading:
    """Counters read live (an ``I!!`` reply of ``play``) at ``t_ns``."""

    t_ns: int
    counters: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class RampSpan:
    """A ramped run as the plot follows it: its motion from its start until it stops.

    ``stop_ns`` is the instant the run was stopped before its end (``None``:
    it ran its course). From then on another run, if any, moves the motor.
    """

    run: Run
    stop_ns: int | None = None

    @property
    def until_ns(self) -> int | None:
        """When the span stops moving the motor (``None``: never)."""
        motion = self.run.motion
        assert motion is not None
        end = motion.end_ns
        if self.stop_ns is None:
            return end
        return self.stop_ns if end is None else min(end, self.stop_ns)

    def speed_at(self, t_ns: int) -> Fraction:
        """The speed at ``t_ns`` in half-steps per second, signed like the counter."""
        motion = self.run.motion
        assert motion is not None
        until = self.until_ns
        if t_ns < self.run.start_ns or (until is not None and t_ns >= until):
            return Fraction(0)
        return motion.speed_at(t_ns) * NS_PER_S * self.run.direction

    def instants(self, until_ns: int) -> set[int]:
        """The phase boundaries and ``RAMP_SAMPLES`` instants inside each ramp, to ``until_ns``."""
        motion = self.run.motion
        assert motion is not None
        last = until_ns if self.until_ns is None else min(until_ns, self.until_ns)
        found: set[int] = set()
        for phase in motion.phases:
            start = phase.t_start
            end = phase.t_end if phase.t_end is not None else Fraction(last)
            begin, finish = math.ceil(start), math.floor(end)
            if phase.acc != 0:
                span = end - start
                found.update(int(start + span * i / RAMP_SAMPLES) for i in range(1, RAMP_SAMPLES))
            found.update((begin, finish, math.ceil(end)))
        return {t for t in found if self.run.start_ns <= t <= last}


def ramp_spans(events: Iterable[Event]) -> tuple[RampSpan, ...]:
    """The ramped runs among ``events``, each with the instant it was stopped, if it was.

    The engine announces every run of a ramped motor with ``RampRunStarted``
    (an instruction's, and the slow-down to rest after one) and its end with
    ``RampRunOver``; ``InstructionStarted`` names an instruction's first run.
    """
    started: dict[int, Run] = {}
    stopped: dict[int, int] = {}
    for event in events:
        if isinstance(event, RampRunStarted) and event.run.motion:
            started[event.run.run_id] = event.run
        elif isinstance(event, InstructionStarted) and event.run and event.run.motion:
            started.setdefault(event.run.run_id, event.run)
        elif isinstance(event, RampRunOver) and event.cut:
            stopped[event.run.run_id] = event.t_ns
        elif isinstance(event, InstructionStopped) and event.run and event.run.motion:
            first = started.get(event.run.run_id)
            if first is not None and (first.count is None or event.steps < first.count):
                stopped[event.run.run_id] = event.t_ns
    return tuple(RampSpan(run, stopped.get(run_id)) for run_id, run in started.items())


def speeds_of(spans: Sequence[RampSpan], times: Sequence[int]) -> tuple[tuple[float, ...], ...]:
    """Each motor's speed at ``times`` (half-steps/s), ``()`` for a motor that never ramps.

    At each instant a motor's speed is that of its latest-started ramped run
    (0 once that run has stopped or ended); ``()`` for all if none ramps.
    """
    if not spans:
        return ()
    by_motor: dict[Motor, list[RampSpan]] = {}
    for span in sorted(spans, key=lambda s: s.run.start_ns):
        by_motor.setdefault(span.run.motor, []).append(span)
    result: list[tuple[float, ...]] = []
    for motor in MOTORS:
        own = by_motor.get(motor)
        if not own:
            result.append(())
            continue
        starts = [span.run.start_ns for span in own]
        values = []
        for t_ns in times:
            index = _bisect_right(starts, t_ns) - 1
            values.append(float(own[index].speed_at(t_ns)) if index >= 0 else 0.0)
        result.append(tuple(values))
    return tuple(result)


@dataclass(frozen=True, slots=True)
class PlotData:
    """Everything a plot shows, as numbers.

    ``counters[i]`` are the six counters at ``times_ns[i]`` (times increasing,
    after the commands of that instant). ``set_starts_ns`` are the instants a
    set started (the boundaries drawn), ``readings`` the live ``I!!`` replies.
    ``speeds[m][i]`` is motor m's speed at ``times_ns[i]`` (half-steps/s) if
    it ever ramps (else ``()``); ``speeds`` is ``()`` when no motor ramps.
    """

    arm: ArmSpec
    times_ns: tuple[int, ...]
    counters: tuple[tuple[int, ...], ...]
    set_starts_ns: tuple[int, ...]
    commands: tuple[CommandMark, ...]
    readings: tuple[Reading, ...] = ()
    title: str = ""
    end_ns: int = field(default=0)
    speeds: tuple[tuple[float, ...], ...] = ()

    @property
    def ramped(self) -> tuple[Motor, ...]:
        """The motors drawn with a speed panel: those that ramp."""
        return tuple(m for m in MOTORS if self.speeds and self.speeds[m])

    @property
    def moving(self) -> tuple[Motor, ...]:
        """The motors whose counter is not the same throughout (one panel each)."""
        if not self.counters:
            return ()
        first = self.counters[0]
        return tuple(m for m in MOTORS if any(c[m] != first[m] for c in self.counters))

    def positions(self, motor: Motor) -> list[int]:
        return [c[motor] for c in self.counters]

    def counters_at(self, t_ns: int) -> tuple[int, ...]:
        """The counters at the last sample at or before ``t_ns``."""
        index = _bisect_right(self.times_ns, t_ns) - 1
        if index < 0:
            raise ValueError(f"no sample at or before {t_ns} ns")
        return self.counters[index]


def _bisect_right(values: Sequence[int], x: int) -> int:
    lo, hi = 0, len(values)
    while lo < hi:
        mid = (lo + hi) // 2
        if x < values[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


def check_plot_path(path: str) -> None:
    """Refuse a file whose suffix names no format, before anything runs."""
    suffix = Path(path).suffix.lower()
    if suffix not in SUFFIXES:
        raise HalfstepError(
            f"--plot {path}: the suffix says the format: .svg, .png or .csv, got "
            f"{suffix or 'none'!r}"
        )
    if suffix != ".csv":
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise HalfstepError(INSTALL_HINT) from None


def plot_data(
    commands: Sequence[ScriptLine],
    arm: ArmSpec,
    *,
    until_ns: int | None = None,
    readings: Sequence[Reading] = (),
    title: str = "",
    replies: Sequence[Reply] | None = None,
    max_step_rate: int | None = None,
) -> PlotData:
    """Run ``commands`` in virtual time and sample every motor's counter.

    ``replies``, when given (what a live server answered), are shown on the
    command marks instead of the engine's own. The plot ends at ``until_ns``
    if given, else once the chain is empty after the last command (at most
    ``ENDLESS_TAIL_NS`` past the last instant seen, for endless moves).
    """
    instants: set[int] = {0}
    set_starts: list[int] = []
    seen: list[Event] = []

    def listen(event: Event) -> None:
        if isinstance(event, RampRunStarted | RampRunOver):
            seen.append(event)
            instants.add(event.t_ns)
        run = event.run if isinstance(event, InstructionStarted | InstructionStopped) else None
        if run is not None and run.motion is not None:
            seen.append(event)
        if isinstance(event, SetStarted):
            set_starts.append(event.t_ns)
        if isinstance(
            event, SetStarted | SetOver | InstructionStarted | InstructionStopped | CountersReset
        ):
            instants.add(event.t_ns)

    session = Session(arm, max_step_rate=max_step_rate, robot=False, listener=listen)
    engine = session.engine
    own: list[Reply] = []
    for command in commands:
        own.append(session.answer(command.command, command.t_ns))
        instants.add(command.t_ns)
    last_ns = commands[-1].t_ns if commands else 0
    if until_ns is None:
        followed = 0
        while (due := engine.next_deadline()) is not None and followed < _MAX_DEADLINES:
            engine.advance(due)
            followed += 1
        end_ns = max(last_ns, engine.now_ns)
        if not engine.idle:
            end_ns += ENDLESS_TAIL_NS
        end_ns = max(end_ns, *instants)
    else:
        end_ns = until_ns
        engine.advance(max(until_ns, engine.now_ns))
    if end_ns == 0:
        end_ns = ENDLESS_TAIL_NS // 10  # a script of one instant: a short, readable axis
    for reading in readings:
        instants.add(reading.t_ns)
    spans = ramp_spans(seen)
    for span in spans:
        instants |= span.instants(end_ns)
    kept = sorted(t for t in instants if t <= end_ns)
    if len(kept) > MAX_EVENT_SAMPLES:
        step = len(kept) / MAX_EVENT_SAMPLES
        kept = [kept[int(i * step)] for i in range(MAX_EVENT_SAMPLES)]
    grid = {end_ns * k // GRID_SAMPLES for k in range(GRID_SAMPLES + 1)}
    times = sorted(grid.union(kept))
    counters = _sample(commands, arm, times, max_step_rate)
    shown = own if replies is None else list(replies)
    marks = tuple(
        CommandMark(c.number, c.t_ns, c.command, format_reply(r))
        for c, r in zip(commands, shown, strict=False)
    )
    return PlotData(
        arm=arm,
        times_ns=tuple(times),
        counters=tuple(counters),
        set_starts_ns=tuple(sorted(set(set_starts))),
        commands=marks,
        readings=tuple(readings),
        title=title,
        end_ns=end_ns,
        speeds=speeds_of(spans, times),
    )


def _sample(
    commands: Sequence[ScriptLine],
    arm: ArmSpec,
    times: Sequence[int],
    max_step_rate: int | None,
) -> list[tuple[int, ...]]:
    session = Session(arm, max_step_rate=max_step_rate, robot=False)
    engine = session.engine
    counters: list[tuple[int, ...]] = []
    index = 0
    for t_ns in times:
        while index < len(commands) and commands[index].t_ns <= t_ns:
            session.answer(commands[index].command, commands[index].t_ns)
            index += 1
        engine.advance(max(t_ns, engine.now_ns))
        counters.append(engine.counters())
    return counters


def readings_of(commands: Sequence[ScriptLine], replies: Sequence[Reply]) -> list[Reading]:
    """The ``I!!`` replies among ``replies``, at their commands' instants."""
    return [
        Reading(c.t_ns, r.values)
        for c, r in zip(commands, replies, strict=False)
        if isinstance(r, Counters)
    ]


# -- drawing ----------------------------------------------------------------


def write_plot(data: PlotData, path: str) -> None:
    """Write ``data`` to ``path``: SVG, PNG (matplotlib) or CSV, by its suffix."""
    check_plot_path(path)
    suffix = Path(path).suffix.lower()
    try:
        if suffix == ".csv":
            _write_csv(data, path)
        else:
            _draw(data, path, suffix[1:])
    except OSError as error:
        raise HalfstepError(f"--plot {path}: cannot write it: {error.strerror or error}") from None


def _write_csv(data: PlotData, path: str) -> None:
    with open(path, "w", newline="", encoding="ascii") as file:
        writer = csv.writer(file)
        ramped = data.ramped
        writer.writerow(
            ["seconds", *(f"motor{m.value}" for m in MOTORS)]
            + [f"motor{m.value}_speed" for m in ramped]
        )
        for i, (t_ns, counters) in enumerate(zip(data.times_ns, data.counters, strict=True)):
            speeds = [f"{data.speeds[m][i]:.6f}" for m in ramped]
            writer.writerow([f"{t_ns / NS_PER_S:.9f}", *counters, *speeds])


_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b")


def _draw(data: PlotData, path: str, fmt: str) -> None:
    from matplotlib.figure import Figure

    motors = data.moving or (MOTORS[0],)
    ramped = [m for m in data.ramped if m in motors]
    rows = len(motors) + len(ramped)
    figure = Figure(figsize=(9.0, 1.0 + 1.9 * rows), layout="constrained")
    all_axes = list(figure.subplots(rows, 1, sharex=True, squeeze=False)[:, 0])
    seconds = [t / NS_PER_S for t in data.times_ns]
    axes = []
    for motor in motors:
        axes.append(all_axes.pop(0))
        if motor in ramped:
            _draw_speed(all_axes.pop(0), data, motor, seconds)
    for ax, motor in zip(axes, motors, strict=True):
        spec = data.arm[motor]
        colour = _COLOURS[motor]
        ax.plot(seconds, data.positions(motor), color=colour, linewidth=1.4)
        readings = [(r.t_ns / NS_PER_S, r.counters[motor]) for r in data.readings]
        if readings:
            ax.plot(
                [t for t, _ in readings],
                [c for _, c in readings],
                "o",
                markersize=4,
                markerfacecolor="white",
                markeredgecolor="black",
                label="I!! reply (live)",
            )
            ax.legend(loc="best", fontsize="small", frameon=False)
        ax.set_ylabel(f"{motor.value} {spec.name}\nhalf-steps")
        if spec.has_degrees:
            scale = float(spec.halfsteps_per_degree)
            right = ax.secondary_yaxis(
                "right", functions=(lambda h, s=scale: h / s, lambda d, s=scale: d * s)
            )
            right.set_ylabel("degrees")
        _mark(ax, data)
        ax.grid(True, axis="y", color="#dddddd", linewidth=0.6)
        end_s = data.end_ns / NS_PER_S
        ax.set_xlim(-0.01 * end_s, 1.01 * end_s)
    if not data.moving:
        axes[0].set_title("no motor moves", fontsize="medium", color="#666666")
    figure.axes[-1].set_xlabel("seconds")
    title = data.title or "halfstep"
    figure.suptitle(
        f"{title}: grey lines: a set starts; ticks on top: a command (red: ERR)",
        fontsize="medium",
    )
    metadata: dict[str, str | None] = {"Date": None} if fmt == "svg" else {"Software": "halfstep"}
    figure.savefig(path, format=fmt, dpi=110, metadata=metadata)


def _draw_speed(ax: Axes, data: PlotData, motor: Motor, seconds: Sequence[float]) -> None:
    """A ramped motor's speed, from its motion's phases, under its position."""
    ax.plot(seconds, data.speeds[motor], color=_COLOURS[motor], linewidth=1.0, linestyle="-")
    ax.axhline(0, color="#bbbbbb", linewidth=0.6, zorder=0)
    ax.set_ylabel(f"{motor.value} speed\nhalf-steps/s")
    _mark(ax, data)
    ax.grid(True, axis="y", color="#dddddd", linewidth=0.6)
    end_s = data.end_ns / NS_PER_S
    ax.set_xlim(-0.01 * end_s, 1.01 * end_s)


def _mark(ax: Axes, data: PlotData) -> None:
    for t_ns in data.set_starts_ns:
        ax.axvline(t_ns / NS_PER_S, color="#999999", linewidth=0.7, linestyle="--", zorder=0)
    for mark in data.commands:
        colour = "#d62728" if mark.rejected else "#333333"
        ax.axvline(mark.t_ns / NS_PER_S, ymin=0.9, ymax=1.0, color=colour, linewidth=1.2)
