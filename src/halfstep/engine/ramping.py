"""What one instruction means for a motor with ``accel`` (decisions.md 8).

How this works. A ramped motor's motion is not its instruction's: the
engine (``engine/engine.py``) keeps each ramped motor's motion as a few
``RampRun`` s in order (``engine/ramp.py``), and an instruction that starts
plans a new motion from the exact state the old one is in at that instant
(``plan_ramped``). ``H``/``D`` is ``ramp.move`` (the same half-steps as
without ramps, at rest on the last), ``I`` is ``ramp.to_zero``, ``S`` is
``ramp.timed`` (its instruction still ends at ``t0 + v_ns``), ``U`` is
``ramp.keep_rate``. ``N`` plans nothing: a motor that was moving slows to
rest, as after a cancel (the engine's part).

``clip_ramped`` is the soft limits' ``clip`` for a ramped motion: a move
that would cross a limit becomes a move that rests on it (or, for a motor
already too fast to stop before it, the slow-down to rest at A, the least
overshoot there is). ``reach`` gives the farthest positions a motion
reaches either way, for the chain's check (a move that overshoots its end
and comes back has its far point beyond its end). ``shifted`` moves a ramp
in time (the session's late-set shift, decisions.md 3).

Pure: time is passed in, exact arithmetic only.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

from halfstep.engine.motion import Planned, plan_instruction
from halfstep.engine.ramp import (
    Phase,
    RampRun,
    State,
    accel_per_ns2,
    keep_rate,
    move,
    slow_to_rest,
    timed,
    to_zero,
)
from halfstep.protocol.arm import MotorSpec
from halfstep.protocol.model import Instruction, Rotation, Unit


def accel_of(accel: Fraction | None) -> Fraction | None:
    """``[motor.N] accel`` (half-steps per s**2) in half-steps per ns**2; ``None``: no ramps."""
    return None if accel is None else accel_per_ns2(accel)


@dataclass(frozen=True, slots=True)
class RampedMove:
    """One instruction on a ramped motor: the runs of its motion (``None``
    for ``N``: the motion goes on as it was), when the instruction ends by
    itself, the carry it leaves, and where it stops at a soft limit
    (``(position, "min" | "max")``, ``None``: it crosses none)."""

    runs: tuple[RampRun, ...] | None
    end_ns: int | None
    carry_after: Fraction | None
    limit: tuple[int, str] | None = None


def plan_motor(
    instruction: Instruction,
    spec: MotorSpec,
    accel: Fraction,
    state: State | None,
    *,
    t0_ns: int,
    interval_ns: int,
    counter: int,
    carry: Fraction,
    position: int,
    limits: tuple[int | None, int | None] | None,
) -> RampedMove:
    """What ``instruction`` does to a ramped motor in ``state`` at ``t0_ns``,
    soft limits applied: the one planning the engine and the chain's check share.

    ``counter``, ``carry`` and ``position`` are the motor's at ``state``;
    ``state`` is ``None`` only for ``N`` (which plans nothing).
    """
    planned = plan_instruction(
        instruction, spec, t0_ns=t0_ns, interval_ns=interval_ns, counter=counter, carry=carry
    )
    if state is None or instruction.rotation is Rotation.STOP:
        return RampedMove(None, planned.end_ns, None)
    motion = plan_ramped(
        instruction,
        planned,
        state,
        counter=counter,
        t0_ns=t0_ns,
        interval_ns=interval_ns,
        accel=accel,
    )
    assert motion is not None
    runs, end_ns = motion
    if limits is not None:
        direction = planned.direction  # an I goes the way its last run goes
        if instruction.rotation is Rotation.INITIAL:
            direction = runs[-1].direction
        bound = limits[1] if direction > 0 else limits[0]
        clipped = clip_ramped(
            runs,
            state,
            direction=direction,
            bound=bound,
            position=position,
            interval_ns=interval_ns,
            accel=accel,
        )
        if clipped is not None:
            side = "max" if direction > 0 else "min"
            stop = end_position(clipped, position)
            return RampedMove(clipped, clipped[-1].end_ns, None, (stop, side))
    return RampedMove(runs, end_ns, planned.carry_after)


def plan_ramped(
    instruction: Instruction,
    planned: Planned,
    state: State,
    *,
    counter: int,
    t0_ns: int,
    interval_ns: int,
    accel: Fraction,
) -> tuple[tuple[RampRun, ...], int | None] | None:
    """The runs of ``instruction``'s motion from ``state`` at ``t0_ns``, and
    when the instruction ends by itself (``None``: never).

    ``planned`` is what the instruction means without ramps
    (``motion.plan_instruction``: direction, half-steps, its end); ``counter``
    the motor's counter at ``state``. ``None`` for ``N``: it plans no motion
    (the motor keeps slowing to rest, if it was moving).
    """
    rotation = instruction.rotation
    if rotation is Rotation.STOP:
        return None
    if rotation is Rotation.INITIAL:
        runs = to_zero(state, counter, interval_ns, accel)
        return runs, runs[-1].end_ns
    direction = planned.direction
    unit = instruction.unit
    if unit is Unit.UNLIMITED:
        return keep_rate(state, direction, interval_ns, accel), None
    if unit is Unit.SECONDS:
        assert planned.end_ns is not None
        return timed(state, direction, planned.end_ns - t0_ns, interval_ns, accel), planned.end_ns
    assert planned.count is not None
    runs = move(state, direction, planned.count, interval_ns, accel)
    return runs, runs[-1].end_ns


def reach(runs: tuple[RampRun, ...], position: int) -> tuple[int | None, int | None]:
    """The lowest and highest positions ``runs`` make the motor step to from
    ``position`` (``None``: no bound that way, a run without end)."""
    low: int | None = position
    high: int | None = position
    for run in runs:
        if run.count is None:
            if run.direction > 0:
                high = None
            else:
                low = None
            break
        position += run.direction * run.count
        if low is not None:
            low = min(low, position)
        if high is not None:
            high = max(high, position)
    return low, high


def end_position(runs: tuple[RampRun, ...], position: int) -> int:
    """Where ``runs`` (each with an end) leave the motor."""
    return position + sum(run.direction * (run.count or 0) for run in runs)


def clip_ramped(
    runs: tuple[RampRun, ...],
    state: State,
    *,
    direction: int,
    bound: int | None,
    position: int,
    interval_ns: int,
    accel: Fraction,
) -> tuple[RampRun, ...] | None:
    """``runs`` replanned to rest on ``bound`` (``rest_on``) if they would
    step past it along ``direction`` (``None``: they do not, keep them).
    ``position`` is the motor's at ``state``."""
    if bound is None:
        return None
    low, high = reach(runs, position)
    far = high if direction > 0 else low
    if far is not None and (far - bound) * direction <= 0:
        return None
    return rest_on(
        state,
        direction=direction,
        bound=bound,
        position=position,
        interval_ns=interval_ns,
        accel=accel,
    )


