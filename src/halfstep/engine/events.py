"""What the engine reports as it goes: for traces, logs and robot drivers.

The engine calls its listener with these, in time order; each carries the
instant it happened at (``t_ns``).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from halfstep.engine.plan import Run
from halfstep.protocol.model import Instruction, InstructionSet, Motor, WaitMode


class StopReason(enum.Enum):
    ENDED = "ended"  # the instruction ran its course
    SET_OVER = "set over"  # a nowait set ended on another instruction
    CANCELLED = "cancelled"  # action C, or R!!
    REPLACED = "replaced"  # action M gave the motor a new instruction
    COUNTER_RESET = "counter reset"  # C!! ends a back-to-initial move


class SetEnd(enum.Enum):
    ALL_ENDED = "all instructions ended"  # wait mode W
    FIRST_ENDED = "an instruction ended"  # wait mode N
    CANCELLED = "cancelled"
    REINIT = "re-init"


@dataclass(frozen=True, slots=True)
class SetStarted:
    t_ns: int
    set_index: int
    wait_mode: WaitMode
    instruction_set: InstructionSet


@dataclass(frozen=True, slots=True)
class SetOver:
    t_ns: int
    set_index: int
    why: SetEnd


@dataclass(frozen=True, slots=True)
class InstructionStarted:
    """``run`` is ``None`` for an instruction that makes no step."""

    t_ns: int
    set_index: int
    motor: Motor
    instruction: Instruction
    run: Run | None
    end_ns: int | None


@dataclass(frozen=True, slots=True)
class InstructionStopped:
    """``run`` is the run as it finally stands (cut short if it was stopped)."""

    t_ns: int
    set_index: int
    motor: Motor
    instruction: Instruction
    run: Run | None
    steps: int
    counter: int
    why: StopReason


@dataclass(frozen=True, slots=True)
class RampRunStarted:
    """A ramped motor's run begins (decisions.md 8): its motion is its own,
    so these come for every one of its runs, an instruction's (``set_index``)
    or the slow-down to rest after one (``set_index`` ``None``). For a ramped
    motor ``InstructionStarted.run`` is the instruction's first run (or
    ``None``) and ``InstructionStopped.run`` is ``None``: the runs are these."""

    t_ns: int
    run: Run
    set_index: int | None


@dataclass(frozen=True, slots=True)
class RampRunOver:
    """A ramped run is over: all its steps made (``cut`` False), or cut at
    ``t_ns`` to its first ``steps`` (``run`` as it finally stands;
    ``by_count``: to those steps even where a driver runs it late, as a
    motion planned again to stop on a soft limit goes on from them)."""

    t_ns: int
    run: Run
    steps: int
    cut: bool
    by_count: bool = False


@dataclass(frozen=True, slots=True)
class RunShortened:
    """A run under way keeps its first ``run.count`` steps, the last due by
    ``end_ns``: a driver's correction showed its motor further along than
    planned, and the rest would cross a soft limit (engine/limits.py,
    ``Held.within``). Its instruction now ends at ``end_ns``."""

    t_ns: int
    run: Run
    end_ns: int


@dataclass(frozen=True, slots=True)
class QueueDropped:
    t_ns: int
    count: int


@dataclass(frozen=True, slots=True)
class CountersReset:
    t_ns: int


Event = (
    SetStarted
    | SetOver
    | InstructionStarted
    | InstructionStopped
    | RampRunStarted
    | RampRunOver
    | RunShortened
    | QueueDropped
    | CountersReset
)
