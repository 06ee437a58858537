"""``RampRun``: a ramped motion's description, its integer plan and its queries.

Part of ``halfstep.engine.ramp`` (which re-exports ``RampRun``). A run pickles
(``__reduce__``, ``_ramp_run_from``) for the step process.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction
from math import isqrt

from halfstep.engine.ramp_phase import (
    ZERO,
    Phase,
    State,
    _ceil,
    _int_coefficients,
    _phase,
)

# ------------------------------------------------------------------- the run


# What ``time_of_step`` and ``steps_by`` need of each phase, in integers:
# where it ends (``u_end`` as a pair, ``None``: never), its step-time
# coefficients, and when it ends (``t_end`` as a pair), times counted from
# the run's start (so the integers of a speed-up or a cruise are the same
# for every run with the same A and interval).
_StepEntry = tuple[tuple[int, int] | None, tuple[int, ...], tuple[int, int] | None]
_StepPlan = tuple[_StepEntry, ...]
# A run's integer plan: its start (whole ns), its end (whole ns, None: never),
# its _StepPlan (from its start), and how its phases are made when first
# asked for: a module function of (start, count, its data, A), that data
# (from rest: the interval, or a triangle's span; from a moving state, the
# phases' integer bounds, ramp_moving) and A (or None). Plain values, so a run
# pickles for the step process. Last, its first step's time when the planner
# knew it at once (``None``: from the step plan), which every run is asked.
_Maker = Callable[..., tuple["Phase", ...]]
_Plan = tuple[int, int | None, _StepPlan, _Maker, object, Fraction | None, int | None]


@dataclass(frozen=True, slots=True, init=False)
class RampRun:
    """The half-steps of one motor along one direction, as a motion.

    ``count`` is ``None`` for a run without end (unit U). ``rest_at`` is the
    exact instant the motion rests on ``u = count`` (``None``: never);
    ``end_ns`` the first whole ns at or after it, from which the motor is at
    rest. A from-rest run starts at a whole ns.

    A run planned in integers (from rest, ``ramp._from_rest``, or from a
    moving state, ``ramp_moving``) keeps that plan:
    its step times, steps and end are read from it, and its ``t0`` and
    ``phases`` (exact ``Fraction`` boundaries) are made the first time they
    are read (``__getattr__``: until then their slots are empty).
    """

    direction: int
    t0: Fraction
    u0: Fraction
    v0: Fraction
    phases: tuple[Phase, ...]
    count: int | None
    # The integer plan (None for a run planned in Fractions): its start, its
    # end, what its steps need and how its phases are made. Not compared.
    _plan: _Plan | None = field(default=None, init=False, compare=False, repr=False)

    def __init__(  # noqa: PLR0917 (the six values, in the order they always had)
        self,
        direction: int,
        t0: Fraction,
        u0: Fraction,
        v0: Fraction,
        phases: tuple[Phase, ...],
        count: int | None,
    ) -> None:
        put = object.__setattr__
        put(self, "direction", direction)
        put(self, "t0", t0)
        put(self, "u0", u0)
        put(self, "v0", v0)
        put(self, "phases", phases)
        put(self, "count", count)
        put(self, "_plan", None)

    def __getattr__(self, name: str) -> object:
        """``t0`` and ``phases`` of an integer plan, made when first read."""
        value: object
        if name == "t0":
            value = Fraction(object.__getattribute__(self, "_plan")[0])
        elif name == "phases":
            t0, _, _, make, integer, accel, _ = object.__getattribute__(self, "_plan")
            value = make(t0, self.count, integer, accel)
        else:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        object.__setattr__(self, name, value)  # a cache: the value is the same
        return value

    def __reduce__(self) -> tuple[object, ...]:
        # Pickled (the step process, realtime/wire.py) with its integer plan.
        plan = self._plan
        made = {} if plan else {"t0": self.t0, "phases": self.phases}
        return (_ramp_run_from, (self.direction, self.u0, self.v0, self.count, made, plan))

    @property
    def rest_at(self) -> Fraction | None:
        if self.count is None:
            return None
        plan = self._plan
        if plan is not None:  # the last phase's end, from the start
            t_end = plan[2][-1][2]
            assert t_end is not None
            return Fraction(plan[0] * t_end[1] + t_end[0], t_end[1])
        return self.phases[-1].t_end if self.phases else self.t0

    @property
    def end_ns(self) -> int | None:
        if self._plan is not None:
            return self._plan[1]
        rest = self.rest_at
        return None if rest is None else _ceil(rest)

    @property
    def last_step_ns(self) -> int | None:
        """When the last step is due (``None``: no end, or no step)."""
        if self.count is None or self.count == 0:
            return None
        return self.time_of_step(self.count)

    def phase_of_step(self, k: int) -> Phase:
        """The phase in which the motion reaches ``u = k`` (the first, at a boundary)."""
        for phase in self.phases:
            end = phase.u_end
            if end is None or k <= end:
                return phase
        raise ValueError(f"step {k} is past the run's {self.count} steps")

    def time_of_step(self, k: int) -> int:
        """When step ``k`` (1-based) is due: O(1), exact (section 8)."""
        count = self.count
        if k < 1 or (count is not None and k > count):
            raise ValueError(f"step {k} is not in 1..{count}")
        plan = self._plan
        if plan is None:
            return self.phase_of_step(k).step_ns(k)
        if k == 1 and plan[6] is not None:
            return plan[6]
        for end, made, t_end in plan[2]:
            if end is None or k * end[1] <= end[0]:
                c = made or self._made(end, t_end)
                if len(c) == 3:  # _step_time, inlined: a cruise
                    return plan[0] + (c[0] * k + c[1]) // c[2]
                p, q, a_n, b_n, d, sigma = c
                y = a_n * k + b_n
                root = isqrt(y // d)
                if sigma < 0 and root * root * d != y:
                    root += 1
                return plan[0] + (p + sigma * root) // q
        raise ValueError(f"step {k} is past the run's {count} steps")

    def _phase_at(self, t: Fraction) -> Phase | None:
        for phase in self.phases:
            if phase.t_end is None or t < phase.t_end:
                return phase
        return None

    def position_at(self, t: int | Fraction) -> Fraction:
        """The exact position ``u`` at ``t`` (``u0`` before the start)."""
        t = Fraction(t)
        if t <= self.t0:
            return self.u0
        phase = self._phase_at(t)
        if phase is None:  # at rest on the last step
            return Fraction(self.count or 0)
        return phase.position(t)

    def speed_at(self, t: int | Fraction) -> Fraction:
        """The exact speed (half-steps per ns) at ``t``."""
        t = Fraction(t)
        if t <= self.t0:
            return self.v0
        phase = self._phase_at(t)
        return ZERO if phase is None else phase.speed(t)

    def steps_by(self, t_ns: int) -> int:
        """How many steps are due at or before ``t_ns``: those reached before ``t_ns + 1``."""
        if self.count == 0:
            return 0
        if self._plan is not None:
            return self._steps_by(t_ns + 1)
        rest = self.rest_at
        if rest is not None and t_ns + 1 > rest:
            return self.count or 0
        reached = self.position_at(t_ns + 1)
        due = max(0, _ceil(reached) - 1)
        return due if self.count is None else min(due, self.count)

    def _made(
        self, u_end: tuple[int, int] | None, t_end: tuple[int, int] | None
    ) -> tuple[int, ...]:
        """The step-time integers of a plan's phase made only when first needed.

        The phase is the plan's entry with these very ends. A plan from a
        moving state (``ramp_moving``) leaves them empty: each
        costs a few ``gcd`` of big integers, and a run is often cut before
        its later phases. Made from the phase's integer bounds (``plan[4]``)
        and kept (a cache: the plan's values are the same).
        """
        plan = self._plan
        assert plan is not None
        steps = plan[2]
        i = next(i for i, e in enumerate(steps) if e[0] is u_end and e[2] is t_end)
        bounds = plan[4]
        assert isinstance(bounds, tuple)
        c = _int_coefficients(*bounds[i][:8])
        made = (*steps[:i], (u_end, c, t_end), *steps[i + 1 :])
        _SET_PLAN(self, (plan[0], plan[1], made, *plan[3:]))
        return c

    def _steps_by(self, x: int) -> int:
        """``steps_by(x - 1)`` from the integer plan: ``ceil(u(x)) - 1``, in integers.

        Inside a phase, the position at ``x`` inverts the step time: with
        ``X = q x - p``, ``u = (d X**2 - beta) / alpha`` (a cruise: ``(d x -
        n0) / n1``).
        """
        count = self.count
        assert self._plan is not None
        t0, end_ns, steps, _, _, _, _ = self._plan
        if end_ns is not None and x > end_ns:
            return count or 0
        if x <= t0:
            return 0
        x -= t0  # the step plan counts from the start
        for u_end, made, t_end in steps:
            if t_end is None or x * t_end[1] <= t_end[0]:  # the phase's u(t) holds at its ends
                c = made or self._made(u_end, t_end)
                if len(c) == 3:
                    n1, n0, d = c
                    due = -((n0 - d * x) // n1) - 1
                else:
                    p, q, alpha, beta, d, _ = c
                    gap = q * x - p
                    due = -((beta - d * gap * gap) // alpha) - 1
                due = max(0, due)
                return due if count is None else min(due, count)
        return count or 0

    def cut(self, t_ns: int) -> tuple[int, State]:
        """The run stopped at ``t_ns``: the steps it keeps, and the exact state then.

        The kept steps are those due at or before ``t_ns`` (section 3); the
        state's ``u`` is counted from the last of them (it is below 0 when that
        step was due at ``t_ns`` but reached a fraction of a ns later).
        """
        kept = self.steps_by(t_ns)
        u = self.position_at(t_ns) - kept
        v = self.speed_at(t_ns)
        if v == 0:
            u = ZERO
        return kept, State(Fraction(t_ns), self.direction, u, v)

    def state_at_end(self) -> State:
        """The state once the run is over (at rest at ``end_ns``)."""
        end = self.end_ns
        if end is None:
            raise ValueError("a run without end has no end state")
        return State(Fraction(end), self.direction)


_SET_DIRECTION: Callable[[RampRun, object], None] = vars(RampRun)["direction"].__set__
_SET_COUNT: Callable[[RampRun, object], None] = vars(RampRun)["count"].__set__
_SET_PLAN: Callable[[RampRun, object], None] = vars(RampRun)["_plan"].__set__
_SET_U0: Callable[[RampRun, object], None] = vars(RampRun)["u0"].__set__
_SET_V0: Callable[[RampRun, object], None] = vars(RampRun)["v0"].__set__
_NEW = object.__new__


def _planned(
    direction: int,
    count: int | None,
    plan: _Plan,
    u0: Fraction = ZERO,
    v0: Fraction = ZERO,
) -> RampRun:
    """A run from ``(u0, v0)`` at whole ``plan[0]``, at rest from whole ``plan[1]``."""
    run: RampRun = _NEW(RampRun)
    _SET_DIRECTION(run, direction)  # the slots' own setters: the fastest way past frozen
    _SET_U0(run, u0)
    _SET_V0(run, v0)
    _SET_COUNT(run, count)
    _SET_PLAN(run, plan)
    return run


def _ramp_run_from(  # noqa: PLR0917
    direction: int,
    u0: Fraction,
    v0: Fraction,
    count: int | None,
    made: dict[str, object],
    plan: _Plan | None,
) -> RampRun:
    """A pickled ``RampRun`` back, with its integer plan if it had one."""
    run = object.__new__(RampRun)
    put = object.__setattr__
    values: dict[str, object] = {"direction": direction, "u0": u0, "v0": v0, "count": count}
    values.update(made)
    values["_plan"] = plan
    for name, value in values.items():
        put(run, name, value)
    return run


def _run(
    start: State, direction: int, pieces: list[tuple[Fraction, Fraction | None]], count: int | None
) -> RampRun:
    """Integrate ``(acc, duration)`` pieces from ``start`` into a run."""
    t0 = start.t if isinstance(start.t, Fraction) else Fraction(start.t)
    t, u, v = t0, start.u, start.v
    phases = []
    for acc, duration in pieces:
        if duration is None:  # a cruise without end: the last phase
            phases.append(_phase(t, u, v, acc, None))
            break
        if duration <= 0:
            continue
        phase = _phase(t, u, v, acc, t + duration)
        phases.append(phase)
        assert phase.t_end is not None and phase.u_end is not None
        t, u, v = phase.t_end, phase.u_end, v + acc * duration
    run = RampRun(direction, t0, start.u, start.v, tuple(phases), count)
    if count is not None:  # the invariants every ended motion keeps
        assert u == count and v == 0, (u, v, count)
    return run