def rest_on(
    state: State,
    *,
    direction: int,
    bound: int,
    position: int,
    interval_ns: int,
    accel: Fraction,
) -> tuple[RampRun, ...]:
    """A motion from ``state`` (the motor at ``position``) to rest on
    ``bound``, along ``direction``, at most as fast as ``interval_ns``.

    A motor moving the other way slows to rest first; one moving this way
    too fast to rest on the bound slows to rest at A (it stops beyond it,
    as near as it can).
    """
    before: tuple[RampRun, ...] = ()
    if not state.at_rest and state.direction != direction:
        slow = slow_to_rest(state, accel, interval_ns)
        before = (slow,)
        position += state.direction * (slow.count or 0)
        state = slow.state_at_end()
    room = max(0, (bound - position) * direction)
    if not state.at_rest and room - state.u < state.v * state.v / (2 * accel):
        return (*before, slow_to_rest(state, accel, interval_ns))
    return (*before, *move(state, direction, room, interval_ns, accel))


def shifted(run: RampRun, dt_ns: int) -> RampRun:
    """``run`` ``dt_ns`` later: the same motion, every instant moved."""
    if dt_ns == 0:
        return run
    phases = tuple(
        Phase(
            p.t_start + dt_ns,
            p.u_start,
            p.v_start,
            p.acc,
            None if p.t_end is None else p.t_end + dt_ns,
            p.u_end,
        )
        for p in run.phases
    )
    return RampRun(run.direction, run.t0 + dt_ns, run.u0, run.v0, phases, run.count)


__all__ = [
    "RampedMove",
    "accel_of",
    "clip_ramped",
    "end_position",
    "plan_motor",
    "plan_ramped",
    "reach",
    "rest_on",
    "shifted",
]
